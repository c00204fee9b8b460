//! Experiment 2 (paper §IV-C, Table 1): household objects placed at random in the 30 × 30 cm
//! zone, each grasped `trials-per-object` times while it moves, by every controller from the
//! same seeds; plus the depth-only baseline on static objects (Table 1's first row).

use super::shard::{absorb_row, empty_like, in_part_order, read_part, Shard};
use super::{
    error_series, failure_table_md, no_fit_md, objects, out_dir, rate_table_md, records,
    state_changes, write, CommonArgs, RateRow,
};
use crate::batch::{run_batch, TrialRecord, TrialSpec};
use crate::plot::{line_chart, LineChart};
use controller::config::ControllerKind;
use controller::profile::TrialProfile;
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, clap::Args)]
pub struct Experiment2Args {
    #[arg(long, default_value_t = 10)]
    pub trials_per_object: u64,
    /// Peak planar speed of the moving objects (m/s).
    #[arg(long, default_value_t = 0.05)]
    pub speed: f64,
    /// Controllers run on moving objects.
    #[arg(
        long,
        value_parser = crate::cli_values::controller_kind(),
        value_delimiter = ',',
        default_value = "pbvs-open-loop,switching,switching-feedback,switching-ff"
    )]
    pub controllers: Vec<ControllerKind>,
    /// Controllers also run on static objects (Table 1's first row is the depth-only baseline);
    /// give the flag without a value for none.
    #[arg(
        long,
        value_parser = crate::cli_values::controller_kind(),
        value_delimiter = ',',
        num_args = 0..,
        default_value = "pbvs-open-loop"
    )]
    pub static_controllers: Vec<ControllerKind>,
    /// Objects (default: the eight textured household objects); also pybullet's meshes:
    /// `random:A-B` (0–999), `mesh:mug`, `toys` (`scripts/meshes.sh setup` fetches them).
    #[arg(long, value_delimiter = ',')]
    pub objects: Option<Vec<String>>,
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, default_value = "out/experiment2")]
    pub out: PathBuf,
    /// Run only part K of N of the trials (0 ≤ K < N), for a job array; combine the parts'
    /// `table1.json` with `vsgrasp merge` (docs/sharding.md). A part draws no figure.
    #[arg(long, value_name = "K/N", value_parser = super::shard::parse_shard)]
    pub shard: Option<Shard>,
}

/// `table1.json`: everything needed to check the table, trial by trial. The trials are
/// `SimTrialReport`s; `vsgrasp merge` carries them over as the parts wrote them.
#[derive(Serialize, Deserialize)]
struct Table1<T> {
    speed_m_s: f64,
    trials_per_object: u64,
    first_seed: u64,
    latency_ms: f64,
    /// Each frame's latency was measured, not modelled (`latency_ms` unused).
    measured_latency: bool,
    /// The world, the controller's hand-eye mount and the latency, as the header says.
    header: Vec<String>,
    synthesizer: String,
    objects: Vec<String>,
    rows: Vec<RateRow>,
    trials: Vec<T>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shard: Option<Shard>,
}

/// Wall time of the batch (not part of `table1.json`: it differs run to run).
#[derive(Serialize, Deserialize)]
struct Timing {
    jobs: usize,
    wall_s: f64,
    trials: usize,
    mean_trial: TrialProfile,
}

fn mean_profile(records: &[TrialRecord]) -> TrialProfile {
    let n = records.len().max(1) as f64;
    let mut m = TrialProfile::default();
    for r in records {
        m.total_s += r.profile.total_s / n;
        m.render_s += r.profile.render_s / n;
        m.grasp_s += r.profile.grasp_s / n;
        m.perception_s += r.profile.perception_s / n;
        m.control_s += r.profile.control_s / n;
    }
    m
}

