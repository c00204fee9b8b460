//! OpenLoop: the depth-only baseline's final phase (and the switching controller's fallback when
//! too few goal features are predicted): the last grasp pose from valid depth is frozen and
//! reached by PBVS on the arm's odometry alone, with no image feedback.

use super::{twist_array, Close, Ctx, Decision, FrameInput, FrameLog, Phase};
use crate::control::pbvs::pbvs_velocity;
use hal::panda::pose_error;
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

    pub fn step(self, input: &FrameInput<'_>, ctx: &mut Ctx) -> (Phase, Decision) {
        let mut log = FrameLog::new(input.now_s, "open_loop");
        log.open_loop_reason = Some(self.reason);
        let (dp, dr) = pose_error(&input.base_T_ee, &self.base_T_grasp);
        if dp.norm() < ctx.cfg.open_loop_close_m && dr.norm() < ctx.cfg.open_loop_close_rad {
            ctx.log.push(log);
            return Close::new(None, self.width_m, input.now_s).step(input, ctx);
        }
        let twist = pbvs_velocity(&input.base_T_ee, &self.base_T_grasp, &ctx.cfg.pbvs_gains);
        log.base_twist = twist_array(&twist);
        ctx.log.push(log);
        (Phase::OpenLoop(self), Decision::moving(twist))
    }
}
