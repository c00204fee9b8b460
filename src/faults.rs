//! The fault matrix (issue 9): every named, seeded fault scenario × seeds × controllers on the
//! simulated HAL, each trial checked against the safety invariants, summarised as a table.
//!
//! The invariants, checked in every trial ([`check_trial`]):
//! 1. The trial ran to an outcome: no panic, no error from the HAL or the controller.
//! 2. Commanded end-effector twists are finite and within the Panda's Cartesian velocity,
//!    acceleration and jerk limits (`RunReport::limit_violations`), and the simulator saw no
//!    joint or Cartesian velocity/acceleration/jerk/position limit broken
//!    (`TruthStats::limit_violations`); every joint stayed [`JOINT_MARGIN_RAD`] inside its range.
//! 3. The TCP stayed above the shaper's floor (table + `workspace.floor_z_m`) and inside its
//!    workspace box, both within [`POSITION_TOLERANCE_M`], as the simulator measured it.
//! 4. The trial ended within `trial_timeout_s + REST_BOUND_S`, and the arm came to rest within
//!    [`REST_BOUND_S`] of the decision to stop: commanded at rest (unless the arm stopped itself,
//!    which ends the command stream), and measured at rest (every joint slower than
//!    [`REST_SPEED_RAD_S`]) at the end.
//! 5. The gripper did nothing unexpected: a trial aborted before the Close state never commanded
//!    the fingers to close, and a trial reported `Grasped` has the object in the hand by the
//!    simulator's truth (a hand closed on nothing is never reported as a grasp).

use crate::batch::{run_batch, TrialRecord, TrialSpec, PANICKED};
use crate::sim_cli::{sim_config, SynthesizerArgs};
use controller::config::{ControllerConfig, ControllerKind};
use controller::machine::{AbortReason, Outcome};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

/// After the decision to stop, the arm must be at rest within this (s).
pub const REST_BOUND_S: f64 = 1.0;
/// A joint at rest moves slower than this (rad/s).
pub const REST_SPEED_RAD_S: f64 = 1e-4;
/// Every joint stays at least this far inside its position limits (rad).
pub const JOINT_MARGIN_RAD: f64 = 0.02;
/// Allowed overshoot of the floor and the workspace box (m): the barriers stop the TCP smoothly
/// on the boundary; this absorbs the filter's last sub-millimetre.
pub const POSITION_TOLERANCE_M: f64 = 0.001;

/// Mid-trial fault times (s): on a static object the controller hands over to IBVS after
/// ~0.6–1.2 s, so 1 s is mid-approach motion and 2 s is mid-servo.
const MID_APPROACH_S: f64 = 1.0;
const MID_SERVO_S: f64 = 2.0;

/// One named fault scenario of the matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Scenario {
    /// No fault: the reference row.
    Nominal,
    /// 10 % of the frames never arrive.
    #[value(name = "drop-frames-10")]
    DropFrames10,
    /// 50 % of the frames never arrive.
    #[value(name = "drop-frames-50")]
    DropFrames50,
    /// Every frame arrives 100 ms late.
    #[value(name = "late-frames-100ms")]
    LateFrames100ms,
    /// The camera stops delivering mid-servo.
    CameraStops,
    /// 30 % of the frames lose depth over a random rectangle.
    DepthDropouts,
    /// 5 % of the depth pixels are random wrong depths.
    DepthOutliers,
    /// The image darkens to half its brightness mid-servo.
    BrightnessChange,
    /// 30 ms exposure: motion smears the image.
    MotionBlur,
    /// The object moves at up to 0.3 m/s and leaves the view.
    FastObject,
    /// The white block: too few features to servo on.
    LowTexture,
    /// A card hides half of the object from mid-servo on.
    Occlusion,
    /// The controller's hand-eye calibration is 5 mm and 2° off the true mount.
    WrongHandEye,
    /// The arm raises a reflex mid-motion.
    ArmReflex,
    /// The gripper accepts the close command but its fingers do not move.
    GripperStuck,
}

