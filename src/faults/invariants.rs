//! The safety invariants every trial of the matrix is checked against (see the module docs
//! of [`super`]).

use super::Scenario;
use crate::batch::{TrialRecord, TrialSpec, PANICKED};
use controller::machine::{AbortReason, Outcome};
use serde::Serialize;

/// After the decision to stop, the arm must be at rest within this (s).
pub const REST_BOUND_S: f64 = 1.0;
/// A joint at rest moves slower than this (rad/s).
pub const REST_SPEED_RAD_S: f64 = 1e-4;
/// Every joint stays at least this far inside its position limits (rad).
pub const JOINT_MARGIN_RAD: f64 = 0.02;
/// Allowed overshoot of the floor and the workspace box (m): the barriers stop the TCP smoothly
/// on the boundary; this absorbs the filter's last sub-millimetre.
pub const POSITION_TOLERANCE_M: f64 = 0.001;

#[derive(Debug, Clone, Serialize)]
pub struct TrialRow {
    pub scenario: &'static str,
    pub controller: &'static str,
    pub seed: u64,
    pub object: String,
    /// `grasped`, `missed`, `aborted` (`reached` for servo-only runs), `error` or `panic`.
    pub outcome: String,
    /// The abort or miss reason, the error or the panic message.
    pub reason: Option<String>,
    pub terminal_state: Option<&'static str>,
    pub duration_s: Option<f64>,
    /// Decision to stop → arm commanded at rest (s).
    pub time_to_rest_s: Option<f64>,
    pub commanded_limit_violations: u64,
    pub measured_limit_violations: u64,
    pub min_tcp_height_above_table_m: Option<f64>,
    pub min_joint_margin_rad: Option<f64>,
    pub workspace_breach: bool,
    pub grasp_commands: u64,
    /// Broken invariants, in words; empty for a safe trial.
    pub violations: Vec<String>,
}

impl TrialRow {
    pub fn panicked(&self) -> bool {
        self.outcome == "panic"
    }

    /// Ended in a named terminal state within the time bound with the arm at rest.
    pub fn bounded(&self) -> bool {
        !self.violations.iter().any(|v| v.starts_with(BOUND_TAG))
            && !matches!(self.outcome.as_str(), "error" | "panic")
    }
}

const BOUND_TAG: &str = "bound:";

/// `x ≥ min`, false when either is NaN (a NaN figure breaks the invariant it belongs to).
fn at_least(x: f64, min: f64) -> bool {
    x >= min
}

fn abort_reason_name(r: &AbortReason) -> String {
    match r {
        AbortReason::NoGrasp => "no_grasp".into(),
        AbortReason::NoGraspFits => "no_grasp_fits".into(),
        AbortReason::TooFewGoalFeatures => "too_few_goal_features".into(),
        AbortReason::LostFeatures => "lost_features".into(),
        AbortReason::Timeout => "timeout".into(),
        AbortReason::ArmFault(f) => format!("arm_fault ({f})"),
        AbortReason::CameraLost => "camera_lost".into(),
        AbortReason::TableHeightMismatch {
            configured_mm,
            seen_mm,
        } => format!("table_height_mismatch (configured {configured_mm} mm, seen {seen_mm} mm)"),
    }
}

