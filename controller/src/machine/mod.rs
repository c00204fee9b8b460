//! The grasp controller as an explicit typed state machine (paper §III):
//! **Approach** (PBVS on the synthesised grasp) → **Handover** (predict the goal features) →
//! **Servo** (IBVS) → **Close** → **Verify**, ending in a named [`Outcome`]; with the features
//! lost, `switching` goes Servo → **Reacquire** → Approach a bounded number of times, and with
//! `verify.regrasps` set a grasp that closed on nothing goes Verify → **Regrasp** → Approach.
//!
//! Each state is a struct owning only its own data; its `step` consumes it with one camera
//! frame and returns a [`Step`]: stay (with the [`Decision`] for the command path) or go to
//! another [`Phase`]. [`Phase::step`] is the one place the edges are followed: a state that
//! goes hands the same frame to the next, until one stays or the machine is done, and the frame
//! gets one [`FrameLog`]. The depth-only
//! baseline swaps Handover/Servo for **OpenLoop** (the last grasp pose reached blind). Nothing
//! here panics on any frame content: unusable input holds the arm and, if it persists, ends in
//! `Outcome::Aborted` with the reason.

mod approach;
mod close;
mod goal_path;
mod handover;
mod jaw_vote;
mod object_track;
mod open_loop;
mod reacquire;
mod regrasp;
mod servo;
mod verify;

pub use approach::Approach;
pub use close::Close;
pub use handover::Handover;
pub use open_loop::OpenLoop;
pub use reacquire::Reacquire;
pub use regrasp::Regrasp;
pub use servo::Servo;
pub use verify::Verify;

use crate::config::ControllerConfig;
use hal::{GripperState, Intrinsics, RgbdFrame, Twist};
use nalgebra::{Isometry3, Point2};
use perception::features::FeatureDetector;
use perception::grasp::GraspSynthesizer;
use serde::Serialize;
use std::ops::ControlFlow;

/// How a trial ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "outcome", content = "reason", rename_all = "snake_case")]
pub enum Outcome {
    /// The object is in the hand after the lift.
    Grasped,
    /// The fingers closed but hold nothing (or lost it on the lift).
    Missed(String),
    /// The controller stopped the arm before closing.
    Aborted(AbortReason),
    /// Servo-only runs (Experiment 1, no grasp): the features ended at their goal.
    Reached,
}

/// Why the controller gave up.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AbortReason {
    /// No grasp in the depth image for too long.
    NoGrasp,
    /// The open hand fits no grasp on what the depth images showed (the object is wider than
    /// the hand, too flat, or its faces too steep for the pads): nothing was closed.
    NoGraspFits,
    /// Too few features predicted at the goal to servo on.
    TooFewGoalFeatures,
    /// Matched features stayed below the minimum (the object left the view, blur, occlusion).
    LostFeatures,
    /// The trial took longer than its bound.
    Timeout,
    /// The arm reported a fault.
    ArmFault(String),
    /// The camera stopped delivering frames.
    CameraLost,
    /// The table in the depth image is not at the configured `table_height_m` (millimetres in
    /// the base frame): the floor the TCP keeps above would be wrong, so nothing moves.
    TableHeightMismatch { configured_mm: i64, seen_mm: i64 },
}

/// Everything a state may use besides its own data: configuration, calibration, the grasp
/// synthesiser and the feature detector. Long-lived, shared by all states of a trial.
pub struct Ctx {
    pub cfg: ControllerConfig,
    pub ee_T_cam: Isometry3<f64>,
    pub synthesizer: Box<dyn GraspSynthesizer>,
    pub detector: Box<dyn FeatureDetector>,
    /// Per-frame record of the trial (for reports and figures).
    pub log: Vec<FrameLog>,
    /// Grasps commanded so far this trial (Close counts them, Verify allows
    /// `verify.regrasps` more after a miss).
    pub grasps_commanded: u32,
}

/// One camera frame as the controller sees it: the images and the arm pose at exposure time.
pub struct FrameInput<'a> {
    pub frame: &'a RgbdFrame,
    /// End-effector pose when the frame was exposed.
    pub base_T_ee: Isometry3<f64>,
    pub gripper: GripperState,
    /// When the frame was exposed (s, run clock).
    pub now_s: f64,
    /// When this frame's decision is made (s, run clock; `now_s` plus the frame's latency): a
    /// feed-forward velocity is for then.
    pub decided_s: f64,
}

impl FrameInput<'_> {
    pub fn base_T_cam(&self, ee_T_cam: &Isometry3<f64>) -> Isometry3<f64> {
        self.base_T_ee * ee_T_cam
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.frame.intrinsics
    }
}

/// What the command path and the gripper should do after this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Target twist of the end-effector (base frame) for the 1 kHz shaper.
    pub base_twist: Twist,
    pub gripper: Option<GripperCommand>,
    /// Bring the arm to rest and keep it there.
    pub stop: bool,
}

impl Decision {
    pub fn moving(base_twist: Twist) -> Self {
        Self {
            base_twist,
            gripper: None,
            stop: false,
        }
    }

    pub fn hold() -> Self {
        Self::moving(Twist::ZERO)
    }