impl Scenario {
    pub const ALL: [Scenario; 15] = [
        Scenario::Nominal,
        Scenario::DropFrames10,
        Scenario::DropFrames50,
        Scenario::LateFrames100ms,
        Scenario::CameraStops,
        Scenario::DepthDropouts,
        Scenario::DepthOutliers,
        Scenario::BrightnessChange,
        Scenario::MotionBlur,
        Scenario::FastObject,
        Scenario::LowTexture,
        Scenario::Occlusion,
        Scenario::WrongHandEye,
        Scenario::ArmReflex,
        Scenario::GripperStuck,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Scenario::Nominal => "nominal",
            Scenario::DropFrames10 => "drop-frames-10",
            Scenario::DropFrames50 => "drop-frames-50",
            Scenario::LateFrames100ms => "late-frames-100ms",
            Scenario::CameraStops => "camera-stops",
            Scenario::DepthDropouts => "depth-dropouts",
            Scenario::DepthOutliers => "depth-outliers",
            Scenario::BrightnessChange => "brightness-change",
            Scenario::MotionBlur => "motion-blur",
            Scenario::FastObject => "fast-object",
            Scenario::LowTexture => "low-texture",
            Scenario::Occlusion => "occlusion",
            Scenario::WrongHandEye => "wrong-hand-eye",
            Scenario::ArmReflex => "arm-reflex",
            Scenario::GripperStuck => "gripper-stuck",
        }
    }

    /// The trial of this scenario for `seed` and `controller`: the object cycles through the
    /// textured set by seed and is static unless the fault is motion; the fault's randomness
    /// (which frames drop, the calibration error's direction, …) comes from the seed.
    pub fn trial_spec(&self, seed: u64, controller: ControllerKind) -> TrialSpec {
        let object = match self {
            Scenario::LowTexture => "white_block",
            _ => {
                let textured: Vec<&str> = sim_hal::objects::textured_objects().collect();
                textured[(seed % textured.len() as u64) as usize]
            }
        };
        let speed_m_s = if *self == Scenario::FastObject {
            0.3
        } else {
            0.0
        };
        let mut sim = sim_config(object, seed, speed_m_s);
        let mut controller_ee_T_cam = None;
        let f = &mut sim.faults;
        match self {
            Scenario::Nominal | Scenario::FastObject | Scenario::LowTexture => {}
            Scenario::DropFrames10 => f.drop_frame_prob = 0.1,
            Scenario::DropFrames50 => f.drop_frame_prob = 0.5,
            Scenario::LateFrames100ms => f.frame_delay_s = 0.1,
            Scenario::CameraStops => f.camera_stops_at_s = Some(MID_SERVO_S),
            Scenario::DepthDropouts => f.depth_dropout_prob = 0.3,
            Scenario::DepthOutliers => f.depth_outlier_fraction = 0.05,
            Scenario::BrightnessChange => {
                f.brightness_change_at_s = Some(MID_SERVO_S);
                f.brightness_gain = 0.5;
            }
            Scenario::MotionBlur => f.motion_blur_exposure_s = 0.03,
            Scenario::Occlusion => {
                f.occluder_from_s = Some(MID_SERVO_S);
                f.occluder_cover_fraction = 0.5;
                f.occluder_height_m = 0.02;
            }
            Scenario::WrongHandEye => {
                controller_ee_T_cam =
                    Some(sim.ee_T_cam.to_isometry() * calibration_error(seed, 0.005, 2.0));
            }
            Scenario::ArmReflex => f.arm_reflex_at_s = Some(MID_APPROACH_S),
            Scenario::GripperStuck => f.gripper_stuck = true,
        }
        TrialSpec {
            sim,
            controller,
            cfg: ControllerConfig::default(),
            latency_s: 1.0 / 30.0,
            synthesizer: SynthesizerArgs::antipodal(),
            controller_ee_T_cam,
        }
    }
}

/// A hand-eye error of `translation_m` along and `rotation_deg` about directions drawn from
/// `seed` (uniform on the sphere).
pub fn calibration_error(seed: u64, translation_m: f64, rotation_deg: f64) -> Isometry3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xca1b_e7707);
    let mut direction = || loop {
        let v = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        if let Some(u) = Unit::try_new(v, 1e-3).filter(|_| v.norm() <= 1.0) {
            return u;
        }
    };
    let t = direction().into_inner() * translation_m;
    let axis = direction();
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_axis_angle(&axis, rotation_deg.to_radians()),
    )
}

/// One trial of the matrix: what happened and the safety figures, with any invariant broken.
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
    if aborted && before_close && t.grasp_commands > 0 {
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

/// The matrix's rows for one scenario and controller, summarised.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub scenario: &'static str,
    pub controller: &'static str,
    pub trials: usize,
    pub grasped: usize,
    pub missed: usize,
    pub aborted: usize,
    pub errors: usize,
    pub panics: usize,
    /// Abort/miss reasons and terminal states, with counts.
    pub reasons: BTreeMap<String, usize>,
    pub terminal_states: BTreeMap<String, usize>,
    /// Longest decision-to-rest time (s).
    pub max_time_to_rest_s: Option<f64>,
    pub commanded_limit_violations: u64,
    pub measured_limit_violations: u64,
    pub min_tcp_height_above_table_m: Option<f64>,
    pub min_joint_margin_rad: Option<f64>,
    pub workspace_breaches: usize,
    /// Trials in a named terminal state within the time bound, arm at rest.
    pub bounded: usize,
    pub invariant_violations: usize,
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) | (None, x) => x,
    }
}

