//! The paper's experiments on the simulated HAL (§IV–V): Experiment 1 (blob target, predicted
//! goal features, IBVS), Experiment 2 (Table 1: grasping household objects that move) and a
//! speed sweep. Every trial is seeded on its own, so reports are identical for any `--jobs`.

pub mod experiment1;
pub mod experiment2;
pub mod merge_cli;
pub mod shard;
pub mod sweep;

use crate::batch::{TrialRecord, TrialSpec};
use crate::plot::Series;
use crate::sim_cli::{SimTrialReport, SynthesizerArgs};
use crate::trial::Latency;
use crate::world_arg::{HandEye, World, WorldArgs};
use controller::config::{ControllerConfig, ControllerKind};
use controller::machine::{FrameLog, Outcome};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Options every multi-trial experiment shares.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// First trial seed; trial k of an object runs with seed `seed + k`, the same for every
    /// controller (so `vsgrasp sim --seed` reruns any single trial).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Trials run in parallel (results do not depend on it).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Perception latency from exposure to command (ms).
    #[arg(long, default_value_t = 33.3)]
    pub latency_ms: f64,
    /// Use each frame's measured latency (the world's delivery delay plus the perception time
    /// on this machine) instead of `--latency-ms`: a realism check, not reproducible.
    #[arg(long)]
    pub measured_latency: bool,
    #[command(flatten)]
    pub synthesizer: SynthesizerArgs,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Controller configuration (TOML); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Hand-eye calibration file (from `vsgrasp calibrate --sim`): every trial's controller
    /// uses its `ee_T_cam`. Without it the controller gets the true mount in the `ideal` world,
    /// and in any other a calibration made on that world first (`calibrate --sim --world W
    /// --seed <--seed>`).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
}

/// [`CommonArgs`] checked: what every trial of a batch shares.
#[derive(Debug, Clone)]
pub struct Resolved {
    pub cfg: ControllerConfig,
    pub latency: Latency,
    pub world: World,
    /// Where the controller's mount comes from.
    pub hand_eye: HandEye,
}

impl Resolved {
    /// The spec of one grasp trial.
    pub fn spec(
        &self,
        synthesizer: &SynthesizerArgs,
        latency: Latency,
        object: &str,
        seed: u64,
        speed_m_s: f64,
        controller: ControllerKind,
    ) -> TrialSpec {
        TrialSpec {
            sim: self.world.trial(object, seed, speed_m_s),
            controller,
            cfg: self.cfg.clone(),
            latency,
            synthesizer: synthesizer.clone(),
            controller_ee_T_cam: self.hand_eye.ee_T_cam(),
        }
    }

    /// The report header's lines on the world, the mount, the latency and, when on, regrasps.
    pub fn header_lines(&self) -> String {
        let mut lines = format!(
            "{}\n{}\nlatency: {}",
            self.world.header_line(),
            self.hand_eye.header_line(&self.world),
            self.latency.describe()
        );
        let n = self.cfg.verify.regrasps;
        if n > 0 {
            lines += &format!(
                "\nregrasps: up to {n} a trial after the fingers closed on nothing \
                 (`verify.regrasps`); a trial's success is its last attempt's"
            );
        }
        lines
    }
}

impl CommonArgs {
    /// Checked values: the controller configuration, the latency and the calibrated mount.
    pub fn resolve(&self) -> Result<Resolved, String> {
        if !(self.latency_ms.is_finite() && (0.0..=500.0).contains(&self.latency_ms)) {
            return Err(format!(
                "--latency-ms {} must be in [0, 500]",
                self.latency_ms
            ));
        }
        if self.jobs == 0 {
            return Err("--jobs must be at least 1".into());
        }
        let cfg = match &self.config {
            Some(p) => ControllerConfig::load(p).map_err(|e| e.to_string())?,
            None => ControllerConfig::default(),
        };
        // Fail before the batch starts, not once per trial.
        self.synthesizer.build(&cfg)?;
        let world = self.world.world.clone();
        let hand_eye = HandEye::resolve(&world, self.calibration.as_deref(), self.seed)?;
        Ok(Resolved {
            cfg,
            latency: Latency {
                modelled_s: self.latency_ms / 1000.0,
                measured: self.measured_latency,
            },
            world,
            hand_eye,
        })
    }
}

