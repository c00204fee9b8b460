//! GG-CNN in the closed loop (the paper's system: GG-CNN → PBVS → IBVS): floors on the grasp
//! rate of the default `switching` controller on small fixed sets of moving trials, so that a
//! change that breaks GG-CNN grasping, or the feed-forward at speed, fails CI instead of only
//! moving a README number. Each set: the eight household objects at one speed, one seed, 33 ms
//! latency; success by the simulator's truth after the lift, and no Panda limit broken.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

use controller::config::{ControllerConfig, ControllerKind};
use nalgebra::Isometry3;
use vsgrasp::batch::{run_batch, TrialSpec};
use vsgrasp::sim_cli::SynthesizerArgs;
use vsgrasp::trial::Latency;
use vsgrasp::world_arg::{parse_world, HandEye, World};

/// Grasp the eight objects moving at up to `speed_m_s` in `world` with seed `seed`, the
/// controller on `ee_T_cam` (`None`: the true mount); print each trial and return how many
/// were held.
fn held_of_eight(
    world: &World,
    seed: u64,
    speed_m_s: f64,
    ee_T_cam: Option<Isometry3<f64>>,
) -> usize {
    let specs: Vec<TrialSpec> = sim_hal::objects::textured_objects()
        .map(|object| TrialSpec {
            sim: world.trial(object, seed, speed_m_s),
            controller: ControllerKind::Switching,
            cfg: ControllerConfig::default(),
            latency: Latency::modelled(1.0 / 30.0),
            synthesizer: SynthesizerArgs::ggcnn(),
            controller_ee_T_cam: ee_T_cam,
        })
        .collect();
    assert_eq!(specs.len(), 8);
    let results = run_batch(&specs, 2, "ggcnn floor").unwrap();
    let mut held = 0;
    for r in &results {
        let r = r.as_ref().unwrap();
        println!(
            "{:12} held {} verdict {:?} outcome {:?}",
            r.report.object,
            r.report.truth_held,
            r.report.truth_grasp_verdict,
            r.report.summary.outcome
        );
        assert_eq!(r.report.truth.limit_violations, 0, "{}", r.report.object);
        held += usize::from(r.report.truth_held);
    }
    held
}

/// [`held_of_eight`] in the `d415` world, the controller on a hand-eye calibration made on it
/// with the same seed (never the true mount).
fn held_of_eight_in_d415(seed: u64, speed_m_s: f64) -> usize {
    let world = parse_world("d415").unwrap();
    let ee_T_cam = HandEye::resolve(&world, None, seed).unwrap().ee_T_cam();
    assert!(
        ee_T_cam.is_some(),
        "the d415 world never hands over the true mount"
    );
    held_of_eight(&world, seed, speed_m_s, ee_T_cam)
}

/// The `ideal` world, seed 201: a CI set, neither a tuning nor a report seed of the README's
/// tables. The floor is what the controller grasped on it when the test was written (6/8: the
/// soup can closed on nothing, the cube off-centre); with the window fixed on the table it
/// grasps 7/8 (the soup can missed); the default `switching` with feed-forward and
/// re-acquisition passes it too. The broken state this guards against grasped 2 of 16.
#[test]
fn switching_with_ggcnn_grasps_at_least_six_of_eight_moving_objects() {
    let held = held_of_eight(&World::ideal(), 201, 0.05, None);
    assert!(
        held >= 6,
        "GG-CNN + switching grasped {held}/8 moving objects (floor 6)"
    );
}

/// The realistic `d415` world (stereo depth, delivery delay, tracking lag, encoder noise;
/// docs/worlds.md) with nothing true handed to the controller: its mount is a hand-eye
/// calibration made on the same world first. Report seed 10201 (never tuned on). When the test
/// was written the controller (today's `switching-feedback`) grasped 7/8 of this set (the cube
/// closed off-centre; `vsgrasp experiment2 --world d415 --trials-per-object 1 --seed 10201
/// --controllers switching-feedback --static-controllers` runs the same trials); the floor is
/// one below, as for the `ideal` set. The default `switching` passes it too.
#[test]
fn switching_with_ggcnn_grasps_moving_objects_in_the_d415_world() {
    let held = held_of_eight_in_d415(10201, 0.05);
    assert!(
        held >= 6,
        "GG-CNN + switching grasped {held}/8 moving objects in the d415 world (floor 6)"
    );
}

/// Fast objects, 15 cm/s, in the `d415` world: the feed-forward's floor. CI seed 202 (neither a
/// tuning nor a report seed). When the test was written `switching` grasped 6/8 of this set and
/// `switching-feedback`, without feed-forward, 0/8 (`vsgrasp experiment2 --world d415
/// --trials-per-object 1 --seed 202 --speed 0.15 --controllers switching,switching-feedback
/// --static-controllers`); the floor is one below.
#[test]
fn switching_with_ggcnn_grasps_fast_objects_in_the_d415_world() {
    let held = held_of_eight_in_d415(202, 0.15);
    assert!(
        held >= 5,
        "GG-CNN + switching grasped {held}/8 objects moving at 15 cm/s in the d415 world (floor 5)"
    );
}
