//! OpenLoop: the depth-only baseline's final phase (and the switching controller's fallback when
//! too few goal features are predicted): the last grasp pose from valid depth is frozen and
//! reached by PBVS on the arm's odometry alone, with no image feedback.

use super::{Close, Ctx, Decision, FrameInput, FrameLog, Phase, Step};
use crate::control::pbvs::pbvs_velocity;
use hal::panda::pose_error;
use hal::Twist;
use nalgebra::Isometry3;

pub struct OpenLoop {
    base_T_grasp: Isometry3<f64>,
    width_m: f64,
    /// Why the trial is open-loop from here (reported in the log).
    reason: &'static str,
}

impl OpenLoop {
    pub(crate) fn new(base_T_grasp: Isometry3<f64>, width_m: f64, reason: &'static str) -> Self {
        Self {
            base_T_grasp,
            width_m,
            reason,
        }
    }

    pub fn step(self, input: &FrameInput<'_>, ctx: &mut Ctx, log: &mut FrameLog) -> Step<Self> {
        log.open_loop_reason = Some(self.reason);
        let (dp, dr) = pose_error(&input.base_T_ee, &self.base_T_grasp);
        if dp.norm() < ctx.cfg.open_loop.open_loop_close_m
            && dr.norm() < ctx.cfg.open_loop.open_loop_close_rad
        {
            return Step::Go(Phase::Close(Close::new(
                None,
                Twist::ZERO,
                self.width_m,
                input.now_s,
            )));
        }
        let twist = pbvs_velocity(
            &input.base_T_ee,
            &self.base_T_grasp,
            &ctx.cfg.approach.pbvs_gains,
        );
        Step::Stay(self, Decision::moving(twist))
    }
}