pub fn run(args: &Experiment2Args) -> Result<(), String> {
    super::check_speed(args.speed)?;
    if args.trials_per_object == 0 {
        return Err("--trials-per-object must be at least 1".into());
    }
    let r = args.common.resolve()?;
    let latency = r.latency;
    let objects = objects(&args.objects)?;
    let c = &args.common;
    // Rows in Table 1 order: static baselines first, then the moving-object controllers.
    let mut groups: Vec<(ControllerKind, f64)> =
        args.static_controllers.iter().map(|k| (*k, 0.0)).collect();
    groups.extend(args.controllers.iter().map(|k| (*k, args.speed)));
    // This part's trials of each group, in the group's (object, seed) order.
    let mut specs: Vec<TrialSpec> = Vec::new();
    let mut spec_group = Vec::new();
    for (g, (kind, speed)) in groups.iter().enumerate() {
        for (i, o) in objects.iter().enumerate() {
            for k in 0..args.trials_per_object {
                if args
                    .shard
                    .is_some_and(|s| !s.owns(i, k, args.trials_per_object))
                {
                    continue;
                }
                spec_group.push(g);
                specs.push(r.spec(&c.synthesizer, latency, o, c.seed + k, *speed, *kind));
            }
        }
    }
    let n_table = specs.len();
    // Fig. 6: one static and one dynamic trial of the default controller (whole runs only).
    if args.shard.is_none() {
        specs.extend([0.0, args.speed].map(|v| {
            r.spec(
                &c.synthesizer,
                latency,
                &objects[0],
                c.seed,
                v,
                ControllerKind::Switching,
            )
        }));
    }
    out_dir(&args.out)?;
    let t0 = Instant::now();
    let results = run_batch(&specs, c.jobs, "experiment 2")?;
    let wall_s = t0.elapsed().as_secs_f64();
    let mut recs = records(&specs, results)?;
    let fig = recs.split_off(n_table);
    let rows: Vec<RateRow> = groups
        .iter()
        .enumerate()
        .map(|(g, (kind, speed))| {
            let members = recs
                .iter()
                .zip(&spec_group)
                .filter(|(_, sg)| **sg == g)
                .map(|(rec, _)| &rec.report);
            RateRow::from_reports(kind.name(), *speed, c.latency_ms, members)
        })
        .collect();
    let table = Table1 {
        speed_m_s: args.speed,
        trials_per_object: args.trials_per_object,
        first_seed: c.seed,
        latency_ms: c.latency_ms,
        measured_latency: r.latency.measured,
        header: r.header_lines().lines().map(String::from).collect(),
        synthesizer: c.synthesizer.synthesizer.name().to_string(),
        objects: objects.clone(),
        rows,
        trials: recs.iter().map(|r| r.report.clone()).collect(),
        shard: args.shard,
    };
    let timing = Timing {
        jobs: c.jobs,
        wall_s,
        trials: specs.len(),
        mean_trial: mean_profile(&recs),
    };
    write_tables(&args.out, &table, &timing)?;
    if let Some(s) = args.shard {
        println!(
            "part {}/{} of Experiment 2: {} trials written to {}; combine the parts with \
             `vsgrasp merge`",
            s.index,
            s.count,
            n_table,
            args.out.join("table1.json").display()
        );
        return Ok(());
    }
    let series = [
        error_series(
            &format!("static {} (seed {})", objects[0], c.seed),
            &fig[0].log,
        ),
        error_series(
            &format!(
                "moving {} at {} m/s (seed {})",
                objects[0], args.speed, c.seed
            ),
            &fig[1].log,
        ),
    ];
    let markers = state_changes(&fig[1].log);
    line_chart(
        &args.out.join("fig6_feature_error"),
        &LineChart {
            title: "Experiment 2: mean feature error, switching controller",
            x_label: "time (s)",
            y_label: "mean feature error (px)",
            series: &series,
            markers: &markers,
        },
    )?;
    let md = report_md(&table, &timing, true)?;
    write(&args.out, "table1.md", &md)?;
    println!("{md}");
    Ok(())
}

/// Write `table1.json` and `timing.json`.
fn write_tables<T: Serialize>(
    out: &Path,
    table: &Table1<T>,
    timing: &Timing,
) -> Result<(), String> {
    let json = serde_json::to_string_pretty(table).map_err(|e| e.to_string())?;
    write(out, "table1.json", &json)?;
    write(
        out,
        "timing.json",
        &serde_json::to_string_pretty(timing).map_err(|e| e.to_string())?,
    )?;
    Ok(())
}

/// What `vsgrasp merge` needs of a trial to put it in the whole run's order.
#[derive(Deserialize)]
struct TrialKey {
    object: String,
    seed: u64,
    speed_m_s: f64,
    controller: String,
}

