//! What the runner drives at camera rate ([`FrameController`]: the grasp state machine, or
//! Experiment 1's servo-only controller).

use crate::machine::{AbortReason, Approach, Ctx, Decision, FrameInput, Outcome, Phase};

/// From a trial's frame log: the object distance last sensed by the approach (on the frame
/// that found it too near, which left the approach), and the mean feature error on the last
/// IBVS frame.
pub fn log_figures(log: &[crate::machine::FrameLog]) -> (Option<f64>, Option<f64>) {
    let handover_distance_m = log
        .iter()
        .position(|l| l.state != "approach")
        .and_then(|i| log[..=i].iter().rev().find_map(|l| l.object_depth_m));
    (
        handover_distance_m,
        log.iter().rev().find_map(|l| l.mean_error_px),
    )
}

/// Sees every camera frame with the log entry the controller wrote for it and the frame's
/// processing time in s (figures, frame strips, live log lines). Runs on the camera side only.
pub type FrameObserver<'a> = &'a mut dyn FnMut(&hal::RgbdFrame, &crate::machine::FrameLog, f64);

/// What the runner drives at camera rate: the grasp state machine, or the servo-only
/// controller of Experiment 1.
pub trait FrameController {
    /// Consume one camera frame, logging it once (nothing once done); the decision reaches the
    /// command path after the latency.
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

/// The grasp state machine from its first state, as the runner drives it.
pub fn grasp_machine(ctx: &mut Ctx) -> impl FrameController + '_ {
    Machine {
        phase: Some(Phase::Approach(Approach::new(&ctx.cfg))),
        ctx,
    }
}
