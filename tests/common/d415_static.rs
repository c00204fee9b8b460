//! Static trials of `switching` with GG-CNN on the `d415` world, the controller on that world's
//! own hand-eye calibration, 33 ms latency: the set-up of the mesh tests.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

use controller::config::{ControllerConfig, ControllerKind};
use vsgrasp::batch::TrialSpec;
use vsgrasp::sim_cli::SynthesizerArgs;
use vsgrasp::trial::Latency;
use vsgrasp::world_arg::{parse_world, HandEye};

/// One trial spec per (object, configuration), all on `seed` (calibrated once).
pub fn static_specs(seed: u64, variants: Vec<(&str, ControllerConfig)>) -> Vec<TrialSpec> {
    let world = parse_world("d415").unwrap();
    let ee_T_cam = HandEye::resolve(&world, None, seed).unwrap().ee_T_cam();
    variants
        .into_iter()
        .map(|(object, cfg)| TrialSpec {
            sim: world.trial(object, seed, 0.0),
            controller: ControllerKind::Switching,
            cfg,
            latency: Latency::modelled(1.0 / 30.0),
            synthesizer: SynthesizerArgs::ggcnn(),
            controller_ee_T_cam: ee_T_cam,
        })
        .collect()
}