/// The objects to use: the given list, expanded and checked, or the textured household set.
/// Besides the catalogue's names a list takes the pybullet meshes (`scripts/meshes.sh setup`):
/// `random:K` or a range `random:A-B` (0–999), `mesh:mug`, `toys:cube|cylinder|prism`, and
/// `toys` for all three.
pub fn objects(list: &Option<Vec<String>>) -> Result<Vec<String>, String> {
    let Some(list) = list else {
        return Ok(sim_hal::objects::textured_objects()
            .map(String::from)
            .collect());
    };
    let mut out = Vec::new();
    for item in list {
        out.extend(expand_object(item)?);
    }
    if out.is_empty() {
        return Err("--objects names no object".into());
    }
    Ok(out)
}

/// One `--objects` item as object names.
fn expand_object(item: &str) -> Result<Vec<String>, String> {
    if item == "toys" {
        return Ok(["toys:cube", "toys:cylinder", "toys:prism"]
            .map(String::from)
            .to_vec());
    }
    if let Some((a, b)) = item.strip_prefix("random:").and_then(|r| r.split_once('-')) {
        let range = a.parse::<u16>().ok().zip(b.parse::<u16>().ok());
        let Some((a, b)) = range.filter(|(a, b)| a <= b && *b < 1000) else {
            return Err(format!(
                "'{item}': a range is random:A-B with 0 ≤ A ≤ B ≤ 999"
            ));
        };
        // A range leaves out the set's broken files (random:168 is all `nan`), saying so.
        let dir = sim_hal::mesh::mesh_dir();
        let mut names = Vec::new();
        for k in a..=b {
            let name = format!("random:{k}");
            match sim_hal::mesh::MeshSolid::load(&name, &dir) {
                Ok(_) => names.push(name),
                Err(e) if e.contains("non-finite") => {
                    tracing::warn!("{item}: leaving out {name}: {e}")
                }
                Err(e) => return Err(e),
            }
        }
        return Ok(names);
    }
    if sim_hal::objects::OBJECT_NAMES.contains(&item) {
        return Ok(vec![item.to_string()]);
    }
    if sim_hal::mesh::is_mesh_name(item) {
        // Loaded once here so a missing or broken file stops the run before any trial.
        sim_hal::mesh::MeshSolid::load(item, &sim_hal::mesh::mesh_dir())?;
        return Ok(vec![item.to_string()]);
    }
    Err(format!(
        "unknown object '{item}'; choose from {:?}, or a mesh: random:0 … random:999, a range \
         random:A-B, mesh:mug, toys (toys:cube, toys:cylinder, toys:prism)",
        sim_hal::objects::OBJECT_NAMES
    ))
}

/// Check a speed given on the command line.
pub fn check_speed(speed_m_s: f64) -> Result<(), String> {
    if speed_m_s.is_finite() && (0.0..=0.5).contains(&speed_m_s) {
        Ok(())
    } else {
        Err(format!("speed {speed_m_s} must be in [0, 0.5] m/s"))
    }
}

/// Success is the simulator's truth: the object is in the hand at the end.
pub fn succeeded(r: &SimTrialReport) -> bool {
    r.truth_held
}

/// The failure mode of a trial, by cause; `None` for a success.
pub fn failure_cause(r: &SimTrialReport) -> Option<String> {
    if succeeded(r) {
        return None;
    }
    Some(match &r.summary.outcome {
        Outcome::Aborted(reason) => match serde_json::to_value(reason) {
            Ok(serde_json::Value::String(s)) => s,
            Ok(serde_json::Value::Object(m)) => m.keys().next().cloned().unwrap_or_default(),
            _ => "aborted".into(),
        },
        // Closed but not holding: the simulator says why the grasp failed.
        Outcome::Missed(_) | Outcome::Grasped | Outcome::Reached => match r.truth_grasp_verdict {
            Some(v) => format!("missed: {v:?}"),
            None => "missed".into(),
        },
    })
}

