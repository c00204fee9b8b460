//! Close: command the grasp with the synthesiser's width and keep servoing while the fingers
//! travel (a moving object keeps moving for the ~0.5 s they take), then verify.

use super::servo::Visual;
use super::{twist_array, Ctx, Decision, FrameInput, FrameLog, GripperCommand, Phase, Verify};
use crate::config::CloseRule;
use hal::Twist;

/// Fingers take at least this long to report motion after the command.
const MIN_CLOSE_S: f64 = 0.1;

pub struct Close {
    /// Present when closing after IBVS: the servo continues while features allow.
    visual: Option<Visual>,
    width_m: f64,
    started_s: f64,
    commanded: bool,
}

impl Close {
    pub(crate) fn new(visual: Option<Visual>, width_m: f64, started_s: f64) -> Self {
        Self {
            visual,
            width_m,
            started_s,
            commanded: false,
        }
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx) -> (Phase, Decision) {
        let mut log = FrameLog::new(input.now_s, "close");
        let twist = match self.visual.as_mut().map(|v| v.step(input, ctx, &mut log)) {
            Some(Ok(step)) => step.base_twist,
            // Features lost while closing: hold still and let the fingers finish.
            Some(Err(_)) | None => Twist::ZERO,
        };
        log.base_twist = twist_array(&twist);
        ctx.log.push(log);
        let mut decision = Decision::moving(twist);
        if !self.commanded {
            self.commanded = true;
            let c = &ctx.cfg;
            let (width_m, epsilon_m) = match c.close_rule {
                // Width 0 closes until the fingers stop on the object; any stop counts here and
                // Verify checks it was not on nothing.
                CloseRule::UntilContact => (0.0, hal::panda::HAND_MAX_WIDTH_M),
                CloseRule::PredictedWidth => (
                    self.width_m.clamp(0.0, hal::panda::HAND_MAX_WIDTH_M),
                    c.gripper_epsilon_m,
                ),
            };
            decision.gripper = Some(GripperCommand::Grasp {
                width_m,
                speed_m_s: c.gripper_speed_m_s,
                force_n: c.gripper_force_n,
                epsilon_m,
            });
            return (Phase::Close(self), decision);
        }
        if input.now_s - self.started_s >= MIN_CLOSE_S && !input.gripper.is_moving {
            return Verify::new(input).step(input, ctx);
        }
        (Phase::Close(self), decision)
    }
}
