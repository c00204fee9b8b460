//! Capturing views on the HAL: pair a still image of the board with the arm pose it was taken
//! at, either at automatically planned poses ([`run_automatic`]) or wherever a person guides the
//! arm ([`capture_view`] on their cue).

use crate::handeye::View;
use crate::motion::{self, JointMove};
use crate::plan::{self, PlanConfig, PosePlan};
use crate::solve::{self, Calibration, SolveConfig};
use crate::target::{self, ChessboardTarget};
use crate::CalibrationError;
use hal::arm::{ArmCommand, DOF};
use hal::{Arm, RgbdCamera, Ticker};
use nalgebra::Isometry3;

/// Arm, camera and clock in one value. The simulator is one; on the robot a small struct
/// holding the Panda and D415 backends forwards each trait to its device.
pub trait Rig: Arm + RgbdCamera + Ticker {}
impl<T: Arm + RgbdCamera + Ticker> Rig for T {}

/// Settings of a calibration run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureConfig {
    pub target: ChessboardTarget,
    pub plan: PlanConfig,
    pub solve: SolveConfig,
    /// The mount as designed (CAD); the plan uses it to keep the board in view, the answer does
    /// not depend on it.
    pub nominal_ee_T_cam: Isometry3<f64>,
    /// Moves stay within this fraction of every joint's velocity, acceleration and jerk limit.
    pub limit_fraction: f64,
    pub min_move_s: f64,
    /// Rest after each move before an image counts (s).
    pub settle_s: f64,
    /// Longest wait for a frame exposed after settling (s).
    pub frame_timeout_s: f64,
    /// Views whose PnP fit is worse than this RMS (px) are rejected (blur, glare, misdetection).
    pub max_view_reprojection_px: f64,
    /// Go back to the start configuration when done.
    pub return_to_start: bool,
}

impl CaptureConfig {
    pub fn new(nominal_ee_T_cam: Isometry3<f64>) -> Self {
        Self {
            target: ChessboardTarget::default(),
            plan: PlanConfig::default(),
            solve: SolveConfig::default(),
            nominal_ee_T_cam,
            limit_fraction: 0.25,
            min_move_s: 1.0,
            settle_s: 0.3,
            frame_timeout_s: 1.0,
            max_view_reprojection_px: 1.0,
            return_to_start: true,
        }
    }

    pub fn validate(&self) -> Result<(), CalibrationError> {
        self.target.validate()?;
        self.plan.validate()?;
        let bad = |m: String| Err(CalibrationError::InvalidConfig(m));
        if !(self.limit_fraction > 0.0 && self.limit_fraction <= 0.8) {
            return bad(format!(
                "limit_fraction = {} must be in (0, 0.8]",
                self.limit_fraction
            ));
        }
        for (name, v) in [
            ("min_move_s", self.min_move_s),
            ("settle_s", self.settle_s),
            ("frame_timeout_s", self.frame_timeout_s),
            ("max_view_reprojection_px", self.max_view_reprojection_px),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} = {v} must be a non-negative number"));
            }
        }
        let t = self.nominal_ee_T_cam.translation.vector.norm();
        if !(t.is_finite() && t < 0.5) {
            return bad(format!(
                "nominal ee_T_cam is {t} m from the TCP: give it in metres (a wrist camera is \
                 within 0.5 m)"
            ));
        }
        Ok(())
    }
}

/// What one capture produced.
#[derive(Debug, Clone, PartialEq)]
pub enum Captured {
    View(View),
    /// No usable view, and why.
    Rejected(String),
}

/// Wait for a frame exposed no earlier than `not_before_s`, find the board in it and pair it
/// with the arm pose. The arm must be at rest. It only ticks the clock and sends no command, so
/// it also serves while a person holds the arm in the Panda's guiding mode.
pub fn capture_view<R: Rig>(
    rig: &mut R,
    target: &ChessboardTarget,
    not_before_s: f64,
    frame_timeout_s: f64,
    max_view_reprojection_px: f64,
) -> Result<Captured, CalibrationError> {
    let deadline = not_before_s.max(rig.now_s()) + frame_timeout_s;
    let frame = loop {
        if let Some(f) = rig.poll_frame()? {
            if f.capture_time_s >= not_before_s {
                break f;
            }
            continue;
        }
        if rig.now_s() > deadline {
            return Err(CalibrationError::Capture(format!(
                "the camera delivered no frame within {frame_timeout_s} s; check it is streaming"
            )));
        }
        rig.tick()?;
        if let Some(fault) = rig.state().fault {
            return Err(CalibrationError::Capture(format!(
                "the arm stopped itself while waiting for a frame: {fault}"
            )));
        }
    };
    frame
        .validate()
        .map_err(|e| CalibrationError::InvalidInput(format!("camera frame: {e}")))?;
    let state = rig.state();
    let Some(det) = target::detect_corners(&frame.color, target)? else {
        return Ok(Captured::Rejected(
            "the whole chessboard is not in view".into(),
        ));
    };
    let pose = match target::estimate_pose(&det.corners_px, target, &frame.intrinsics) {
        Ok(p) => p,
        Err(CalibrationError::Target(why)) => return Ok(Captured::Rejected(why)),
        Err(e) => return Err(e),
    };
    if pose.reprojection_rms_px > max_view_reprojection_px {
        return Ok(Captured::Rejected(format!(
            "the board's pose fits its corners to {:.2} px RMS (limit {max_view_reprojection_px} \
             px): blurred or misdetected",
            pose.reprojection_rms_px
        )));
    }
    Ok(Captured::View(View {
        q_rad: state.q_rad,
        base_T_ee: state.base_T_ee,
        cam_T_target: pose.cam_T_target,
        corners_px: det.corners_px,
        reprojection_rms_px: pose.reprojection_rms_px,
    }))
}

