//! Grasp rate vs object speed (and, with `--latencies-ms`, perception latency) for each
//! controller: where each one breaks.

use super::shard::{absorb_row, empty_like, in_part_order, read_part, Shard};
use super::{
    objects, out_dir, rate_table_md, records, wilson_interval_95, write, CommonArgs, RateRow,
};
use crate::batch::{run_batch, TrialSpec};
use crate::plot::{line_chart, LineChart, Series};
use crate::trial::Latency;
use controller::config::ControllerKind;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Peak object speeds (m/s).
    #[arg(long, value_delimiter = ',', default_value = "0,0.02,0.05,0.1,0.15")]
    pub speeds: Vec<f64>,
    #[arg(
        long,
        value_parser = crate::cli_values::controller_kind(),
        value_delimiter = ',',
        default_value = "pbvs-open-loop,switching,switching-feedback,switching-ff"
    )]
    pub controllers: Vec<ControllerKind>,
    /// Perception latencies to sweep (ms); default: `--latency-ms` alone.
    #[arg(long, value_delimiter = ',')]
    pub latencies_ms: Option<Vec<f64>>,
    #[arg(long, default_value_t = 2)]
    pub trials_per_object: u64,
    /// Objects (default: the eight textured household objects); also pybullet's meshes:
    /// `random:A-B` (0–999), `mesh:mug`, `toys` (`scripts/meshes.sh setup` fetches them).
    #[arg(long, value_delimiter = ',')]
    pub objects: Option<Vec<String>>,
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, default_value = "out/sweep")]
    pub out: PathBuf,
    /// Run only part K of N of the trials (0 ≤ K < N), for a job array; combine the parts'
    /// `sweep.json` with `vsgrasp merge` (docs/sharding.md).
    #[arg(long, value_name = "K/N", value_parser = super::shard::parse_shard)]
    pub shard: Option<Shard>,
}

/// `sweep.json`: the grid and a row per (controller, latency, speed). A part of a sharded run
/// (`--shard K/N`) says which; `vsgrasp merge` adds the parts' rows up.
#[derive(Debug, Serialize, Deserialize)]
pub struct SweepReport {
    pub speeds_m_s: Vec<f64>,
    pub latencies_ms: Vec<f64>,
    pub trials_per_object: u64,
    pub first_seed: u64,
    /// The world, the controller's mount and the latency, as the report's header says.
    pub header: Vec<String>,
    pub measured_latency: bool,
    pub objects: Vec<String>,
    pub rows: Vec<RateRow>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
}

pub fn run(args: &SweepArgs) -> Result<(), String> {
    if args.speeds.is_empty() || args.controllers.is_empty() || args.trials_per_object == 0 {
        return Err("--speeds, --controllers and --trials-per-object must not be empty".into());
    }
    for v in &args.speeds {
        super::check_speed(*v)?;
    }
    let r = args.common.resolve()?;
    if r.latency.measured && args.latencies_ms.is_some() {
        return Err(
            "--measured-latency measures each frame's latency: leave out --latencies-ms".into(),
        );
    }
    let latencies_ms = args
        .latencies_ms
        .clone()
        .unwrap_or_else(|| vec![args.common.latency_ms]);
    for l in &latencies_ms {
        if !(l.is_finite() && (0.0..=500.0).contains(l)) {
            return Err(format!("--latencies-ms {l} must be in [0, 500]"));
        }
    }
    let objects = objects(&args.objects)?;
    let c = &args.common;
    // (group, spec): every (controller, latency, speed) over this part's (object, seed) pairs.
    let mut specs: Vec<TrialSpec> = Vec::new();
    let mut spec_group = Vec::new();
    let mut groups = Vec::new();
    for kind in &args.controllers {
        for l in &latencies_ms {
            for v in &args.speeds {
                for (i, o) in objects.iter().enumerate() {
                    for k in 0..args.trials_per_object {
                        if args
                            .shard
                            .is_some_and(|s| !s.owns(i, k, args.trials_per_object))
                        {
                            continue;
                        }
                        spec_group.push(groups.len());
                        specs.push(r.spec(
                            &c.synthesizer,
                            Latency {
                                modelled_s: l / 1000.0,
                                ..r.latency
                            },
                            o,
                            c.seed + k,
                            *v,
                            *kind,
                        ));
                    }
                }
                groups.push((*kind, *v, *l));
            }
        }
    }
    out_dir(&args.out)?;
    let results = run_batch(&specs, c.jobs, "speed sweep")?;
    let recs = records(&specs, results)?;
    let rows: Vec<RateRow> = groups
        .iter()
        .enumerate()
        .map(|(g, (kind, v, l))| {
            let members = recs
                .iter()
                .zip(&spec_group)
                .filter(|(_, sg)| **sg == g)
                .map(|(rec, _)| &rec.report);
            RateRow::from_reports(kind.name(), *v, *l, members)
        })
        .collect();
    let report = SweepReport {
        speeds_m_s: args.speeds.clone(),
        latencies_ms,
        trials_per_object: args.trials_per_object,
        first_seed: c.seed,
        header: r.header_lines().lines().map(String::from).collect(),
        measured_latency: r.latency.measured,
        objects,
        rows,
        shard: args.shard,
    };
    let md = write_report(&args.out, &report)?;
    println!("{md}");
    Ok(())
}