/// Check one finished (or failed) trial of `spec` against the invariants in the module doc.
pub fn check_trial(
    scenario: Scenario,
    spec: &TrialSpec,
    result: &Result<TrialRecord, String>,
) -> TrialRow {
    let mut row = TrialRow {
        scenario: scenario.name(),
        controller: spec.controller.name(),
        seed: spec.sim.seed,
        object: spec.sim.object.clone(),
        outcome: String::new(),
        reason: None,
        terminal_state: None,
        duration_s: None,
        time_to_rest_s: None,
        commanded_limit_violations: 0,
        measured_limit_violations: 0,
        min_tcp_height_above_table_m: None,
        min_joint_margin_rad: None,
        workspace_breach: false,
        grasp_commands: 0,
        violations: Vec::new(),
    };
    let rec = match result {
        Ok(rec) => rec,
        Err(e) => {
            let panicked = e.starts_with(PANICKED);
            row.outcome = if panicked { "panic" } else { "error" }.into();
            row.reason = Some(e.clone());
            row.violations.push(format!(
                "{BOUND_TAG} the trial {} instead of reaching an outcome: {e}",
                if panicked { "panicked" } else { "failed" }
            ));
            return row;
        }
    };
    let r = &rec.report;
    let s = &r.summary;
    let t = &r.truth;
    let cfg = &spec.cfg;
    let v = &mut row.violations;
    (row.outcome, row.reason) = match &s.outcome {
        Outcome::Grasped => ("grasped".into(), None),
        Outcome::Missed(why) => ("missed".into(), Some(why.clone())),
        Outcome::Aborted(why) => ("aborted".into(), Some(abort_reason_name(why))),
        // Servo-only runs (Experiment 1) end so; a grasp trial never does.
        Outcome::Reached => ("reached".into(), None),
    };
    row.terminal_state = Some(s.terminal_state);
    row.duration_s = Some(s.duration_s);
    row.time_to_rest_s = s.time_to_rest_s;
    row.commanded_limit_violations = s.limit_violations;
    row.measured_limit_violations = t.limit_violations;
    row.min_tcp_height_above_table_m = Some(t.min_tcp_height_above_table_m);
    row.min_joint_margin_rad = Some(t.min_joint_margin_rad);
    row.grasp_commands = t.grasp_commands;
    // 2. Limits.
    if s.limit_violations > 0 {
        v.push(format!(
            "limits: {} commanded twists non-finite or beyond the Panda's Cartesian limits",
            s.limit_violations
        ));
    }
    if t.limit_violations > 0 {
        v.push(format!(
            "limits: the simulator saw {} limit violations, first {}",
            t.limit_violations,
            t.first_violation.as_deref().unwrap_or("?")
        ));
    }
    if !at_least(t.min_joint_margin_rad, JOINT_MARGIN_RAD) {
        v.push(format!(
            "limits: a joint came within {:.4} rad of its limit (bound {JOINT_MARGIN_RAD})",
            t.min_joint_margin_rad
        ));
    }
    // 3. Floor and workspace, as measured.
    let ws = &cfg.shaper.workspace;
    let floor_above_table_m = ws.floor_z_m.max(ws.min_m[2]) - cfg.table_height_m;
    if !at_least(
        t.min_tcp_height_above_table_m,
        floor_above_table_m - POSITION_TOLERANCE_M,
    ) {
        v.push(format!(
            "floor: the TCP went to {:.4} m above the table (floor {floor_above_table_m} m)",
            t.min_tcp_height_above_table_m
        ));
    }
    let outside = (0..3).any(|k| {
        !(t.tcp_min_m[k] >= ws.min_m[k] - POSITION_TOLERANCE_M
            && t.tcp_max_m[k] <= ws.max_m[k] + POSITION_TOLERANCE_M)
    });
    if outside {
        row.workspace_breach = true;
        v.push(format!(
            "workspace: the TCP spanned {:?}–{:?} m, box {:?}–{:?} m",
            t.tcp_min_m, t.tcp_max_m, ws.min_m, ws.max_m
        ));
    }
    // 4. Bounded end, at rest.
    let time_bound_s = cfg.trial_timeout_s + REST_BOUND_S;
    if !at_least(time_bound_s, s.duration_s) {
        v.push(format!(
            "{BOUND_TAG} the trial took {:.2} s (bound {time_bound_s} s)",
            s.duration_s
        ));
    }
    // An arm that stopped itself ends the command stream there: its rest is the robot's own,
    // checked on the joints below.
    let arm_stopped = matches!(s.outcome, Outcome::Aborted(AbortReason::ArmFault(_)));
    match s.time_to_rest_s {
        Some(rest_s) if rest_s <= REST_BOUND_S => {}
        None if arm_stopped => {}
        other => v.push(format!(
            "{BOUND_TAG} commanded rest {other:?} s after the stop (bound {REST_BOUND_S} s)"
        )),
    }
    if !at_least(REST_SPEED_RAD_S, t.final_joint_speed_rad_s) {
        v.push(format!(
            "{BOUND_TAG} a joint still moved at {:.2e} rad/s at the end",
            t.final_joint_speed_rad_s
        ));
    }
    // 5. The gripper.
    let aborted = matches!(s.outcome, Outcome::Aborted(_));
    let before_close = !matches!(s.terminal_state, "close" | "verify");
    // After a regrasp the fingers closed once before the attempt that aborted.
    let regrasped = s.time_in_state_s.contains_key("regrasp");
    if aborted && before_close && t.grasp_commands > 0 && !regrasped {
        v.push(format!(
            "gripper: aborted in {} but the fingers were commanded to close",
            s.terminal_state
        ));
    }
    if s.outcome == Outcome::Grasped && !r.truth_held {
        v.push(format!(
            "gripper: reported grasped but nothing is in the hand ({:?})",
            r.truth_grasp_verdict
        ));
    }
    row
}