/// Grasp counts of one group of trials.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct RateRow {
    pub controller: String,
    pub condition: String,
    pub speed_m_s: f64,
    pub latency_ms: f64,
    pub trials: usize,
    pub grasped: usize,
    /// Of `grasped`, those held after one grasp (the rest needed a regrasp, `verify.regrasps`).
    #[serde(default)]
    pub grasped_first_attempt: usize,
    pub rate: f64,
    /// Per object: [grasped, trials].
    pub per_object: BTreeMap<String, [usize; 2]>,
    /// Failures by cause.
    pub failures: BTreeMap<String, usize>,
    /// Each failed trial as `object seed N: cause` (rerun it with `vsgrasp sim`).
    pub failed_trials: Vec<String>,
    /// Trials whose controller verdict disagreed with the truth.
    pub verdict_disagreements: usize,
    /// Limit violations summed over the trials, as commanded and as the simulator measured.
    pub limit_violations_commanded: u64,
    pub limit_violations_measured: u64,
}

impl RateRow {
    pub fn from_reports<'a>(
        controller: &str,
        speed_m_s: f64,
        latency_ms: f64,
        reports: impl Iterator<Item = &'a SimTrialReport>,
    ) -> Self {
        let condition = if speed_m_s > 0.0 { "moving" } else { "static" };
        let mut row = RateRow {
            controller: controller.into(),
            condition: condition.into(),
            speed_m_s,
            latency_ms,
            ..RateRow::default()
        };
        for r in reports {
            row.trials += 1;
            let ok = succeeded(r);
            let e = row.per_object.entry(r.object.clone()).or_default();
            e[1] += 1;
            if ok {
                row.grasped += 1;
                e[0] += 1;
                if r.truth.grasp_commands <= 1 {
                    row.grasped_first_attempt += 1;
                }
            }
            if let Some(c) = failure_cause(r) {
                row.failed_trials
                    .push(format!("{} seed {}: {c}", r.object, r.seed));
                *row.failures.entry(c).or_default() += 1;
            }
            if ok != matches!(r.summary.outcome, Outcome::Grasped) {
                row.verdict_disagreements += 1;
            }
            row.limit_violations_commanded += r.summary.limit_violations;
            row.limit_violations_measured += r.truth.limit_violations;
        }
        row.rate = if row.trials > 0 {
            row.grasped as f64 / row.trials as f64
        } else {
            0.0
        };
        row
    }
}

/// Collect a batch's records, turning a trial that could not run into an error naming it.
pub fn records(
    specs: &[TrialSpec],
    results: Vec<Result<TrialRecord, String>>,
) -> Result<Vec<TrialRecord>, String> {
    specs
        .iter()
        .zip(results)
        .map(|(s, r)| {
            r.map_err(|e| {
                format!(
                    "trial {} seed {} ({}) failed to run: {e}",
                    s.sim.object,
                    s.sim.seed,
                    s.controller.name()
                )
            })
        })
        .collect()
}

/// Mean feature error over time (IBVS frames) of a trial log.
pub fn error_series(label: &str, log: &[FrameLog]) -> Series {
    Series::line(
        label,
        log.iter()
            .filter_map(|l| l.mean_error_px.map(|e| (l.t_s, e)))
            .collect(),
    )
}

/// The 95 % Wilson score interval of a success rate, `successes` of `trials` (None without
/// trials): `(p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`, z = 1.96. Unlike the normal
/// approximation it stays inside [0, 1] and is not empty at 0 % or 100 %, which matters at
/// 16–24 trials a point.
pub fn wilson_interval_95(successes: usize, trials: usize) -> Option<(f64, f64)> {
    if trials == 0 || successes > trials {
        return None;
    }
    const Z: f64 = 1.959_963_984_540_054;
    let n = trials as f64;
    let p = successes as f64 / n;
    let z2 = Z * Z;
    let centre = p + z2 / (2.0 * n);
    let half = Z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    let d = 1.0 + z2 / n;
    Some((
        ((centre - half) / d).max(0.0),
        ((centre + half) / d).min(1.0),
    ))
}

