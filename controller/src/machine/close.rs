//! Close: command the grasp with the synthesiser's width and keep servoing while the fingers
//! travel (a moving object keeps moving for the ~0.5 s they take), then verify.

use super::servo::FeatureServo;
use super::{Ctx, Decision, FrameInput, FrameLog, GripperCommand, Phase, Step, Verify};
use crate::config::CloseRule;
use hal::Twist;

/// Fingers take at least this long to report motion after the command.
const MIN_CLOSE_S: f64 = 0.1;

/// The width and tolerance Close commands the hand with (`hal::Gripper::grasp`).
fn grasp_width_and_epsilon(rule: CloseRule, synth_width_m: f64, epsilon_m: f64) -> (f64, f64) {
    match rule {
        // Width 0 closes until the fingers stop on the object; any stop counts here and
        // Verify checks it was not on nothing.
        CloseRule::UntilContact => (0.0, hal::panda::HAND_MAX_WIDTH_M),
        CloseRule::PredictedWidth => (
            synth_width_m.clamp(0.0, hal::panda::HAND_MAX_WIDTH_M),
            epsilon_m,
        ),
    }
}

pub struct Close {
    /// Present when closing after IBVS: the servo continues while features allow.
    servo: Option<FeatureServo>,
    /// The twist decided on the frame Close began, by the state that handed over (its servo
    /// step already ran on that frame, so it is not run again); `None` once used.
    entry_twist: Option<Twist>,
    width_m: f64,
    started_s: f64,
    commanded: bool,
}

impl Close {
    pub(crate) fn new(
        mut servo: Option<FeatureServo>,
        entry_twist: Twist,
        width_m: f64,
        started_s: f64,
    ) -> Self {
        if let Some(servo) = servo.as_mut() {
            servo.hold_at_grasp();
        }
        Self {
            servo,
            entry_twist: Some(entry_twist),
            width_m,
            started_s,
            commanded: false,
        }
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx, log: &mut FrameLog) -> Step<Self> {
        let twist = match (self.entry_twist.take(), self.servo.as_mut()) {
            (Some(twist), _) => twist,
            (None, Some(servo)) => match servo.step(input, ctx, log) {
                Ok(step)
                    if step
                        .mean_error_px
                        .is_some_and(|e| e > ctx.cfg.close.follow_error_px) =>
                {
                    // The object left the grasp: hold still for the rest of Close.
                    self.servo = None;
                    Twist::ZERO
                }
                Ok(step) => step.base_twist,
                // Features lost while closing: hold still and let the fingers finish.
                Err(_) => Twist::ZERO,
            },
            (None, None) => Twist::ZERO,
        };
        let mut decision = Decision::moving(twist);
        if !self.commanded {
            self.commanded = true;
            ctx.grasps_commanded += 1;
            let c = &ctx.cfg;
            let (width_m, epsilon_m) = grasp_width_and_epsilon(
                c.close.close_rule,
                self.width_m,
                c.close.gripper_epsilon_m,
            );
            decision.gripper = Some(GripperCommand::Grasp {
                width_m,
                speed_m_s: c.close.gripper_speed_m_s,
                force_n: c.close.gripper_force_n,
                epsilon_m,
            });
            return Step::Stay(self, decision);
        }
        if input.now_s - self.started_s >= MIN_CLOSE_S && !input.gripper.is_moving {
            return Step::Go(Phase::Verify(Verify::new(input)));
        }
        Step::Stay(self, decision)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::panda::HAND_MAX_WIDTH_M;

    #[test]
    fn until_contact_accepts_any_stop_and_predicted_width_only_near_it() {
        // GG-CNN's width for a 45 mm object is ~1.5–2× it: until-contact must still accept the
        // fingers stopping at 45 mm, predicted-width (±30 mm of 90 mm) must not.
        let stop_m = 0.045;
        let accepts = |(w, e): (f64, f64)| (stop_m - w).abs() <= e;
        let until = grasp_width_and_epsilon(CloseRule::UntilContact, 0.09, 0.03);
        assert_eq!(until, (0.0, HAND_MAX_WIDTH_M));
        assert!(accepts(until));
        let predicted = grasp_width_and_epsilon(CloseRule::PredictedWidth, 0.09, 0.03);
        assert_eq!(predicted, (HAND_MAX_WIDTH_M, 0.03), "clamped to the hand");
        assert!(!accepts(predicted));
    }
}
