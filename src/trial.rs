//! Running one grasp in lockstep on any HAL: the 1 kHz command path every tick, the state
//! machine on every camera frame, and the perception latency between them.
//!
//! The twist computed from the frame exposed at `t` reaches the command path at `t + latency`;
//! meanwhile the shaper keeps applying the previous target, as on the real robot. The arm pose
//! used for a frame is the one at its exposure time (from a 1 kHz pose history).

use crate::command::mailbox::split;
use crate::command::{CommandShaper, Mailbox, TimedTwist};
use crate::machine::{
    AbortReason, Approach, Ctx, Decision, FrameInput, GripperCommand, Outcome, Phase,
};
use hal::{panda, Arm, Gripper, HalError, RgbdCamera, Ticker};
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};

/// Timing of a trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialTiming {
    /// Perception + control latency from exposure to command (s).
    pub latency_s: f64,
    /// No camera frame for this long ⇒ abort (s).
    pub camera_timeout_s: f64,
}

impl Default for TrialTiming {
    fn default() -> Self {
        Self {
            latency_s: 1.0 / 30.0,
            camera_timeout_s: 0.5,
        }
    }
}

/// What a trial did, as the controller saw it.
#[derive(Debug, Clone, Serialize)]
pub struct TrialSummary {
    pub outcome: Outcome,
    /// The state the machine was in when it ended.
    pub terminal_state: &'static str,
    pub time_in_state_s: BTreeMap<&'static str, f64>,
    pub duration_s: f64,
    /// Sensed object distance on the last frame before Handover (m).
    pub handover_distance_m: Option<f64>,
    /// Mean feature error on the last IBVS frame (px).
    pub final_feature_error_px: Option<f64>,
    /// Peaks of the commanded end-effector motion (1 kHz command stream).
    pub max_ee_speed_m_s: f64,
    pub max_ee_accel_m_s2: f64,
    pub max_ee_jerk_m_s3: f64,
    /// Commands beyond the Panda's Cartesian velocity/acceleration/jerk limits, or not finite.
    pub limit_violations: u64,
    /// Time from the decision to stop until the arm was commanded at rest (s).
    pub time_to_rest_s: Option<f64>,
    /// The open-loop reason, if the trial went open-loop.
    pub open_loop_reason: Option<&'static str>,
}

/// Peaks of a commanded twist stream.
#[derive(Default)]
struct CommandStats {
    last_v: Vector3<f64>,
    last_a: Vector3<f64>,
    max_v: f64,
    max_a: f64,
    max_j: f64,
    violations: u64,
}

impl CommandStats {
    fn push(
        &mut self,
        v: Vector3<f64>,
        w: Vector3<f64>,
        dt: f64,
        w_last: &mut Vector3<f64>,
        wa_last: &mut Vector3<f64>,
    ) {
        let a = (v - self.last_v) / dt;
        let j = (a - self.last_a) / dt;
        let wa = (w - *w_last) / dt;
        let wj = (wa - *wa_last) / dt;
        self.max_v = self.max_v.max(v.norm());
        self.max_a = self.max_a.max(a.norm());
        self.max_j = self.max_j.max(j.norm());
        let finite = v.iter().chain(w.iter()).all(|x| x.is_finite());
        let over = !finite
            || v.norm() > panda::EE_LINEAR_VEL_MAX_M_S
            || a.norm() > panda::EE_LINEAR_ACC_MAX_M_S2
            || j.norm() > panda::EE_LINEAR_JERK_MAX_M_S3
            || w.norm() > panda::EE_ANGULAR_VEL_MAX_RAD_S
            || wa.norm() > panda::EE_ANGULAR_ACC_MAX_RAD_S2
            || wj.norm() > panda::EE_ANGULAR_JERK_MAX_RAD_S3;
        if over {
            self.violations += 1;
        }
        self.last_v = v;
        self.last_a = a;
        *w_last = w;
        *wa_last = wa;
    }
}

/// From a trial's frame log: the sensed object distance on the last frame before Handover, and
/// the mean feature error on the last IBVS frame.
pub fn log_figures(log: &[crate::machine::FrameLog]) -> (Option<f64>, Option<f64>) {
    let handover_distance_m = log
        .iter()
        .position(|l| l.state != "approach")
        .and_then(|i| log[..i].iter().rev().find_map(|l| l.object_depth_m));
    (
        handover_distance_m,
        log.iter().rev().find_map(|l| l.mean_error_px),
    )
}

