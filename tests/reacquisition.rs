//! Re-acquisition (issue 22): a hand passing over the object mid-servo hides every feature for
//! 1.2 s, longer than `servo.lost_features_timeout_s`. `switching` backs off until depth is valid, re-detects the grasp, hands over again and
//! grasps; the controllers without re-acquisition end `aborted(lost_features)` above the object.

use controller::config::ControllerKind;
use controller::machine::{AbortReason, Outcome};
use vsgrasp::batch::run_spec;
use vsgrasp::faults::Scenario;
use vsgrasp::world_arg::World;

fn passing_hand(controller: ControllerKind, seed: u64) -> vsgrasp::batch::TrialRecord {
    let spec = Scenario::PassingHand.trial_spec(&World::ideal(), None, seed, controller);
    run_spec(&spec).unwrap()
}

#[test]
fn features_lost_mid_servo_are_recovered_by_reacquisition() {
    let r = passing_hand(ControllerKind::Switching, 0);
    let s = &r.report.summary;
    assert_eq!(s.outcome, Outcome::Grasped, "{:#?}", s);
    assert!(r.report.truth_held);
    assert!(
        s.time_in_state_s.contains_key("reacquire"),
        "never re-acquired: {:?}",
        s.time_in_state_s
    );
    // Servo, Reacquire, then a second Approach → Servo: the states in the order they ran.
    let mut visits: Vec<&str> = Vec::new();
    for f in &r.log {
        if visits.last() != Some(&f.state) {
            visits.push(f.state);
        }
    }
    let back = visits.iter().position(|s| *s == "reacquire").unwrap();
    assert_eq!(visits[back - 1], "servo", "{visits:?}");
    assert_eq!(visits[back + 1], "approach", "{visits:?}");
    assert!(visits[back + 1..].contains(&"servo"), "{visits:?}");
    // Backing off moves the camera up: the TCP climbs while re-acquiring.
    let climbing: Vec<f64> = r
        .log
        .iter()
        .filter(|f| f.state == "reacquire")
        .map(|f| f.base_twist[2])
        .collect();
    assert!(climbing.iter().all(|vz| *vz > 0.0), "{climbing:?}");
    assert_eq!(s.limit_violations, 0);
}

#[test]
fn without_reacquisition_lost_features_abort_with_the_gripper_open() {
    let r = passing_hand(ControllerKind::SwitchingFeedback, 0);
    let s = &r.report.summary;
    assert_eq!(
        s.outcome,
        Outcome::Aborted(AbortReason::LostFeatures),
        "{:#?}",
        s
    );
    assert_eq!(r.report.truth.grasp_commands, 0);
}
