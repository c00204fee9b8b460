//! Grasp rate vs object speed for each controller: where each one breaks.

use super::{objects, out_dir, rate_table_md, records, write, CommonArgs, RateRow};
use crate::batch::{run_batch, TrialSpec};
use crate::config::ControllerKind;
use crate::plot::{line_chart, LineChart, Series};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Peak object speeds (m/s).
    #[arg(long, value_delimiter = ',', default_value = "0,0.02,0.05,0.1,0.15")]
    pub speeds: Vec<f64>,
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "pbvs-open-loop,switching,switching-ff"
    )]
    pub controllers: Vec<ControllerKind>,
    #[arg(long, default_value_t = 2)]
    pub trials_per_object: u64,
    /// Objects (default: the eight textured household objects).
    #[arg(long, value_delimiter = ',')]
    pub objects: Option<Vec<String>>,
    #[command(flatten)]
    pub common: CommonArgs,
    #[arg(long, default_value = "out/sweep")]
    pub out: PathBuf,
}

#[derive(Serialize)]
struct SweepReport {
    speeds_m_s: Vec<f64>,
    trials_per_object: u64,
    first_seed: u64,
    objects: Vec<String>,
    rows: Vec<RateRow>,
}

pub fn run(args: &SweepArgs) -> Result<(), String> {
    if args.speeds.is_empty() || args.controllers.is_empty() || args.trials_per_object == 0 {
        return Err("--speeds, --controllers and --trials-per-object must not be empty".into());
    }
    for v in &args.speeds {
        super::check_speed(*v)?;
    }
    let (cfg, latency_s) = args.common.resolve()?;
    let objects = objects(&args.objects)?;
    let c = &args.common;
    let mut specs: Vec<TrialSpec> = Vec::new();
    let mut groups = Vec::new();
    for kind in &args.controllers {
        for v in &args.speeds {
            groups.push((*kind, *v));
            for o in &objects {
                for k in 0..args.trials_per_object {
                    specs.push(c.spec(&cfg, latency_s, o, c.seed + k, *v, *kind));
                }
            }
        }
    }
    out_dir(&args.out)?;
    let results = run_batch(&specs, c.jobs, "speed sweep")?;
    let recs = records(&specs, results)?;
    let per_group = objects.len() * args.trials_per_object as usize;
    let rows: Vec<RateRow> = groups
        .iter()
        .zip(recs.chunks(per_group))
        .map(|((kind, v), chunk)| {
            let cond = if *v > 0.0 { "moving" } else { "static" };
            RateRow::from_reports(kind.name(), cond, *v, chunk.iter().map(|r| &r.report))
        })
        .collect();
    let series: Vec<Series> = args
        .controllers
        .iter()
        .map(|k| Series {
            label: k.name().into(),
            points: rows
                .iter()
                .filter(|r| r.controller == k.name())
                .map(|r| (r.speed_m_s * 100.0, r.rate * 100.0))
                .collect(),
        })
        .collect();
    line_chart(
        &args.out.join("sweep"),
        &LineChart {
            title: "Grasp rate vs object speed",
            x_label: "peak object speed (cm/s)",
            y_label: "grasp rate (%)",
            series: &series,
            markers: &[],
        },
    )?;
    let report = SweepReport {
        speeds_m_s: args.speeds.clone(),
        trials_per_object: args.trials_per_object,
        first_seed: c.seed,
        objects: objects.clone(),
        rows,
    };
    write(
        &args.out,
        "sweep.json",
        &serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?,
    )?;
    let md = format!(
        "# Grasp rate vs object speed\n\n{} objects × {} trials per speed and controller \
         (seeds {}–{}).\n\n{}\n![sweep](sweep.png)\n",
        objects.len(),
        args.trials_per_object,
        c.seed,
        c.seed + args.trials_per_object - 1,
        rate_table_md(&report.rows, &objects)
    );
    write(&args.out, "sweep.md", &md)?;
    println!("{md}");
    Ok(())
}
