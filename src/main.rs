#![allow(non_snake_case)]
use clap::{Parser, Subcommand};
use vsgrasp::grasp;

/// Closed-loop visual grasping of moving objects (Haviland, Dayoub, Corke).
#[derive(Debug, Parser)]
#[command(name = "vsgrasp", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a grasp synthesiser on a saved depth image; write Q/Φ/W maps and print the best grasp.
    GraspMaps(grasp::cli::GraspMapsArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::GraspMaps(args) => grasp::cli::run(args),
    };
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}