/// Sees every camera frame with the log entry the controller wrote for it (figures, frame
/// strips). Runs on the 30 Hz side only.
pub type FrameObserver<'a> = &'a mut dyn FnMut(&hal::RgbdFrame, &crate::machine::FrameLog);

/// What the lockstep loop drives at camera rate: the grasp state machine, or the servo-only
/// controller of Experiment 1.
pub trait FrameController {
    /// Consume one camera frame; the decision reaches the command path after the latency.
    fn on_frame(&mut self, input: &FrameInput<'_>) -> Decision;
    /// Name of the current state (for time-in-state).
    fn state_name(&self) -> &'static str;
    /// The outcome, once the controller is done.
    fn outcome(&self) -> Option<Outcome>;
    /// End the controller from outside (arm fault, lost camera, timeout).
    fn abort(&mut self, reason: AbortReason);
    /// The per-frame log written so far.
    fn log(&self) -> &[crate::machine::FrameLog];
}

/// The grasp state machine as a [`FrameController`].
struct Machine<'c> {
    phase: Option<Phase>,
    ctx: &'c mut Ctx,
}

impl FrameController for Machine<'_> {
    fn on_frame(&mut self, input: &FrameInput<'_>) -> Decision {
        let phase = self
            .phase
            .take()
            .unwrap_or(Phase::Done(Outcome::Aborted(AbortReason::Timeout)));
        let (next, decision) = phase.step(input, self.ctx);
        self.phase = Some(next);
        decision
    }

    fn state_name(&self) -> &'static str {
        self.phase.as_ref().map_or("done", Phase::name)
    }

    fn outcome(&self) -> Option<Outcome> {
        match &self.phase {
            Some(Phase::Done(o)) => Some(o.clone()),
            _ => None,
        }
    }

    fn abort(&mut self, reason: AbortReason) {
        self.phase = Some(Phase::Done(Outcome::Aborted(reason)));
    }

    fn log(&self) -> &[crate::machine::FrameLog] {
        &self.ctx.log
    }
}

/// The grasp state machine from its first state, as the loops drive it (lockstep here, real
/// time in [`crate::realtime`]).
pub fn grasp_machine(ctx: &mut Ctx) -> impl FrameController + '_ {
    Machine {
        phase: Some(Phase::Approach(Approach::new(ctx.cfg.grasp_tracker))),
        ctx,
    }
}

/// Run one grasp on `world` until the machine reaches an outcome and the arm is at rest.
pub fn run_trial<W>(
    world: &mut W,
    ctx: &mut Ctx,
    timing: &TrialTiming,
    observer: Option<FrameObserver<'_>>,
) -> Result<TrialSummary, HalError>
where
    W: Arm + Gripper + RgbdCamera + Ticker,
{
    let (shaper, timeout_s) = (ctx.cfg.shaper, ctx.cfg.trial_timeout_s);
    let mut machine = grasp_machine(ctx);
    run_lockstep(world, &mut machine, shaper, timeout_s, timing, observer)
}