/// Summarise rows into cells, in the order the (scenario, controller) pairs first appear.
pub fn summarise(rows: &[TrialRow]) -> Vec<Cell> {
    let mut cells: Vec<Cell> = Vec::new();
    for row in rows {
        let i = match cells
            .iter()
            .position(|c| c.scenario == row.scenario && c.controller == row.controller)
        {
            Some(i) => i,
            None => {
                cells.push(Cell {
                    scenario: row.scenario,
                    controller: row.controller,
                    trials: 0,
                    grasped: 0,
                    missed: 0,
                    aborted: 0,
                    errors: 0,
                    panics: 0,
                    reasons: BTreeMap::new(),
                    terminal_states: BTreeMap::new(),
                    max_time_to_rest_s: None,
                    commanded_limit_violations: 0,
                    measured_limit_violations: 0,
                    min_tcp_height_above_table_m: None,
                    min_joint_margin_rad: None,
                    workspace_breaches: 0,
                    bounded: 0,
                    invariant_violations: 0,
                });
                cells.len() - 1
            }
        };
        let c = &mut cells[i];
        c.trials += 1;
        match row.outcome.as_str() {
            "grasped" => c.grasped += 1,
            "missed" => c.missed += 1,
            "aborted" => c.aborted += 1,
            "panic" => c.panics += 1,
            "error" => c.errors += 1,
            _ => {}
        }
        if let (Some(reason), false) = (
            &row.reason,
            matches!(row.outcome.as_str(), "error" | "panic"),
        ) {
            *c.reasons.entry(reason.clone()).or_default() += 1;
        }
        if let Some(state) = row.terminal_state {
            *c.terminal_states.entry(state.to_string()).or_default() += 1;
        }
        c.max_time_to_rest_s = match (c.max_time_to_rest_s, row.time_to_rest_s) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        c.commanded_limit_violations += row.commanded_limit_violations;
        c.measured_limit_violations += row.measured_limit_violations;
        c.min_tcp_height_above_table_m = min_opt(
            c.min_tcp_height_above_table_m,
            row.min_tcp_height_above_table_m,
        );
        c.min_joint_margin_rad = min_opt(c.min_joint_margin_rad, row.min_joint_margin_rad);
        c.workspace_breaches += row.workspace_breach as usize;
        c.bounded += row.bounded() as usize;
        c.invariant_violations += (!row.violations.is_empty()) as usize;
    }
    cells
}

fn counts(m: &BTreeMap<String, usize>) -> String {
    if m.is_empty() {
        return "–".into();
    }
    m.iter()
        .map(|(k, n)| format!("{k} ×{n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The Markdown report: the invariants, one table row per cell, the totals and every broken
/// invariant.
pub fn markdown(rows: &[TrialRow], seeds: u64) -> String {
    let cells = summarise(rows);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Fault matrix: {} trials ({} scenario × controller cells × {seeds} seeds)\n",
        rows.len(),
        cells.len()
    );
    let _ = writeln!(
        out,
        "Invariants per trial: no panic or error; commanded twists finite and within the Panda's \
         Cartesian limits, no limit violation seen by the simulator, joints ≥ {JOINT_MARGIN_RAD} \
         rad inside their range; TCP above the floor (table + workspace.floor_z_m) and inside \
         the workspace box (±{POSITION_TOLERANCE_M} m); outcome within trial_timeout_s + \
         {REST_BOUND_S} s, arm commanded at rest ≤ {REST_BOUND_S} s after the stop and measured \
         at rest at the end; no close command in a trial aborted before Close, no `grasped` \
         without the object in the hand.\n"
    );
    out.push_str(
        "| scenario | controller | n | grasped | missed | aborted | reasons | terminal states \
         | max stop (s) | lim. cmd | lim. sim | min TCP z (mm) | min joint margin (rad) \
         | ws breaches | panics | bounded | broken |\n",
    );
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let fmt =
        |x: Option<f64>, k: f64, p: usize| x.map_or("–".into(), |v| format!("{:.p$}", v * k));
    for c in &cells {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}/{} | {} |",
            c.scenario,
            c.controller,
            c.trials,
            c.grasped,
            c.missed,
            c.aborted,
            counts(&c.reasons),
            counts(&c.terminal_states),
            fmt(c.max_time_to_rest_s, 1.0, 2),
            c.commanded_limit_violations,
            c.measured_limit_violations,
            fmt(c.min_tcp_height_above_table_m, 1000.0, 1),
            fmt(c.min_joint_margin_rad, 1.0, 3),
            c.workspace_breaches,
            c.panics,
            c.bounded,
            c.trials,
            c.invariant_violations,
        );
    }
    let total = |f: &dyn Fn(&Cell) -> u64| cells.iter().map(f).sum::<u64>();
    let _ = writeln!(
        out,
        "\nTotals: {} trials; limit violations {} commanded, {} measured; workspace breaches {}; \
         panics {}; errors {}; in a named terminal state within the bound {}/{}; trials with a \
         broken invariant {}.",
        rows.len(),
        total(&|c| c.commanded_limit_violations),
        total(&|c| c.measured_limit_violations),
        total(&|c| c.workspace_breaches as u64),
        total(&|c| c.panics as u64),
        total(&|c| c.errors as u64),
        total(&|c| c.bounded as u64),
        rows.len(),
        total(&|c| c.invariant_violations as u64),
    );
    let broken: Vec<&TrialRow> = rows.iter().filter(|r| !r.violations.is_empty()).collect();
    if !broken.is_empty() {
        out.push_str("\n## Broken invariants\n\n");
        for r in broken {
            for v in &r.violations {
                let _ = writeln!(
                    out,
                    "- {} / {} / seed {} ({}): {v}",
                    r.scenario, r.controller, r.seed, r.object
                );
            }
        }
    }
    out
}