/// The times a trial's state changed, for markers on a time plot.
pub fn state_changes(log: &[FrameLog]) -> Vec<(f64, String)> {
    log.windows(2)
        .filter(|w| w[0].state != w[1].state)
        .map(|w| (w[1].t_s, w[1].state.to_string()))
        .collect()
}

/// Create the output folder.
pub fn out_dir(dir: &Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))
}

/// Write text to `dir/name`.
pub fn write(dir: &Path, name: &str, text: &str) -> Result<PathBuf, String> {
    let p = dir.join(name);
    std::fs::write(&p, text).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
    Ok(p)
}

/// More objects than this and the rate table leaves out the per-object columns (the JSON
/// beside it keeps them).
const MAX_OBJECT_COLUMNS: usize = 12;

/// A Markdown table of grasp rates with one column per object (up to [`MAX_OBJECT_COLUMNS`]).
pub fn rate_table_md(rows: &[RateRow], objects: &[String]) -> String {
    let objects = if objects.len() > MAX_OBJECT_COLUMNS {
        &[]
    } else {
        objects
    };
    // Only where a regrasp held something: the first attempts' share of the rate.
    let regrasped = rows.iter().any(|r| r.grasped_first_attempt != r.grasped);
    let mut s = String::from(
        "| controller | objects | speed (m/s) | latency (ms) | grasp rate | 95 % CI (Wilson) |",
    );
    if regrasped {
        s += " held on the first attempt |";
    }
    for o in objects {
        s += &format!(" {o} |");
    }
    s += "\n|---|---|---|---|---|---|";
    s += &"---|".repeat(objects.len() + usize::from(regrasped));
    s += "\n";
    for r in rows {
        s += &format!(
            "| {} | {} | {:.3} | {:.0} | **{:.2}%** ({}/{}) | {} |",
            r.controller,
            r.condition,
            r.speed_m_s,
            r.latency_ms,
            100.0 * r.rate,
            r.grasped,
            r.trials,
            wilson_interval_95(r.grasped, r.trials).map_or("—".into(), |(lo, hi)| format!(
                "{:.0}–{:.0} %",
                100.0 * lo,
                100.0 * hi
            ))
        );
        if regrasped {
            s += &format!(" {}/{} |", r.grasped_first_attempt, r.trials);
        }
        for o in objects {
            let [g, n] = r.per_object.get(o).copied().unwrap_or([0, 0]);
            s += &format!(" {g}/{n} |");
        }
        s += "\n";
    }
    s
}

/// The objects no grasp of the hand fits (from the simulator's geometry, which the controller
/// never sees: too flat for the pads, or no vertical grasp of the open hand holds them by the
/// simulator's rule, see `sim_hal::no_grasp_fits`), and each row's grasp rate on the other
/// objects. Their trials stay in the rates above.
pub fn no_fit_md(rows: &[RateRow], objects: &[String]) -> Result<String, String> {
    let mut unfit = Vec::new();
    for o in objects {
        if let Some(why) = sim_hal::no_grasp_fits(&sim_hal::objects::named_object(o, 0)?) {
            unfit.push((o, why));
        }
    }
    if unfit.is_empty() {
        return Ok(
            "Every object fits the 80 mm hand at some jaw yaw and is tall enough for the pads.\n"
                .into(),
        );
    }
    let mut s = format!(
        "{} of {} objects fit no grasp of the hand; their trials count as failures above:\n\n",
        unfit.len(),
        objects.len()
    );
    for (o, why) in &unfit {
        s += &match why {
            sim_hal::NoGraspFits::NoVerticalGraspHolds { min_width_m } => format!(
                "- {o}: no vertical grasp of the open 80 mm hand holds it ({:.1} mm across at \
                 its narrowest)\n",
                min_width_m * 1e3
            ),
            sim_hal::NoGraspFits::TooFlat { height_m } => format!(
                "- {o}: {:.1} mm tall, too flat for the pads (8 mm of overlap 3 mm above the \
                 table)\n",
                height_m * 1e3
            ),
        };
    }
    s += "\n| controller | objects | grasp rate on the objects a grasp fits |\n|---|---|---|\n";
    for r in rows {
        let [g, n] = r
            .per_object
            .iter()
            .filter(|(o, _)| !unfit.iter().any(|(u, _)| u == o))
            .fold([0, 0], |[g, n], (_, [gi, ni])| [g + gi, n + ni]);
        let rate = if n == 0 {
            0.0
        } else {
            100.0 * g as f64 / n as f64
        };
        s += &format!(
            "| {} | {} | {rate:.2}% ({g}/{n}) |\n",
            r.controller, r.condition
        );
    }
    Ok(s)
}

