//! Running one experiment on many machines: `--shard K/N` runs the K-th of N deterministic parts
//! of the trials (0 ≤ K < N, as a Slurm array index or a Kubernetes Indexed Job's completion
//! index), and `vsgrasp merge` combines the parts' reports into the report one unsharded run
//! writes, byte for byte (docs/sharding.md).
//!
//! A trial belongs to a shard by its place in the (object, seed) grid, so every controller and
//! speed of one (object, seed) runs on the same machine: part K holds the pairs whose index
//! `object_index · trials_per_object + seed − first_seed` is K modulo N.

use super::RateRow;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The K-th of N parts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

/// Parse `K/N` with 0 ≤ K < N.
pub fn parse_shard(s: &str) -> Result<Shard, String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard {s}: give K/N, e.g. 0/4 (part K of N, from 0)"))?;
    let (index, count): (u64, u64) = match (k.trim().parse(), n.trim().parse()) {
        (Ok(k), Ok(n)) => (k, n),
        _ => {
            return Err(format!(
                "--shard {s}: K and N must be whole numbers, e.g. 0/4"
            ))
        }
    };
    if count == 0 || index >= count {
        return Err(format!(
            "--shard {s}: need 0 ≤ K < N (parts are numbered from 0, as a Slurm array index)"
        ));
    }
    Ok(Shard { index, count })
}

impl Shard {
    /// Whether the trials of object number `object_index` with seed offset `seed_offset` are
    /// this part's.
    pub fn owns(&self, object_index: usize, seed_offset: u64, trials_per_object: u64) -> bool {
        (object_index as u64 * trials_per_object + seed_offset) % self.count == self.index
    }
}

/// Fold `part` into `total`: the counts add up; the failed trials are kept in the unsharded
/// report's order (object, then seed) against `objects`.
pub fn absorb_row(total: &mut RateRow, part: &RateRow, objects: &[String]) {
    total.trials += part.trials;
    total.grasped += part.grasped;
    total.grasped_first_attempt += part.grasped_first_attempt;
    for (o, [g, n]) in &part.per_object {
        let e = total.per_object.entry(o.clone()).or_default();
        e[0] += g;
        e[1] += n;
    }
    for (cause, n) in &part.failures {
        *total.failures.entry(cause.clone()).or_default() += n;
    }
    total
        .failed_trials
        .extend(part.failed_trials.iter().cloned());
    total
        .failed_trials
        .sort_by_key(|t| failed_trial_key(t, objects));
    total.verdict_disagreements += part.verdict_disagreements;
    total.limit_violations_commanded += part.limit_violations_commanded;
    total.limit_violations_measured += part.limit_violations_measured;
    total.rate = if total.trials > 0 {
        total.grasped as f64 / total.trials as f64
    } else {
        0.0
    };
}

/// (object index, seed) of a failed trial written `object seed N: cause`.
fn failed_trial_key(t: &str, objects: &[String]) -> (usize, u64) {
    let (object, rest) = t.split_once(" seed ").unwrap_or((t, ""));
    let seed = rest
        .split_once(':')
        .and_then(|(s, _)| s.parse().ok())
        .unwrap_or(u64::MAX);
    let index = objects
        .iter()
        .position(|o| o == object)
        .unwrap_or(usize::MAX);
    (index, seed)
}

/// A row with the group's identity and no trials yet.
pub fn empty_like(row: &RateRow) -> RateRow {
    RateRow {
        controller: row.controller.clone(),
        condition: row.condition.clone(),
        speed_m_s: row.speed_m_s,
        latency_ms: row.latency_ms,
        ..RateRow::default()
    }
}

/// Read and parse a part's JSON report.
pub fn read_part<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: not a sharded table1.json or sweep.json ({e})",
            path.display()
        )
    })
}