/// How far apart neighbouring controllers are drawn at one speed (cm/s).
const DODGE_CM_S: f64 = 0.15;

/// Write `sweep.json`, and for a whole sweep also `sweep.md` and the chart; the Markdown.
pub fn write_report(out: &Path, report: &SweepReport) -> Result<String, String> {
    write(
        out,
        "sweep.json",
        &serde_json::to_string_pretty(report).map_err(|e| e.to_string())?,
    )?;
    let table = rate_table_md(&report.rows, &report.objects);
    if let Some(s) = report.shard {
        return Ok(format!(
            "Part {}/{} of a sweep (`vsgrasp merge` combines the parts):\n\n{table}",
            s.index, s.count
        ));
    }
    let mut series: Vec<Series> = Vec::new();
    for r in &report.rows {
        let label = if report.latencies_ms.len() > 1 {
            format!("{}, {:.0} ms", r.controller, r.latency_ms)
        } else {
            r.controller.clone()
        };
        let x = r.speed_m_s * 100.0;
        let point = (x, r.rate * 100.0);
        let bar =
            wilson_interval_95(r.grasped, r.trials).map(|(lo, hi)| (x, 100.0 * lo, 100.0 * hi));
        let s = match series.iter_mut().position(|s| s.label == label) {
            Some(i) => &mut series[i],
            None => {
                series.push(Series::line(label, Vec::new()));
                series.last_mut().unwrap()
            }
        };
        s.points.push(point);
        s.intervals.extend(bar);
    }
    // The controllers' points and error bars side by side at each speed, not on top of each
    // other: series i of n is drawn shifted by (i − (n − 1)/2) · DODGE_CM_S (±0.3 cm/s for 5).
    let n = series.len() as f64;
    for (i, s) in series.iter_mut().enumerate() {
        let dx = (i as f64 - (n - 1.0) / 2.0) * DODGE_CM_S;
        s.points.iter_mut().for_each(|p| p.0 += dx);
        s.intervals.iter_mut().for_each(|b| b.0 += dx);
    }
    line_chart(
        &out.join("sweep"),
        &LineChart {
            title: "Grasp rate vs object speed (bars: 95 % Wilson intervals; series shifted apart)",
            x_label: "peak object speed (cm/s)",
            y_label: "grasp rate (%)",
            series: &series,
            markers: &[],
        },
    )?;
    let md = format!(
        "# Grasp rate vs object speed\n\n{}\n\n{} objects × {} trials per speed and controller \
         (seeds {}–{}).\n\n{table}\n![sweep](sweep.png)\n",
        report.header.join("  \n"),
        report.objects.len(),
        report.trials_per_object,
        report.first_seed,
        report.first_seed + report.trials_per_object - 1,
    );
    write(out, "sweep.md", &md)?;
    Ok(md)
}

/// `vsgrasp merge` of sweep parts: the rows added up into the whole sweep's report.
pub fn merge(parts: &[PathBuf], out: &Path) -> Result<String, String> {
    let read: Vec<(PathBuf, SweepReport)> = parts
        .iter()
        .map(|p| read_part(p).map(|r| (p.clone(), r)))
        .collect::<Result<_, _>>()?;
    let reports = in_part_order(read, |r: &SweepReport| r.shard)?;
    let (first_path, first) = &reports[0];
    let mut rows: Vec<RateRow> = first.rows.iter().map(empty_like).collect();
    for (path, r) in &reports {
        let same = r.speeds_m_s == first.speeds_m_s
            && r.latencies_ms == first.latencies_ms
            && r.trials_per_object == first.trials_per_object
            && r.first_seed == first.first_seed
            && r.header == first.header
            && r.measured_latency == first.measured_latency
            && r.objects == first.objects
            && r.rows.len() == rows.len();
        if !same {
            return Err(format!(
                "{} and {} are parts of different sweeps",
                first_path.display(),
                path.display()
            ));
        }
        for (total, part) in rows.iter_mut().zip(&r.rows) {
            absorb_row(total, part, &first.objects);
        }
    }
    let whole = SweepReport {
        speeds_m_s: first.speeds_m_s.clone(),
        latencies_ms: first.latencies_ms.clone(),
        trials_per_object: first.trials_per_object,
        first_seed: first.first_seed,
        header: first.header.clone(),
        measured_latency: first.measured_latency,
        objects: first.objects.clone(),
        rows,
        shard: None,
    };
    out_dir(out)?;
    write_report(out, &whole)
}