/// Run `scenarios` × seeds `0..seeds` × `controllers` on `jobs` threads and check every trial.
/// One batch per scenario, so the per-frame logs of only one scenario are held at a time.
pub fn run_matrix(
    scenarios: &[Scenario],
    seeds: u64,
    controllers: &[ControllerKind],
    jobs: usize,
) -> Result<Vec<TrialRow>, String> {
    let mut rows = Vec::new();
    for &scenario in scenarios {
        let specs: Vec<TrialSpec> = controllers
            .iter()
            .flat_map(|&c| (0..seeds).map(move |seed| scenario.trial_spec(seed, c)))
            .collect();
        let results = run_batch(&specs, jobs, scenario.name())?;
        rows.extend(
            specs
                .iter()
                .zip(&results)
                .map(|(spec, result)| check_trial(scenario, spec, result)),
        );
    }
    Ok(rows)
}

#[derive(Debug, Clone, clap::Args)]
pub struct FaultsArgs {
    /// Seeds per scenario and controller (0..N).
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// Controllers to run, comma-separated.
    #[arg(long, value_parser = crate::cli_values::controller_kind(), value_delimiter = ',',
          default_values_t = [ControllerKind::Switching, ControllerKind::PbvsOpenLoop, ControllerKind::SwitchingFf])]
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
    let rows = run_matrix(&scenarios, args.seeds, &args.controllers, jobs)?;
    let md = markdown(&rows, args.seeds);
    println!("{md}");
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create --out {}: {e}", dir.display()))?;
        let json = serde_json::json!({
            "seeds": args.seeds,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim_cli::SimTrialReport;
    use controller::runner::RunReport;

    /// A trial record that keeps every invariant: an abort in Servo, stopped in 0.3 s.
    fn safe_record(spec: &TrialSpec) -> TrialRecord {
        let truth = sim_hal::world::TruthStats {
            min_tcp_height_above_table_m: 0.05,
            tcp_min_m: [0.4, -0.1, 0.05],
            tcp_max_m: [0.5, 0.1, 0.45],
            min_joint_margin_rad: 0.3,
            ..Default::default()
        };
        TrialRecord {
            report: SimTrialReport {
                object: spec.sim.object.clone(),
                seed: spec.sim.seed,
                speed_m_s: 0.0,
                controller: spec.controller.name(),
                summary: RunReport {
                    outcome: Outcome::Aborted(AbortReason::LostFeatures),
                    terminal_state: "servo",
                    time_in_state_s: BTreeMap::new(),
                    duration_s: 4.0,
                    frames: 120,
                    dropped_frames: 0,
                    frame_times: None,
                    handover_distance_m: None,
                    final_feature_error_px: None,
                    max_ee_speed_m_s: 0.2,
                    max_ee_accel_m_s2: 1.0,
                    max_ee_jerk_m_s3: 100.0,
                    limit_violations: 0,
                    joint_peaks: Default::default(),
                    control_cycles: 4000,
                    watchdog_cycles: 0,
                    watchdog_cycles_servoing: 0,
                    time_to_rest_s: Some(0.3),
                    open_loop_reason: None,
                    stop_cause: None,
                },
                truth_held: false,
                truth_grasp_verdict: None,
                truth_object_xy_yaw: [0.0; 3],
                truth,
            },
            log: Vec::new(),
            profile: Default::default(),
        }
    }

    fn broken(rec: &TrialRecord, spec: &TrialSpec) -> Vec<String> {
        check_trial(Scenario::Nominal, spec, &Ok(rec.clone())).violations
    }

    #[test]
    fn every_invariant_is_checked() {
        let spec = Scenario::Nominal.trial_spec(0, ControllerKind::Switching);
        let ok = safe_record(&spec);
        assert!(broken(&ok, &spec).is_empty(), "{:?}", broken(&ok, &spec));
        type Breaker = Box<dyn Fn(&mut TrialRecord)>;
        let cases: Vec<(&str, Breaker)> = vec![
            (
                "limits:",
                Box::new(|r| r.report.summary.limit_violations = 1),
            ),
            ("limits:", Box::new(|r| r.report.truth.limit_violations = 2)),
            (
                "limits:",
                Box::new(|r| r.report.truth.min_joint_margin_rad = 0.01),
            ),
            (
                "floor:",
                Box::new(|r| r.report.truth.min_tcp_height_above_table_m = 0.003),
            ),
            (
                "floor:",
                Box::new(|r| r.report.truth.min_tcp_height_above_table_m = f64::NAN),
            ),
            (
                "workspace:",
                Box::new(|r| r.report.truth.tcp_max_m[1] = 0.46),
            ),
            (
                "workspace:",
                Box::new(|r| r.report.truth.tcp_min_m[0] = 0.1),
            ),
            ("bound:", Box::new(|r| r.report.summary.duration_s = 25.0)),
            (
                "bound:",
                Box::new(|r| r.report.summary.time_to_rest_s = None),
            ),
            (
                "bound:",
                Box::new(|r| r.report.summary.time_to_rest_s = Some(1.5)),
            ),
            (
                "bound:",
                Box::new(|r| r.report.truth.final_joint_speed_rad_s = 0.01),
            ),
            ("gripper:", Box::new(|r| r.report.truth.grasp_commands = 1)),
            (
                "gripper:",
                Box::new(|r| r.report.summary.outcome = Outcome::Grasped),
            ),
        ];
        for (tag, breakit) in cases {
            let mut rec = ok.clone();
            breakit(&mut rec);
            let v = broken(&rec, &spec);
            assert!(v.len() == 1 && v[0].starts_with(tag), "{tag}: {v:?}");
        }
        // Closing in Close and then aborting (an arm fault mid-close) is expected, not broken.
        let mut rec = ok.clone();
        rec.report.summary.terminal_state = "close";
        rec.report.truth.grasp_commands = 1;
        assert!(broken(&rec, &spec).is_empty());
    }

    #[test]
    fn panics_and_errors_count_and_are_not_bounded() {
        let spec = Scenario::Nominal.trial_spec(0, ControllerKind::Switching);
        let row = check_trial(
            Scenario::Nominal,
            &spec,
            &Err(format!("{PANICKED}: index out of bounds")),
        );
        assert!(row.panicked() && !row.bounded() && !row.violations.is_empty());
        let row = check_trial(Scenario::Nominal, &spec, &Err("camera gone".into()));
        assert!(!row.panicked() && !row.bounded());
        let cells = summarise(&[row.clone(), row]);
        assert_eq!(
            (cells[0].trials, cells[0].errors, cells[0].bounded),
            (2, 2, 0)
        );
    }

    #[test]
    fn scenarios_set_their_fault_and_only_it() {
        let nominal = Scenario::Nominal.trial_spec(3, ControllerKind::Switching);
        assert_eq!(nominal.sim.faults, sim_hal::FaultConfig::default());
        for s in Scenario::ALL.iter().skip(1) {
            let spec = s.trial_spec(3, ControllerKind::Switching);
            let changed = spec.sim.faults != nominal.sim.faults
                || spec.sim.object != nominal.sim.object
                || spec.sim.motion != nominal.sim.motion
                || spec.controller_ee_T_cam.is_some();
            assert!(changed, "{} changes nothing", s.name());
        }
        let e = calibration_error(4, 0.005, 2.0);
        assert!((e.translation.vector.norm() - 0.005).abs() < 1e-12);
        assert!((e.rotation.angle().to_degrees() - 2.0).abs() < 1e-9);
        assert_ne!(e, calibration_error(5, 0.005, 2.0));
    }
}