/// `parts` (each read with the part it says it is, `shard_of`) in part order, once checked to be
/// the N parts of one run, each once.
pub fn in_part_order<T>(
    mut parts: Vec<(std::path::PathBuf, T)>,
    shard_of: impl Fn(&T) -> Option<Shard>,
) -> Result<Vec<(std::path::PathBuf, T)>, String> {
    // One whole run's report on its own: merged, it is rewritten as it is (its tables and
    // figures re-rendered by this version).
    if let [(_, t)] = &parts[..] {
        if shard_of(t).is_none() {
            return Ok(parts);
        }
    }
    let shards = parts
        .iter()
        .map(|(p, t)| {
            shard_of(t)
                .map(|s| (p.clone(), s))
                .ok_or_else(|| format!("{} is a whole run's report, not a part", p.display()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    check_complete(&shards)?;
    parts.sort_by_key(|(_, t)| shard_of(t).map(|s| s.index));
    Ok(parts)
}

/// Check that `parts` are the N parts of one run, each once.
pub fn check_complete(parts: &[(std::path::PathBuf, Shard)]) -> Result<(), String> {
    let Some((_, first)) = parts.first() else {
        return Err("vsgrasp merge needs the parts' report files".into());
    };
    let n = first.count;
    let mut seen = vec![None::<&Path>; n as usize];
    for (path, s) in parts {
        if s.count != n {
            return Err(format!(
                "{} is part {}/{} but {} is of {n} parts",
                path.display(),
                s.index,
                s.count,
                parts[0].0.display()
            ));
        }
        if let Some(other) = seen[s.index as usize].replace(path) {
            return Err(format!(
                "part {}/{n} is given twice: {} and {}",
                s.index,
                other.display(),
                path.display()
            ));
        }
    }
    let missing: Vec<String> = seen
        .iter()
        .enumerate()
        .filter(|(_, p)| p.is_none())
        .map(|(k, _)| format!("{k}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(format!("parts missing: {}", missing.join(", ")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_partition_the_grid_once() {
        assert_eq!(parse_shard("2/5").unwrap(), Shard { index: 2, count: 5 });
        for bad in ["5/5", "1", "a/3", "0/0", "-1/3"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        let parts: Vec<Shard> = (0..3).map(|k| Shard { index: k, count: 3 }).collect();
        for o in 0..8 {
            for s in 0..5 {
                let owners = parts.iter().filter(|p| p.owns(o, s, 5)).count();
                assert_eq!(owners, 1, "object {o} seed offset {s}");
            }
        }
    }

    #[test]
    fn rows_add_up_with_failures_in_the_unsharded_order() {
        let objects: Vec<String> = ["cube", "mug"].map(String::from).to_vec();
        let row = |failed: &[&str], per: &[(&str, [usize; 2])]| RateRow {
            controller: "switching".into(),
            condition: "moving".into(),
            trials: per.iter().map(|(_, c)| c[1]).sum(),
            grasped: per.iter().map(|(_, c)| c[0]).sum(),
            grasped_first_attempt: per.iter().map(|(_, c)| c[0]).sum(),
            per_object: per.iter().map(|(o, c)| (o.to_string(), *c)).collect(),
            failures: [("knocked".to_string(), failed.len())]
                .into_iter()
                .collect(),
            failed_trials: failed.iter().map(|s| s.to_string()).collect(),
            ..RateRow::default()
        };
        let a = row(
            &["mug seed 12: knocked"],
            &[("cube", [1, 1]), ("mug", [0, 1])],
        );
        let b = row(&["cube seed 11: knocked"], &[("cube", [0, 1])]);
        let mut total = empty_like(&a);
        absorb_row(&mut total, &a, &objects);
        absorb_row(&mut total, &b, &objects);
        assert_eq!((total.trials, total.grasped), (3, 1));
        assert_eq!(total.grasped_first_attempt, 1);
        assert_eq!(total.per_object["cube"], [1, 2]);
        assert_eq!(total.failures["knocked"], 2);
        assert_eq!(
            total.failed_trials,
            vec!["cube seed 11: knocked", "mug seed 12: knocked"]
        );
        assert!((total.rate - 1.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn incomplete_or_doubled_part_sets_are_refused() {
        let p = |k, n| {
            (
                std::path::PathBuf::from(format!("p{k}")),
                Shard { index: k, count: n },
            )
        };
        assert!(check_complete(&[p(0, 2), p(1, 2)]).is_ok());
        assert!(check_complete(&[p(0, 3), p(2, 3)])
            .unwrap_err()
            .contains("1/3"));
        assert!(check_complete(&[p(0, 2), p(0, 2)])
            .unwrap_err()
            .contains("twice"));
        assert!(check_complete(&[p(0, 2), p(1, 3)]).is_err());
    }
}