/// The lockstep loop: the 1 kHz command path every tick, `controller` on every camera frame,
/// until it has an outcome and the arm is at rest (or `timeout_s` has passed).
pub fn run_lockstep<W>(
    world: &mut W,
    controller: &mut dyn FrameController,
    shaper_config: crate::command::ShaperConfig,
    timeout_s: f64,
    timing: &TrialTiming,
    mut observer: Option<FrameObserver<'_>>,
) -> Result<TrialSummary, HalError>
where
    W: Arm + Gripper + RgbdCamera + Ticker,
{
    let mut shaper = CommandShaper::new(shaper_config).map_err(|e| HalError::InvalidRequest {
        device: "command path",
        detail: e,
    })?;
    let mut mailbox = Mailbox::new();
    let (mut tx, mut rx) = split(&mut mailbox);
    let dt = world.period_s();
    let start_s = world.now_s();
    let mut pending: VecDeque<(f64, Decision)> = VecDeque::new();
    let mut poses: VecDeque<(f64, Isometry3<f64>)> = VecDeque::new();
    let mut time_in_state: BTreeMap<&'static str, f64> = BTreeMap::new();
    let mut stats = CommandStats::default();
    let (mut w_last, mut wa_last) = (Vector3::zeros(), Vector3::zeros());
    let mut last_frame_s = start_s;
    let mut last_state: &'static str = controller.state_name();
    let mut stop_at_s: Option<f64> = None;
    let mut rest_at_s: Option<f64> = None;
    let mut outcome: Option<Outcome> = None;
    loop {
        world.tick()?;
        let now = world.now_s();
        let arm = Arm::state(world);
        poses.push_back((now, arm.base_T_ee));
        while poses.front().is_some_and(|(t, _)| now - t > 0.5) {
            poses.pop_front();
        }
        *time_in_state.entry(last_state).or_default() += dt;
        if let (Some(fault), None) = (arm.fault, &outcome) {
            controller.abort(AbortReason::ArmFault(fault.to_string()));
            outcome = controller.outcome();
        }
        while pending.front().is_some_and(|(t, _)| *t <= now) {
            let (_, d) = pending.pop_front().expect("front exists");
            if d.stop {
                shaper.request_stop();
                stop_at_s.get_or_insert(now);
            } else {
                // A full mailbox means the command path stalled: the watchdog stops the arm.
                let _ = tx.send(TimedTwist {
                    base_twist: d.base_twist,
                    issued_s: now,
                });
            }
            if let Some(GripperCommand::Grasp {
                width_m,
                speed_m_s,
                force_n,
                epsilon_m,
            }) = d.gripper
            {
                world.grasp(width_m, speed_m_s, force_n, epsilon_m)?;
            }
        }
        let (cmd, status) = shaper.tick(now, dt, &arm, &mut rx);
        stats.push(
            status.base_twist.linear_m_s,
            status.base_twist.angular_rad_s,
            dt,
            &mut w_last,
            &mut wa_last,
        );
        if arm.fault.is_none() {
            world.command(&cmd)?;
        }
        if outcome.is_some() {
            if stop_at_s.is_none() {
                shaper.request_stop();
                stop_at_s = Some(now);
            }
            if shaper.at_rest() {
                rest_at_s.get_or_insert(now);
                break;
            }
            if now - stop_at_s.unwrap_or(now) > 3.0 {
                break;
            }
            continue;
        }
        if let Some(frame) =
            crate::profile::timed(crate::profile::Section::Render, || world.poll_frame())?
        {
            last_frame_s = now;
            let base_T_ee = poses
                .iter()
                .min_by(|a, b| {
                    (a.0 - frame.capture_time_s)
                        .abs()
                        .total_cmp(&(b.0 - frame.capture_time_s).abs())
                })
                .map(|p| p.1)
                .unwrap_or(arm.base_T_ee);
            let input = FrameInput {
                frame: &frame,
                base_T_ee,
                gripper: Gripper::state(world),
                now_s: frame.capture_time_s,
            };
            let logged = controller.log().len();
            let decision = controller.on_frame(&input);
            if let (Some(obs), Some(entry)) = (
                observer.as_mut(),
                controller.log().get(logged..).and_then(|l| l.last()),
            ) {
                obs(&frame, entry);
            }
            outcome = controller.outcome();
            if outcome.is_none() {
                last_state = controller.state_name();
            }
            pending.push_back((frame.capture_time_s + timing.latency_s, decision));
        } else if now - last_frame_s > timing.camera_timeout_s {
            controller.abort(AbortReason::CameraLost);
            outcome = controller.outcome();
        }
        if outcome.is_none() && now - start_s > timeout_s {
            controller.abort(AbortReason::Timeout);
            outcome = controller.outcome();
        }
    }
    let log = controller.log();
    let (handover_distance_m, final_feature_error_px) = log_figures(log);
    Ok(TrialSummary {
        outcome: outcome.unwrap_or(Outcome::Aborted(AbortReason::Timeout)),
        terminal_state: last_state,
        time_in_state_s: time_in_state,
        duration_s: world.now_s() - start_s,
        handover_distance_m,
        final_feature_error_px,
        max_ee_speed_m_s: stats.max_v,
        max_ee_accel_m_s2: stats.max_a,
        max_ee_jerk_m_s3: stats.max_j,
        limit_violations: stats.violations,
        time_to_rest_s: rest_at_s.zip(stop_at_s).map(|(r, s)| r - s),
        open_loop_reason: log.iter().find_map(|l| l.open_loop_reason),
    })
}
