//! The approach's hand check on objects no one here designed (pybullet's meshes, from the
//! tuning set `random:0-99`): GG-CNN's own grasp on `random:5` and `random:38` lays the jaw
//! across a body wider than the 80 mm opening; with the open hand laid over the height map
//! first, the controller takes a grasp the hand fits and holds them. Static, tuning seed 1001,
//! the `d415` world on its own hand-eye calibration, 33 ms latency; success by the simulator's
//! truth after the lift. The D415's flying pixels left out of the height map: the 70 mm
//! wallet in the 80 mm hand. Where nothing has fitted, a wider search along a bar; where the
//! hand fits nothing, no closing.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

#[path = "common/d415_static.rs"]
mod d415_static;

use controller::config::{ControllerConfig, ControllerKind};
use controller::machine::{AbortReason, Outcome};
use sim_hal::GraspVerdict;
use vsgrasp::batch::{run_batch, TrialSpec};
use vsgrasp::sim_cli::SynthesizerArgs;
use vsgrasp::trial::Latency;
use vsgrasp::world_arg::{parse_world, HandEye};

/// How static trials of `switching` on tuning meshes end (tuning seed 1001, `d415` on its own
/// calibration, 33 ms), each object with its configuration: the outcome, the simulator's
/// verdict and whether it held the object after the lift; none may break a limit.
fn static_ends(
    variants: Vec<(&str, ControllerConfig)>,
) -> Vec<(Outcome, Option<GraspVerdict>, bool)> {
    let specs = d415_static::static_specs(1001, variants);
    run_batch(&specs, 2, "static meshes")
        .unwrap()
        .iter()
        .map(|r| {
            let r = r.as_ref().unwrap();
            assert_eq!(r.report.truth.limit_violations, 0);
            (
                r.report.summary.outcome.clone(),
                r.report.truth_grasp_verdict,
                r.report.truth_held,
            )
        })
        .collect()
}

#[test]
fn the_hand_check_turns_misses_into_grasps() {
    let objects = ["random:5", "random:38"];
    let mut variants = Vec::new();
    for enabled in [true, false] {
        for object in objects {
            let mut cfg = ControllerConfig::default();
            cfg.approach.hand_fit.enabled = enabled;
            variants.push((object, cfg));
        }
    }
    let ends = static_ends(variants);
    for (k, (_, verdict, held)) in ends.iter().enumerate() {
        let (object, enabled) = (objects[k % objects.len()], k < objects.len());
        println!("{object} hand fit {enabled}: held {held} verdict {verdict:?}");
        if enabled {
            assert!(held, "{object} not held with the hand fit");
        } else {
            assert_eq!(
                *verdict,
                Some(GraspVerdict::WiderThanOpening),
                "{object}: GG-CNN's own grasp"
            );
        }
    }
}

/// The wallet (70 mm across, in the 80 mm hand) moving at 5 cm/s in the `d415` world, with the
/// D415's flying pixels — the veil from its far edge down to the table behind it, which read it
/// 75–78 mm wide on the height map — left out: held. Before the pads' faces were sampled across
/// the whole pad the open hand then fitted it nowhere with them in the map (GG-CNN's own grasp
/// landed a finger on it); since, it is held either way on tuning seeds 7001–7008 (`vsgrasp
/// sweep --world d415 --speeds 0.05 --objects wallet --trials-per-object 8 --seed 7001`, with
/// `approach.hand_fit.flying_jump_m = 1.0`: 8/8), so the filter itself is tested in
/// `control::flying_pixels`. Tuning seed 7008 on the calibration of seed 7001 (as `vsgrasp
/// sweep --seed 7001` makes it), 33 ms latency.
#[test]
fn the_wallet_fits_the_hand_with_flying_pixels_left_out() {
    let world = parse_world("d415").unwrap();
    let ee_T_cam = HandEye::resolve(&world, None, 7001).unwrap().ee_T_cam();
    let spec = TrialSpec {
        sim: world.trial("wallet", 7008, 0.05),
        controller: ControllerKind::Switching,
        cfg: ControllerConfig::default(),
        latency: Latency::modelled(1.0 / 30.0),
        synthesizer: SynthesizerArgs::ggcnn(),
        controller_ee_T_cam: ee_T_cam,
    };
    let results = run_batch(&[spec], 1, "wallet").unwrap();
    let r = results[0].as_ref().unwrap();
    assert_eq!(r.report.truth.limit_violations, 0);
    assert_eq!(
        (r.report.truth_held, r.report.truth_grasp_verdict),
        (true, Some(GraspVerdict::Held))
    );
}

/// Where the open hand fits no grasp on any approach frame the controller stops at the handover
/// and does not close: tuning meshes `random:44` (GG-CNN's own grasp then lands a finger on
/// it, `WiderThanOpening`) and `random:76` (no vertical grasp of the open hand holds it, by the
/// simulator's search).
#[test]
fn no_grasp_the_hand_fits_is_refused_before_closing() {
    let with_refusal = |refuse_after_frames| {
        let mut cfg = ControllerConfig::default();
        cfg.approach.hand_fit.refuse_after_frames = refuse_after_frames;
        cfg
    };
    let ends = static_ends(vec![
        ("random:44", with_refusal(5)),
        ("random:76", with_refusal(5)),
        ("random:44", with_refusal(0)),
    ]);
    let refused = (Outcome::Aborted(AbortReason::NoGraspFits), None, false);
    assert_eq!(ends[0], refused, "{ends:?}");
    assert_eq!(ends[1], refused, "{ends:?}");
    assert_eq!(
        ends[2].1,
        Some(GraspVerdict::WiderThanOpening),
        "closed on GG-CNN's grasp: {ends:?}"
    );
}

/// A bar (tuning mesh `random:21`) on which GG-CNN's peaks sit by its end, where the 20 mm
/// pads find no face within the usual 6 mm shifts: with the wider search made while nothing
/// has fitted (`unfitted_side_shift_m`) the hand fits further along it and holds it; without
/// (the wide shift no wider than the usual one) every frame finds nothing and the approach
/// refuses.
#[test]
fn an_unfitted_grasp_is_looked_for_further_along_a_bar() {
    let mut narrow = ControllerConfig::default();
    narrow.approach.hand_fit.unfitted_side_shift_m = narrow.approach.hand_fit.max_side_shift_m;
    let ends = static_ends(vec![
        ("random:21", ControllerConfig::default()),
        ("random:21", narrow),
    ]);
    assert!(ends[0].2, "{ends:?}");
    assert_eq!(
        ends[1],
        (Outcome::Aborted(AbortReason::NoGraspFits), None, false),
        "{ends:?}"
    );
}
