//! The `vsgrasp` command line.

use clap::{Parser, Subcommand};
use std::process::ExitCode;
use vsgrasp::{calibrate_cli, sim_view};

#[derive(Debug, Parser)]
#[command(
    name = "vsgrasp",
    version,
    about = "Closed-loop visual grasping of moving objects"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Render the simulated world (colour + false-colour depth PNGs) from a chosen height.
    SimView(sim_view::SimViewArgs),
    /// Hand-eye calibration of the wrist camera: writes ee_T_cam and its quality to a TOML file.
    Calibrate(calibrate_cli::CalibrateArgs),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::SimView(args) => sim_view::run(args),
        Command::Calibrate(args) => calibrate_cli::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
