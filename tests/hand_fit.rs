//! The approach's hand check on objects no one here designed (pybullet's meshes, from the
//! tuning set `random:0-99`): GG-CNN's own grasp on `random:5` and `random:38` lays the jaw
//! across a body wider than the 80 mm opening; with the open hand laid over the height map
//! first, the controller takes a grasp the hand fits and holds them. Static, tuning seed 1001,
//! the `d415` world on its own hand-eye calibration, 33 ms latency; success by the simulator's
//! truth after the lift.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

use controller::config::{ControllerConfig, ControllerKind};
use sim_hal::GraspVerdict;
use vsgrasp::batch::{run_batch, TrialSpec};
use vsgrasp::sim_cli::SynthesizerArgs;
use vsgrasp::trial::Latency;
use vsgrasp::world_arg::{parse_world, HandEye};

#[test]
fn the_hand_check_turns_misses_into_grasps() {
    const SEED: u64 = 1001;
    let world = parse_world("d415").unwrap();
    let ee_T_cam = HandEye::resolve(&world, None, SEED).unwrap().ee_T_cam();
    let objects = ["random:5", "random:38"];
    let mut specs = Vec::new();
    for enabled in [true, false] {
        for object in objects {
            let mut cfg = ControllerConfig::default();
            cfg.approach.hand_fit.enabled = enabled;
            specs.push(TrialSpec {
                sim: world.trial(object, SEED, 0.0),
                controller: ControllerKind::Switching,
                cfg,
                latency: Latency::modelled(1.0 / 30.0),
                synthesizer: SynthesizerArgs::ggcnn(),
                controller_ee_T_cam: ee_T_cam,
            });
        }
    }
    let results = run_batch(&specs, 2, "hand fit").unwrap();
    for (k, r) in results.iter().enumerate() {
        let r = r.as_ref().unwrap();
        let enabled = k < objects.len();
        println!(
            "{} hand fit {enabled}: held {} verdict {:?}",
            r.report.object, r.report.truth_held, r.report.truth_grasp_verdict
        );
        assert_eq!(r.report.truth.limit_violations, 0);
        if enabled {
            assert!(
                r.report.truth_held,
                "{} not held with the hand fit",
                r.report.object
            );
        } else {
            assert_eq!(
                r.report.truth_grasp_verdict,
                Some(GraspVerdict::WiderThanOpening),
                "{}: GG-CNN's own grasp",
                r.report.object
            );
        }
    }
}
