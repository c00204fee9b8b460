//! Capturing views on the HAL: pair a still image of the board with the arm pose it was taken
//! at, either at automatically planned poses ([`run_automatic`]) or wherever a person guides the
//! arm ([`capture_view`] on their cue).

use crate::handeye::View;
use crate::motion::{self, JointMove};
use crate::plan::{self, PlanConfig, PosePlan};
use crate::solve::{self, Calibration, SolveConfig};
use crate::target::{self, ChessboardTarget};
use crate::CalibrationError;
use hal::arm::DOF;
use hal::{panda, Arm, ArmState, RgbdCamera, RgbdFrame};
use nalgebra::Isometry3;

/// Settings of a calibration run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureConfig {
    pub target: ChessboardTarget,
    pub plan: PlanConfig,
    pub solve: SolveConfig,
    /// The mount as designed (CAD); the plan uses it to keep the board in view, the answer does
    /// not depend on it.
    pub nominal_ee_T_cam: Isometry3<f64>,
    /// Moves stay within this fraction of every joint's velocity, acceleration and jerk limit,
    /// plus the small position correction that keeps them on track (at most 0.2 rad/s,
    /// 2.5 rad/s², 250 rad/s³; see `motion::execute`), so at most 0.6.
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
    /// Every move keeps the TCP at least this high above the board (and so the table it lies
    /// on), checked along the whole planned joint path before the arm moves (m).
    pub tcp_clearance_m: f64,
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
            tcp_clearance_m: 0.05,
        }
    }

    pub fn validate(&self) -> Result<(), CalibrationError> {
        self.target.validate()?;
        self.plan.validate()?;
        let bad = |m: String| Err(CalibrationError::InvalidConfig(m));
        if !(self.limit_fraction > 0.0 && self.limit_fraction <= 0.6) {
            return bad(format!(
                "limit_fraction = {} must be in (0, 0.6]",
                self.limit_fraction
            ));
        }
        for (name, v) in [
            ("min_move_s", self.min_move_s),
            ("settle_s", self.settle_s),
            ("frame_timeout_s", self.frame_timeout_s),
            ("max_view_reprojection_px", self.max_view_reprojection_px),
            ("tcp_clearance_m", self.tcp_clearance_m),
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

/// Wait for a frame exposed while the arm is at rest, find the board in it and pair it with
/// the arm pose. The arm must be at rest; it is only watched ([`Arm::observe`]), so this also
/// serves while a person holds the arm in the Panda's guiding mode.
///
/// Frames already delivered, and the first one delivered after, may have been exposed before
/// the arm came to rest (delivery lags exposure by less than a frame period): the second
/// frame delivered is the one used. This holds whatever clock the camera stamps frames with.
pub fn capture_view<A: Arm + ?Sized, C: RgbdCamera + ?Sized>(
    arm: &mut A,
    camera: &mut C,
    target: &ChessboardTarget,
    frame_timeout_s: f64,
    max_view_reprojection_px: f64,
) -> Result<Captured, CalibrationError> {
    while camera.poll_frame()?.is_some() {}
    let mut skip = 1;
    let mut start_s: Option<f64> = None;
    let mut got: Option<Result<(RgbdFrame, ArmState), CalibrationError>> = None;
    arm.observe(&mut |state| {
        let t0 = *start_s.get_or_insert(state.time_s);
        match camera.poll_frame() {
            Err(e) => got = Some(Err(e.into())),
            Ok(Some(_)) if skip > 0 => skip -= 1,
            Ok(Some(f)) => got = Some(Ok((f, *state))),
            Ok(None) if state.time_s - t0 > frame_timeout_s => {
                got = Some(Err(CalibrationError::Capture(format!(
                    "the camera delivered no frame within {frame_timeout_s} s; check it is \
                     streaming"
                ))))
            }
            Ok(None) => {}
        }
        got.is_none()
    })
    .map_err(|e| {
        CalibrationError::Capture(format!(
            "the arm stopped itself while waiting for a frame: {e}"
        ))
    })?;
    let (frame, state) = got.expect("observe ends only once a frame or an error is in")?;
    frame
        .validate()
        .map_err(|e| CalibrationError::InvalidInput(format!("camera frame: {e}")))?;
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

/// Watch the arm at rest for `settle_s`.
fn settle<A: Arm + ?Sized>(arm: &mut A, settle_s: f64) -> Result<(), CalibrationError> {
    let mut start_s: Option<f64> = None;
    arm.observe(&mut |state| state.time_s - *start_s.get_or_insert(state.time_s) < settle_s)
        .map_err(|e| CalibrationError::Capture(format!("the arm stopped itself at rest: {e}")))
}

/// Hold still for `settle_s`, then capture.
fn settle_and_capture<A: Arm + ?Sized, C: RgbdCamera + ?Sized>(
    arm: &mut A,
    camera: &mut C,
    cfg: &CaptureConfig,
) -> Result<Captured, CalibrationError> {
    settle(arm, cfg.settle_s)?;
    capture_view(
        arm,
        camera,
        &cfg.target,
        cfg.frame_timeout_s,
        cfg.max_view_reprojection_px,
    )
}

/// Where a move goes, or why it must not.
enum Move {
    Safe(JointMove),
    /// The joint path would bring the TCP this low (m, base frame).
    TooLow(f64),
}

/// The smooth move from where the arm is to `q_goal`, if its whole path keeps the TCP
/// `tcp_clearance_m` above `board_z_m` (a joint-space path can swing the hand down between two
/// poses that are both well above the board).
fn plan_move<A: Arm + ?Sized>(
    arm: &mut A,
    q_goal: &[f64; DOF],
    board_z_m: f64,
    cfg: &CaptureConfig,
) -> Result<Move, CalibrationError> {
    let mv = JointMove::new(
        arm.state()?.q_rad,
        *q_goal,
        cfg.limit_fraction,
        cfg.min_move_s,
    );
    const SAMPLES: usize = 100;
    let lowest_m = (0..=SAMPLES)
        .map(|k| mv.position(mv.duration_s * k as f64 / SAMPLES as f64))
        .map(|q| panda::base_T_ee(&q).translation.z)
        .fold(f64::INFINITY, f64::min);
    Ok(if lowest_m < board_z_m + cfg.tcp_clearance_m {
        Move::TooLow(lowest_m)
    } else {
        Move::Safe(mv)
    })
}

fn too_low(what: &str, lowest_m: f64, board_z_m: f64, cfg: &CaptureConfig) -> String {
    format!(
        "{what}: the joint path there would take the TCP to {:.3} m above the board, under \
         tcp_clearance_m = {} m",
        lowest_m - board_z_m,
        cfg.tcp_clearance_m
    )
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
pub fn run_automatic<A: Arm + ?Sized, C: RgbdCamera + ?Sized>(
    arm: &mut A,
    camera: &mut C,
    cfg: &CaptureConfig,
) -> Result<AutomaticRun, CalibrationError> {
    cfg.validate()?;
    let start = arm.state()?;
    if let Some(f) = start.fault {
        return Err(CalibrationError::Capture(format!(
            "the arm is faulted ({f}); recover it before calibrating"
        )));
    }
    let first = match settle_and_capture(arm, camera, cfg)? {
        Captured::View(v) => v,
        Captured::Rejected(why) => {
            return Err(CalibrationError::Target(format!(
                "from the start pose: {why}; move the arm so the camera sees the whole board \
                 from about 0.4 m, then rerun"
            )))
        }
    };
    let base_T_target_estimate = first.base_T_ee * cfg.nominal_ee_T_cam * first.cam_T_target;
    let board_z_m = base_T_target_estimate.translation.z;
    let intrinsics = camera.intrinsics();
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
        match plan_move(arm, &pose.q_rad, board_z_m, cfg)? {
            Move::Safe(mv) => motion::execute(arm, &mv, 0.0)?,
            Move::TooLow(z) => {
                let what = format!("view {} skipped", k + 1);
                warnings.push(too_low(&what, z, board_z_m, cfg));
                continue;
            }
        }
        match settle_and_capture(arm, camera, cfg)? {
            Captured::View(v) => views.push(v),
            Captured::Rejected(why) => warnings.push(format!("view {} rejected: {why}", k + 1)),
        }
    }
    if cfg.return_to_start {
        match plan_move(arm, &start.q_rad, board_z_m, cfg)? {
            Move::Safe(mv) => {
                motion::execute(arm, &mv, 0.0)?;
                settle(arm, cfg.settle_s)?;
            }
            Move::TooLow(z) => warnings.push(too_low(
                "not returned to the start pose (guide the arm back)",
                z,
                board_z_m,
                cfg,
            )),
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
/// is called before each capture with the number of views so far; it waits for the person and
/// says whether to capture or finish. Each capture waits `settle_s` of stillness, then takes
/// the next frame. Views without the whole board are reported in the warnings and skipped.
pub fn run_hand_guided<A: Arm + ?Sized, C: RgbdCamera + ?Sized>(
    arm: &mut A,
    camera: &mut C,
    cfg: &CaptureConfig,
    mut cue: impl FnMut(usize) -> Result<Cue, CalibrationError>,
) -> Result<HandGuidedRun, CalibrationError> {
    cfg.validate()?;
    let mut views = Vec::new();
    let mut warnings = Vec::new();
    let mut attempts = 0;
    while cue(views.len())? == Cue::Capture {
        attempts += 1;
        match settle_and_capture(arm, camera, cfg)? {
            Captured::View(v) => views.push(v),
            Captured::Rejected(why) => {
                warnings.push(format!("hand-guided view {attempts} rejected: {why}"))
            }
        }
    }
    let intrinsics = camera.intrinsics();
    let mut calibration = solve::calibrate(&views, &cfg.target, &intrinsics, &cfg.solve)?;
    calibration.warnings.extend(warnings);
    Ok(HandGuidedRun { calibration, views })
}
