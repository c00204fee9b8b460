//! Handover: at the last frame with valid depth, predict where the recorded features will be
//! seen when the end-effector is at the grasp pose (paper §III-B.2), and start IBVS.

use super::approach::{ValidDepthFrame, VelocityEstimate};
use super::servo::Visual;
use super::{AbortReason, Ctx, Decision, FrameInput, FrameLog, OpenLoop, Outcome, Phase, Servo};
use crate::control::predict_goal_features;
use hal::Twist;
use perception::features::make_detector;
use perception::tracker::Tracker;

pub struct Handover {
    valid: ValidDepthFrame,
    /// The last PBVS command, which IBVS blends out of.
    pbvs_twist: Twist,
    velocity: VelocityEstimate,
}

impl Handover {
    pub(crate) fn new(
        valid: ValidDepthFrame,
        pbvs_twist: Twist,
        velocity: VelocityEstimate,
    ) -> Self {
        Self {
            valid,
            pbvs_twist,
            velocity,
        }
    }

    /// Predict f*, build the feature tracker on the features that have a prediction, and run the
    /// first IBVS step on this frame. Too few predictions: reach the grasp open-loop instead.
    pub fn step(self, input: &FrameInput<'_>, ctx: &mut Ctx) -> (Phase, Decision) {
        ctx.log.push(FrameLog::new(input.now_s, "handover"));
        let v = &self.valid;
        let cam_T_grasp = v.base_T_cam.inverse() * v.base_T_grasp;
        let prediction = predict_goal_features(
            &v.theta.features,
            &v.intrinsics,
            &cam_T_grasp,
            &ctx.ee_T_cam,
        );
        if prediction.features.len() < ctx.cfg.min_features {
            return OpenLoop::new(v.base_T_grasp, v.width_m, "too few predicted goal features")
                .step(input, ctx);
        }
        let indices: Vec<usize> = prediction.features.iter().map(|g| g.index).collect();
        let reference = v.theta.subset(&indices);
        let tracker = match make_detector(&ctx.cfg.extraction.detector)
            .and_then(|d| Tracker::new(d, reference, ctx.cfg.tracker))
        {
            Ok(t) => t,
            Err(_) => {
                return (
                    Phase::Done(Outcome::Aborted(AbortReason::TooFewGoalFeatures)),
                    Decision::stop(),
                )
            }
        };
        let visual = Visual::new(
            tracker,
            &prediction,
            &v.base_T_cam,
            &v.base_T_grasp,
            &v.intrinsics,
            ctx,
            self.pbvs_twist,
            self.velocity,
        );
        Servo::new(visual, v.width_m).step(input, ctx)
    }
}
