//! Handover: at the last frame with valid depth, predict where the recorded features will be
//! seen when the end-effector is at the grasp pose (paper §III-B.2), and start IBVS.

use super::approach::ValidDepthFrame;
use super::object_track::ObjectTrack;
use super::servo::FeatureServo;
use super::{AbortReason, Ctx, OpenLoop, Outcome, Phase, Servo, Step};
use crate::control::predict_goal_features;
use hal::Twist;
use perception::features::make_detector;
use perception::tracker::Tracker;

pub struct Handover {
    valid: ValidDepthFrame,
    /// The last PBVS command, which IBVS blends out of.
    pbvs_twist: Twist,
    track: ObjectTrack,
}

impl Handover {
    pub(crate) fn new(valid: ValidDepthFrame, pbvs_twist: Twist, track: ObjectTrack) -> Self {
        Self {
            valid,
            pbvs_twist,
            track,
        }
    }

    /// Predict f*, build the feature tracker on the features that have a prediction, and run the
    /// first IBVS step on this frame. Too few predictions: reach the grasp open-loop instead.
    /// Predict the goal features and go on to Servo on the same frame (or, without enough of
    /// them, to OpenLoop); never stays.
    pub fn step(self, ctx: &mut Ctx) -> Step<Self> {
        let v = &self.valid;
        let cam_T_grasp = v.base_T_cam.inverse() * v.base_T_grasp;
        let prediction = predict_goal_features(
            &v.feature_set.features,
            &v.intrinsics,
            &cam_T_grasp,
            &ctx.ee_T_cam,
        );
        if prediction.features.len() < ctx.cfg.servo.min_features {
            return Step::Go(Phase::OpenLoop(OpenLoop::new(
                v.base_T_grasp,
                v.width_m,
                "too few predicted goal features",
            )));
        }
        let indices: Vec<usize> = prediction.features.iter().map(|g| g.index).collect();
        let reference = v.feature_set.subset(&indices);
        let tracker = match make_detector(&ctx.cfg.approach.extraction.detector)
            .and_then(|d| Tracker::new(d, reference, ctx.cfg.servo.tracker))
        {
            Ok(t) => t,
            Err(_) => {
                return Step::Go(Phase::Done(Outcome::Aborted(
                    AbortReason::TooFewGoalFeatures,
                )))
            }
        };
        let servo = FeatureServo::new(
            tracker,
            &prediction,
            &v.base_T_cam,
            &v.base_T_grasp,
            &v.intrinsics,
            ctx,
            self.pbvs_twist,
            self.track,
        );
        Step::Go(Phase::Servo(Servo::new(servo, v.width_m)))
    }
}
