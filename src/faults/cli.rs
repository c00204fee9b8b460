//! `vsgrasp faults`.

use super::{markdown, run_matrix, summarise, Scenario};
use controller::config::ControllerKind;
use std::path::PathBuf;

#[derive(Debug, Clone, clap::Args)]
pub struct FaultsArgs {
    /// Seeds per scenario and controller (0..N).
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Controllers to run, comma-separated.
    #[arg(long, value_parser = crate::cli_values::controller_kind(), value_delimiter = ',',
          default_values_t = [ControllerKind::Switching, ControllerKind::PbvsOpenLoop, ControllerKind::SwitchingFeedback, ControllerKind::SwitchingFf])]
    pub controllers: Vec<ControllerKind>,
    /// Scenarios to run, comma-separated (default: all).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub scenarios: Vec<Scenario>,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Write faults.md and faults.json (every trial) into this folder.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub world: crate::world_arg::WorldArgs,
}

/// `vsgrasp faults`: run the matrix, print the Markdown table, write the files; an error (so a
/// non-zero exit) when any invariant is broken.
pub fn run(args: &FaultsArgs) -> Result<(), String> {
    if args.seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    if args.controllers.is_empty() {
        return Err("--controllers needs at least one controller".into());
    }
    let scenarios: Vec<Scenario> = if args.scenarios.is_empty() {
        Scenario::ALL.to_vec()
    } else {
        args.scenarios.clone()
    };
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let world = &args.world.world;
    // The matrix's seeds start at 0: calibrate with seed 0 as well.
    let hand_eye = crate::world_arg::HandEye::resolve(world, None, 0)?;
    let rows = run_matrix(
        &scenarios,
        args.seeds,
        &args.controllers,
        jobs,
        world,
        &hand_eye,
    )?;
    let md = format!(
        "{}  \n{}\n\n{}",
        world.header_line(),
        hand_eye.header_line(world),
        markdown(&rows, args.seeds)
    );
    println!("{md}");
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create --out {}: {e}", dir.display()))?;
        let json = serde_json::json!({
            "seeds": args.seeds,
            "world": world.header_line(),
            "hand_eye": hand_eye.header_line(world),
            "cells": summarise(&rows),
            "trials": rows,
        });
        let write = |name: &str, text: String| {
            let p = dir.join(name);
            std::fs::write(&p, text).map_err(|e| format!("cannot write {}: {e}", p.display()))
        };
        write("faults.md", md)?;
        write(
            "faults.json",
            serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?,
        )?;
    }
    let broken = rows.iter().filter(|r| !r.violations.is_empty()).count();
    if broken > 0 {
        return Err(format!(
            "{broken} of {} trials broke a safety invariant (listed above)",
            rows.len()
        ));
    }
    Ok(())
}