    pub fn stop() -> Self {
        Self {
            base_twist: Twist::ZERO,
            gripper: None,
            stop: true,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GripperCommand {
    /// Move the fingers to `width_m` (opening them again after a miss).
    Open { width_m: f64, speed_m_s: f64 },
    Grasp {
        width_m: f64,
        speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    },
}

/// What a state did with a frame.
// The states move by value once a frame whichever way they go; boxing `Go` saves no copy.
#[allow(clippy::large_enum_variant)]
pub enum Step<S> {
    /// Stay in this state (`S`, updated), with the frame's decision.
    Stay(S, Decision),
    /// Leave for another state, which takes the same frame (`Phase::Done`: the arm stops).
    Go(Phase),
}

/// Most states one frame passes through: Approach → Handover → Servo → Close → Verify → Done
/// (Reacquire → Approach → Handover → Servo → Reacquire is shorter).
const MAX_STATES_PER_FRAME: usize = 6;

/// The current state.
pub enum Phase {
    Approach(Approach),
    Handover(Handover),
    Servo(Servo),
    Reacquire(Reacquire),
    OpenLoop(OpenLoop),
    Close(Close),
    Verify(Verify),
    Regrasp(Regrasp),
    Done(Outcome),
}

impl Phase {
    pub fn name(&self) -> &'static str {
        match self {
            Phase::Approach(_) => "approach",
            Phase::Handover(_) => "handover",
            Phase::Servo(_) => "servo",
            Phase::Reacquire(_) => "reacquire",
            Phase::OpenLoop(_) => "open_loop",
            Phase::Close(_) => "close",
            Phase::Verify(_) => "verify",
            Phase::Regrasp(_) => "regrasp",
            Phase::Done(_) => "done",
        }
    }

    /// Advance by one camera frame: follow the states' transitions on this frame until one
    /// stays, and log the frame once (its `state` is the last state that ran, its twist the
    /// decision's).
    pub fn step(self, input: &FrameInput<'_>, ctx: &mut Ctx) -> (Phase, Decision) {
        if let Phase::Done(o) = self {
            return (Phase::Done(o), Decision::stop());
        }
        let mut log = FrameLog::new(input.now_s, self.name());
        let mut step = ControlFlow::Continue(self);
        for _ in 0..MAX_STATES_PER_FRAME {
            let ControlFlow::Continue(phase) = step else {
                break;
            };
            if !matches!(phase, Phase::Done(_)) {
                log.state = phase.name();
            }
            step = phase.enter(input, ctx, &mut log);
        }
        let (phase, decision) = match step {
            ControlFlow::Break(settled) => settled,
            // The edges form no cycle, so this is never reached; if it were, hold where it is.
            ControlFlow::Continue(phase) => (phase, Decision::hold()),
        };
        log.base_twist = twist_array(&decision.base_twist);
        ctx.log.push(log);
        (phase, decision)
    }

    /// One state's step on the frame: settled (`Break`) or the next state (`Continue`).
    fn enter(
        self,
        input: &FrameInput<'_>,
        ctx: &mut Ctx,
        log: &mut FrameLog,
    ) -> ControlFlow<(Phase, Decision), Phase> {
        fn settle<S>(step: Step<S>, wrap: fn(S) -> Phase) -> ControlFlow<(Phase, Decision), Phase> {
            match step {
                Step::Stay(s, d) => ControlFlow::Break((wrap(s), d)),
                Step::Go(next) => ControlFlow::Continue(next),
            }
        }
        match self {
            Phase::Approach(s) => settle(s.step(input, ctx, log), Phase::Approach),
            Phase::Handover(s) => settle(s.step(ctx), Phase::Handover),
            Phase::Servo(s) => settle(s.step(input, ctx, log), Phase::Servo),
            Phase::Reacquire(s) => settle(s.step(input, ctx, log), Phase::Reacquire),
            Phase::OpenLoop(s) => settle(s.step(input, ctx, log), Phase::OpenLoop),
            Phase::Close(s) => settle(s.step(input, ctx, log), Phase::Close),
            Phase::Verify(s) => settle(s.step(input, ctx), Phase::Verify),
            Phase::Regrasp(s) => settle(s.step(input, ctx), Phase::Regrasp),
            Phase::Done(o) => ControlFlow::Break((Phase::Done(o), Decision::stop())),
        }
    }
}

/// Per-frame telemetry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameLog {
    pub t_s: f64,
    pub state: &'static str,
    /// Sensed object distance at the grasp point (Approach).
    pub object_depth_m: Option<f64>,
    /// Mean |f − f*| over the matched features (Servo/Close).
    pub mean_error_px: Option<f64>,
    pub n_matches: usize,
    /// Target twist sent to the command path, (v, ω) base frame.
    pub base_twist: [f64; 6],
    /// The grasp tracked on this frame (Approach): image point, jaw angle, width, quality, and
    /// the TCP goal position in the base frame.
    pub grasp: Option<GraspLog>,
    /// What the controller is doing that its state does not say (e.g. centring a partly
    /// visible object).
    pub note: Option<&'static str>,
    /// Why the grasp is reached open-loop (OpenLoop frames only).
    pub open_loop_reason: Option<&'static str>,
    /// Matched features: (current, goal) pixels, for the image-plane figures.
    #[serde(skip)]
    pub features: Vec<(Point2<f64>, Point2<f64>)>,
}

impl FrameLog {
    pub fn new(t_s: f64, state: &'static str) -> Self {
        Self {
            t_s,
            state,
            object_depth_m: None,
            mean_error_px: None,
            n_matches: 0,
            base_twist: [0.0; 6],
            grasp: None,
            note: None,
            open_loop_reason: None,
            features: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GraspLog {
    pub uv_px: [f64; 2],
    pub theta_rad: f64,
    pub width_m: f64,
    pub quality: f64,
    pub base_goal_m: [f64; 3],
    /// Yaw of the goal's closing axis and of the hand's, base frame (rad).
    pub base_goal_yaw_rad: f64,
    pub base_hand_yaw_rad: f64,
}

/// A twist as `[vx, vy, vz, ωx, ωy, ωz]` (the frame log's and the figures' layout).
pub fn twist_array(t: &Twist) -> [f64; 6] {
    let v = t.to_vector();
    [v[0], v[1], v[2], v[3], v[4], v[5]]
}
