//! Verify: the gripper must report a hold at a non-zero width, then still hold after a short
//! lift. Fingers closed on nothing go to Regrasp while `verify.regrasps` allows.

use super::{Ctx, Decision, FrameInput, Outcome, Phase, Regrasp, Step};
use crate::control::pbvs::pbvs_velocity;
use hal::panda::pose_error;
use hal::Twist;
use nalgebra::{Isometry3, Translation3};

/// Give up waiting for the lift after this long (s).
const LIFT_TIMEOUT_S: f64 = 4.0;

pub struct Verify {
    base_T_lifted: Isometry3<f64>,
    started_s: f64,
    checked_closed: bool,
}

impl Verify {
    pub(crate) fn new(input: &FrameInput<'_>) -> Self {
        Self {
            base_T_lifted: input.base_T_ee,
            started_s: input.now_s,
            checked_closed: false,
        }
    }

    fn holding(input: &FrameInput<'_>, ctx: &Ctx) -> bool {
        input.gripper.is_grasped && input.gripper.width_m >= ctx.cfg.verify.min_held_width_m
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx) -> Step<Self> {
        if !self.checked_closed {
            if !Self::holding(input, ctx) {
                return Step::Go(if ctx.grasps_commanded <= ctx.cfg.verify.regrasps {
                    Phase::Regrasp(Regrasp::new(input, ctx))
                } else {
                    Phase::Done(Outcome::Missed("fingers closed on nothing".into()))
                });
            }
            self.checked_closed = true;
            self.base_T_lifted =
                Translation3::new(0.0, 0.0, ctx.cfg.verify.lift_m) * self.base_T_lifted;
        }
        let (dp, _) = pose_error(&input.base_T_ee, &self.base_T_lifted);
        let done = dp.norm() < 0.003 || input.now_s - self.started_s > LIFT_TIMEOUT_S;
        if done {
            let outcome = if Self::holding(input, ctx) {
                Outcome::Grasped
            } else {
                Outcome::Missed("object slipped out during the lift".into())
            };
            return Step::Go(Phase::Done(outcome));
        }
        let twist = straight_move(
            &input.base_T_ee,
            &self.base_T_lifted,
            ctx,
            ctx.cfg.verify.lift_speed_m_s,
        );
        Step::Stay(self, Decision::moving(twist))
    }
}

/// The approach's PBVS law towards `base_T_goal`, its linear speed capped at `max_speed_m_s`
/// (the lift, a regrasp's rise).
pub(super) fn straight_move(
    base_T_ee: &Isometry3<f64>,
    base_T_goal: &Isometry3<f64>,
    ctx: &Ctx,
    max_speed_m_s: f64,
) -> Twist {
    let mut twist = pbvs_velocity(base_T_ee, base_T_goal, &ctx.cfg.approach.pbvs_gains);
    let speed = twist.linear_m_s.norm();
    if speed > max_speed_m_s {
        twist.linear_m_s *= max_speed_m_s / speed;
    }
    twist
}