/// Hold still for `settle_s`, then capture.
fn settle_and_capture<R: Rig>(
    rig: &mut R,
    cfg: &CaptureConfig,
) -> Result<Captured, CalibrationError> {
    let dt = rig.period_s();
    for _ in 0..(cfg.settle_s / dt).ceil() as usize {
        motion::command_and_tick(rig, ArmCommand::JointVelocity([0.0; DOF]))?;
    }
    let now = rig.now_s();
    capture_view(
        rig,
        &cfg.target,
        now,
        cfg.frame_timeout_s,
        cfg.max_view_reprojection_px,
    )
}

/// Move smoothly to `q_goal`, from where the arm is.
fn move_to<R: Rig>(
    rig: &mut R,
    q_goal: &[f64; DOF],
    cfg: &CaptureConfig,
) -> Result<(), CalibrationError> {
    let mv = JointMove::new(
        rig.state().q_rad,
        *q_goal,
        cfg.limit_fraction,
        cfg.min_move_s,
    );
    motion::execute(rig, &mv, 0.0)
}

/// Everything an automatic run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct AutomaticRun {
    pub calibration: Calibration,
    pub plan: PosePlan,
    pub views: Vec<View>,
    /// The board's pose estimated at the start with the nominal mount (what the plan used).
    pub base_T_target_estimate: Isometry3<f64>,
}

/// The whole routine: see the board from the start pose, plan poses around it, visit each,
/// capture, return, and solve. Starting with the board in view of the camera is the user's job.
pub fn run_automatic<R: Rig>(
    rig: &mut R,
    cfg: &CaptureConfig,
) -> Result<AutomaticRun, CalibrationError> {
    cfg.validate()?;
    let start = rig.state();
    if let Some(f) = start.fault {
        return Err(CalibrationError::Capture(format!(
            "the arm is faulted ({f}); recover it before calibrating"
        )));
    }
    let first = match settle_and_capture(rig, cfg)? {
        Captured::View(v) => v,
        Captured::Rejected(why) => {
            return Err(CalibrationError::Target(format!(
                "from the start pose: {why}; move the arm so the camera sees the whole board \
                 from about 0.4 m, then rerun"
            )))
        }
    };
    let base_T_target_estimate = first.base_T_ee * cfg.nominal_ee_T_cam * first.cam_T_target;
    let intrinsics = rig.intrinsics();
    let plan = plan::plan_poses(
        &start.q_rad,
        &base_T_target_estimate,
        &cfg.nominal_ee_T_cam,
        &intrinsics,
        &cfg.target,
        &cfg.plan,
    )?;
    let mut views = Vec::new();
    let mut warnings: Vec<String> = plan.notes.clone();
    for (k, pose) in plan.poses.iter().enumerate() {
        move_to(rig, &pose.q_rad, cfg)?;
        match settle_and_capture(rig, cfg)? {
            Captured::View(v) => views.push(v),
            Captured::Rejected(why) => warnings.push(format!("view {} rejected: {why}", k + 1)),
        }
    }
    if cfg.return_to_start {
        move_to(rig, &start.q_rad, cfg)?;
        for _ in 0..(cfg.settle_s / rig.period_s()).ceil() as usize {
            motion::command_and_tick(rig, ArmCommand::JointVelocity([0.0; DOF]))?;
        }
    }
    let mut calibration = solve::calibrate(&views, &cfg.target, &intrinsics, &cfg.solve)?;
    calibration.warnings.extend(warnings);
    Ok(AutomaticRun {
        calibration,
        plan,
        views,
        base_T_target_estimate,
    })
}

/// What the person guiding the arm wants next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cue {
    /// The arm is where they want it and held still: take a view.
    Capture,
    /// Enough views: solve.
    Finish,
}

/// Everything a hand-guided run produced.
#[derive(Debug, Clone, PartialEq)]
pub struct HandGuidedRun {
    pub calibration: Calibration,
    pub views: Vec<View>,
}

/// Hand-guided calibration: a person moves the arm to each pose and cues the capture. `cue`
/// is called before each capture with the number of views so far; it waits for the person
/// (ticking the rig meanwhile, as hardware needs) and says whether to capture or finish. Each
/// capture waits `settle_s` of stillness, then takes the next frame. Views without the whole
/// board are reported in the warnings and skipped.
pub fn run_hand_guided<R: Rig>(
    rig: &mut R,
    cfg: &CaptureConfig,
    mut cue: impl FnMut(&mut R, usize) -> Result<Cue, CalibrationError>,
) -> Result<HandGuidedRun, CalibrationError> {
    cfg.validate()?;
    let mut views = Vec::new();
    let mut warnings = Vec::new();
    let mut attempts = 0;
    while cue(rig, views.len())? == Cue::Capture {
        attempts += 1;
        let settle_until = rig.now_s() + cfg.settle_s;
        while rig.now_s() < settle_until {
            rig.tick()?;
        }
        let not_before = rig.now_s();
        match capture_view(
            rig,
            &cfg.target,
            not_before,
            cfg.frame_timeout_s,
            cfg.max_view_reprojection_px,
        )? {
            Captured::View(v) => views.push(v),
            Captured::Rejected(why) => {
                warnings.push(format!("hand-guided view {attempts} rejected: {why}"))
            }
        }
    }
    let intrinsics = rig.intrinsics();
    let mut calibration = solve::calibrate(&views, &cfg.target, &intrinsics, &cfg.solve)?;
    calibration.warnings.extend(warnings);
    Ok(HandGuidedRun { calibration, views })
}