/// `vsgrasp merge` of Experiment 2 parts: `table1.json` (byte for byte what the whole run
/// writes), `timing.json` (the parts' wall times added) and `table1.md` (without Fig. 6, which
/// only a whole run draws). Returns the Markdown.
pub fn merge(parts: &[PathBuf], out: &Path) -> Result<String, String> {
    type Part = Table1<Box<RawValue>>;
    let mut read: Vec<(PathBuf, (Part, Timing))> = Vec::new();
    for p in parts {
        let table: Part = read_part(p)?;
        let timing: Timing = read_part(&p.with_file_name("timing.json"))?;
        read.push((p.clone(), (table, timing)));
    }
    let tables: Vec<(PathBuf, Part, Timing)> = in_part_order(read, |(t, _)| t.shard)?
        .into_iter()
        .map(|(p, (t, timing))| (p, t, timing))
        .collect();
    let first = &tables[0].1;
    let mut rows: Vec<RateRow> = first.rows.iter().map(empty_like).collect();
    let mut trials: Vec<((usize, usize, u64), Box<RawValue>)> = Vec::new();
    let mut timing = Timing {
        jobs: tables[0].2.jobs,
        wall_s: 0.0,
        trials: 0,
        mean_trial: TrialProfile::default(),
    };
    let all: usize = tables.iter().map(|(_, t, _)| t.trials.len()).sum();
    for (path, t, part_timing) in &tables {
        let same = t.speed_m_s == first.speed_m_s
            && t.trials_per_object == first.trials_per_object
            && t.first_seed == first.first_seed
            && t.latency_ms == first.latency_ms
            && t.measured_latency == first.measured_latency
            && t.header == first.header
            && t.synthesizer == first.synthesizer
            && t.objects == first.objects
            && t.rows.len() == rows.len();
        if !same {
            return Err(format!(
                "{} and {} are parts of different runs",
                tables[0].0.display(),
                path.display()
            ));
        }
        for (total, part) in rows.iter_mut().zip(&t.rows) {
            absorb_row(total, part, &first.objects);
        }
        for raw in &t.trials {
            let k: TrialKey = serde_json::from_str(raw.get())
                .map_err(|e| format!("{}: a trial without its key ({e})", path.display()))?;
            let group = first
                .rows
                .iter()
                .position(|r| r.controller == k.controller && r.speed_m_s == k.speed_m_s)
                .ok_or_else(|| format!("{}: a trial of no row", path.display()))?;
            let object = first
                .objects
                .iter()
                .position(|o| *o == k.object)
                .ok_or_else(|| format!("{}: a trial of no listed object", path.display()))?;
            trials.push(((group, object, k.seed), raw.clone()));
        }
        timing.wall_s += part_timing.wall_s;
        timing.trials += part_timing.trials;
        let w = t.trials.len() as f64 / all.max(1) as f64;
        let (m, p) = (&mut timing.mean_trial, &part_timing.mean_trial);
        m.total_s += p.total_s * w;
        m.render_s += p.render_s * w;
        m.grasp_s += p.grasp_s * w;
        m.perception_s += p.perception_s * w;
        m.control_s += p.control_s * w;
    }
    trials.sort_by_key(|(key, _)| *key);
    let whole = Table1 {
        speed_m_s: first.speed_m_s,
        trials_per_object: first.trials_per_object,
        first_seed: first.first_seed,
        latency_ms: first.latency_ms,
        measured_latency: first.measured_latency,
        header: first.header.clone(),
        synthesizer: first.synthesizer.clone(),
        objects: first.objects.clone(),
        rows,
        trials: trials.into_iter().map(|(_, t)| t).collect(),
        shard: None,
    };
    out_dir(out)?;
    write_tables(out, &whole, &timing)?;
    let md = report_md(&whole, &timing, false)?;
    write(out, "table1.md", &md)?;
    Ok(md)
}

fn report_md<T>(t: &Table1<T>, timing: &Timing, figures: bool) -> Result<String, String> {
    let m = &timing.mean_trial;
    let figures = if figures {
        "## Figures\n\n- [fig6_feature_error.png](fig6_feature_error.png) \
         ([svg](fig6_feature_error.svg)): mean feature error vs time, one static and one moving \
         trial (paper Fig. 6); grey lines mark state changes of the moving trial.\n\n"
    } else {
        "Merged from parts (`vsgrasp merge`): Fig. 6 is drawn by a whole run only.\n\n"
    };
    Ok(format!(
        "# Experiment 2: grasping trials (simulated Panda + D415)\n\n\
         {}\n\n{} objects × {} trials each (seeds {}–{}), moving objects at up to {} m/s, grasp \
         synthesiser: {}. Success = the object is in the hand after the lift (simulator \
         truth).\n\n## Table 1\n\n{}\n## Failure modes\n\n{}\n## Objects no grasp fits\n\n{}\n\
         {figures}\
         ## Benchmark\n\n{} trials in {:.1} s wall with `--jobs {}` on this machine; per trial \
         (mean) {:.2} s: render {:.2} s, grasp synthesis {:.2} s, perception {:.2} s, control \
         and simulation {:.2} s.\n\nEvery trial is in `table1.json`; rerun one with `vsgrasp \
         sim --object O --seed S --speed V --controller C`.\n",
        t.header.join("  \n"),
        t.objects.len(),
        t.trials_per_object,
        t.first_seed,
        t.first_seed + t.trials_per_object - 1,
        t.speed_m_s,
        t.synthesizer,
        rate_table_md(&t.rows, &t.objects),
        failure_table_md(&t.rows),
        no_fit_md(&t.rows, &t.objects)?,
        timing.trials,
        timing.wall_s,
        timing.jobs,
        m.total_s,
        m.render_s,
        m.grasp_s,
        m.perception_s,
        m.control_s,
    ))
}
