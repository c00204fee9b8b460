//! A grasp that closed on nothing, tried again (`verify.regrasps`): on the tuning mesh
//! `random:7` (tuning seed 1002, static, the `d415` world on its own hand-eye calibration, GG-CNN,
//! 33 ms) the first grasp's pad meets a facet outside the friction cone and the object twists
//! out. Without a regrasp the trial ends there; with one, the hand rises with the fingers shut,
//! opens, approaches the object where it came to rest and holds it. Success by the simulator's
//! truth after the lift; no limit broken, the fingers never below the table clearance.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

#[path = "common/d415_static.rs"]
mod d415_static;

use controller::config::ControllerConfig;
use controller::machine::Outcome;
use sim_hal::GraspVerdict;
use vsgrasp::batch::run_batch;

#[test]
fn a_grasp_that_closed_on_nothing_is_tried_again_and_holds() {
    let variants = [0, 1]
        .into_iter()
        .map(|regrasps| {
            let mut cfg = ControllerConfig::default();
            cfg.verify.regrasps = regrasps;
            ("random:7", cfg)
        })
        .collect();
    let specs = d415_static::static_specs(1002, variants);
    let runs = run_batch(&specs, 2, "regrasp").unwrap();
    let [once, twice] = [0, 1].map(|k| &runs[k].as_ref().unwrap().report);
    for r in [once, twice] {
        assert_eq!(r.truth.limit_violations, 0, "{:?}", r.truth.first_violation);
        assert_eq!(r.summary.limit_violations, 0);
        assert!(r.truth.min_tcp_height_above_table_m > 0.003);
        assert_eq!(r.truth.first_grasp_verdict, Some(GraspVerdict::OffCentre));
    }
    // One attempt: the miss ends the trial, the hand does not rise or open again.
    assert!(matches!(once.summary.outcome, Outcome::Missed(_)));
    assert!(!once.truth_held);
    assert_eq!(once.truth.grasp_commands, 1);
    assert!(!once.summary.time_in_state_s.contains_key("regrasp"));
    // With a regrasp: a second approach and grasp, held after the lift.
    assert_eq!(twice.summary.outcome, Outcome::Grasped, "{twice:?}");
    assert!(twice.truth_held);
    assert_eq!(twice.truth_grasp_verdict, Some(GraspVerdict::Held));
    assert_eq!(twice.truth.grasp_commands, 2);
    assert!(twice.summary.time_in_state_s.contains_key("regrasp"));
    assert_eq!(twice.truth.finger_collisions, 0);
}