/// A Markdown table of failures by cause.
pub fn failure_table_md(rows: &[RateRow]) -> String {
    let mut causes: Vec<&String> = rows.iter().flat_map(|r| r.failures.keys()).collect();
    causes.sort();
    causes.dedup();
    let mut s = String::from("| controller | objects |");
    for c in &causes {
        s += &format!(" {c} |");
    }
    s += "\n|---|---|";
    s += &"---|".repeat(causes.len());
    s += "\n";
    for r in rows {
        s += &format!("| {} | {} |", r.controller, r.condition);
        for c in &causes {
            s += &format!(" {} |", r.failures.get(*c).copied().unwrap_or(0));
        }
        s += "\n";
    }
    s
}

#[cfg(test)]
mod tests {
    use super::{objects, rate_table_md, wilson_interval_95, RateRow};

    #[test]
    fn the_first_attempts_column_appears_only_where_a_regrasp_held() {
        let row = |grasped, first| RateRow {
            controller: "switching".into(),
            condition: "static".into(),
            trials: 10,
            grasped,
            grasped_first_attempt: first,
            rate: grasped as f64 / 10.0,
            ..RateRow::default()
        };
        let without = rate_table_md(&[row(8, 8), row(7, 7)], &[]);
        assert!(!without.contains("first attempt"), "{without}");
        let with = rate_table_md(&[row(9, 8), row(7, 7)], &[]);
        let lines: Vec<&str> = with.lines().collect();
        assert!(
            lines[0].ends_with("| held on the first attempt |"),
            "{with}"
        );
        assert_eq!(lines[1].matches("---").count(), 7);
        assert!(
            lines[2].ends_with("| 8/10 |") && lines[3].ends_with("| 7/10 |"),
            "{with}"
        );
    }

    #[test]
    fn object_lists_expand_ranges_and_sets_and_refuse_bad_names() {
        let l = |v: &[&str]| objects(&Some(v.iter().map(|s| s.to_string()).collect()));
        assert_eq!(
            l(&["random:98-100", "mesh:mug", "toys", "cube"]).unwrap(),
            [
                "random:98",
                "random:99",
                "random:100",
                "mesh:mug",
                "toys:cube",
                "toys:cylinder",
                "toys:prism",
                "cube"
            ]
        );
        for bad in [
            "random:5-3",
            "random:0-1000",
            "random:x",
            "toys:ball",
            "teapot",
        ] {
            let e = l(&[bad]).unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
        // The broken file: named alone it is refused, in a range it is left out.
        assert!(l(&["random:168"])
            .unwrap_err()
            .contains("non-finite vertex"));
        assert_eq!(
            l(&["random:167-169"]).unwrap(),
            ["random:167", "random:169"]
        );
    }

    #[test]
    fn wilson_interval_matches_closed_forms_and_a_textbook_value() {
        // 0 of n: the upper end is z²/(n + z²); n of n: the lower end is n/(n + z²).
        let z2 = 1.959_963_984_540_054f64.powi(2);
        let (lo, hi) = wilson_interval_95(0, 16).unwrap();
        assert_eq!(lo, 0.0);
        assert!((hi - z2 / (16.0 + z2)).abs() < 1e-12, "{hi}");
        let (lo, hi) = wilson_interval_95(24, 24).unwrap();
        assert!((lo - 24.0 / (24.0 + z2)).abs() < 1e-12 && hi == 1.0, "{lo}");
        // 8 of 10: 0.490–0.943 (Newcombe 1998, Table I, method 3).
        let (lo, hi) = wilson_interval_95(8, 10).unwrap();
        assert!(
            (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4,
            "{lo} {hi}"
        );
        assert_eq!(wilson_interval_95(1, 0), None);
        assert_eq!(wilson_interval_95(3, 2), None);
    }
}
