//! Servo: IBVS on the features matched to Θᶠ, driving them to the predicted goal
//! (paper §III-B.1 and §III-B.3), blended out of the last PBVS command.

use super::goal_path::{DescentRule, GoalPath};
use super::object_track::ObjectTrack;
use super::{
    AbortReason, Close, Ctx, Decision, FrameInput, FrameLog, Outcome, Phase, Reacquire, Step,
};
use crate::config::{FeedForward, IbvsDepth};
use crate::control::feature_weights::feature_weights;
use crate::control::ibvs::{
    blend_at_switch, cam_twist_to_base_ee_twist, held_tilt_ibvs_velocity, tilt_rate,
    weighted_ibvs_velocity, FeaturePair,
};
use crate::control::object_motion::{
    planar_rigid_fit, planar_turn_sigma_rad, points_on_their_heights,
};
use crate::control::GoalPrediction;
use hal::Twist;
use nalgebra::{Isometry3, Point2, Point3, Vector3};
use perception::tracker::Tracker;

/// The IBVS machinery, kept by Servo and by Close (which keeps servoing while the fingers move).
pub(crate) struct FeatureServo {
    tracker: Tracker,
    /// f*: pre-grasp, the descent, the grasp.
    path: GoalPath,
    /// The features' 3-D points at Handover, base frame (odometry depth, object velocity).
    base_points: Vec<Point3<f64>>,
    pbvs_twist: Twist,
    /// Jump between the last PBVS and the first IBVS command, blended out from `switch_s`.
    blend: Option<(Twist, f64)>,
    track: ObjectTrack,
    /// The grasp point's planar position at Handover (base frame): the features' displacement
    /// since is the object's.
    handover_grasp_xy: nalgebra::Vector2<f64>,
    /// The grasp's orientation: the tilt the wrist holds.
    base_R_grasp: nalgebra::UnitQuaternion<f64>,
    lost_since_s: Option<f64>,
    /// The turn filter's angle minus the features' turn since Handover, fixed on the first fit:
    /// the filter's angle stays continuous across re-acquisitions.
    turn_ref_rad: Option<f64>,
}

/// One step of the feature servo: the twist to command and the mean feature error, or no usable features.
pub(crate) struct FeatureServoStep {
    pub base_twist: Twist,
    pub mean_error_px: Option<f64>,
    /// How long the features have been too few (s), while they are.
    pub lost_for_s: Option<f64>,
}

impl FeatureServo {
    /// The features' Handover points come from `prediction` seen from `base_T_cam_f`; the goal
    /// path leads to `base_T_grasp` through the pre-grasp pose `pregrasp_height_m` above it.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tracker: Tracker,
        prediction: &GoalPrediction,
        base_T_cam_f: &Isometry3<f64>,
        base_T_grasp: &Isometry3<f64>,
        intrinsics: &hal::Intrinsics,
        ctx: &Ctx,
        pbvs_twist: Twist,
        track: ObjectTrack,
    ) -> Self {
        let base_points: Vec<Point3<f64>> = prediction
            .features
            .iter()
            .map(|g| base_T_cam_f * g.cam_p_m)
            .collect();
        let path = GoalPath::new(
            &base_points,
            prediction.features.iter().map(|g| g.goal_px).collect(),
            *base_T_grasp,
            ctx.ee_T_cam,
            *intrinsics,
            ctx.cfg.servo.pregrasp_height_m,
        );
        Self {
            tracker,
            path,
            base_points,
            pbvs_twist,
            blend: None,
            track,
            handover_grasp_xy: base_T_grasp.translation.vector.xy(),
            base_R_grasp: base_T_grasp.rotation,
            lost_since_s: None,
            turn_ref_rad: None,
        }
    }

    /// Whether the trial may still re-acquire (the controller does, attempts are left).
    pub fn may_reacquire(&self, cfg: &crate::config::ControllerConfig) -> bool {
        self.track.may_reacquire(cfg)
    }

    /// The object's motion estimate, for re-acquisition.
    pub fn into_track(self) -> ObjectTrack {
        self.track
    }

    /// Whether the object's predicted grasp point (the motion filter's) projects into the image
    /// seen from `base_T_cam`; true while nothing is predicted.
    pub fn object_predicted_in_view(
        &self,
        input: &FrameInput<'_>,
        base_T_cam: &Isometry3<f64>,
    ) -> bool {
        let Some(p) = self.track.predicted_grasp_point(input.now_s) else {
            return true;
        };
        let intr = input.intrinsics();
        intr.project(&(base_T_cam.inverse() * p))
            .is_some_and(|uv| intr.contains(&uv))
    }

    /// Whether the first (pre-grasp) stage is still being servoed to.
    pub fn in_pregrasp(&self) -> bool {
        self.path.in_pregrasp()
    }

    /// Whether the goal is the grasp itself (pre-grasp and descent done).
    pub fn at_grasp(&self) -> bool {
        self.path.at_grasp()
    }

    /// Pre-grasp reached: go down the approach axis.
    pub fn start_descent(&mut self) {
        self.path.start_descent();
    }

    /// The fingers are closing: the goal stays at the grasp.
    pub fn hold_at_grasp(&mut self) {
        self.path.hold_at_grasp();
    }

    /// Match, build the IBVS pairs, compute the command. Without enough usable features the
    /// target is zero (the command path decelerates smoothly); `Err` once that lasted too long.
    pub fn step(
        &mut self,
        input: &FrameInput<'_>,
        ctx: &Ctx,
        log: &mut FrameLog,
    ) -> Result<FeatureServoStep, AbortReason> {
        let intr = input.frame.intrinsics;
        let base_T_cam = input.base_T_cam(&ctx.ee_T_cam);
        let cam_T_base = base_T_cam.inverse();
        let tracked = crate::profile::timed(crate::profile::Section::Perception, || {
            self.tracker.track(&input.frame.color, &intr)
        });
        let matched = match tracked {
            Ok(r) => r.matched_points(),
            Err(_) => Vec::new(),
        };
        let goals_px = self.path.goals(&self.base_points, input.now_s);
        let pixels: Vec<Point2<f64>> = matched.iter().map(|(_, p)| *p).collect();
        let then: Vec<Point3<f64>> = matched.iter().map(|(i, _)| self.base_points[*i]).collect();
        let seen = points_on_their_heights(&intr, &base_T_cam, &pixels, &then);
        let ibvs_depth = ctx.cfg.controller.ibvs_depth(ctx.cfg.servo.ibvs_depth);
        let pairs: Vec<FeaturePair> = matched
            .iter()
            .zip(&seen)
            .map(|((i, p), now)| FeaturePair {
                current_px: *p,
                goal_px: goals_px[*i],
                depth_m: match ibvs_depth {
                    IbvsDepth::Fixed { depth_m } => depth_m,
                    IbvsDepth::Odometry => (cam_T_base * now.unwrap_or(self.base_points[*i]))
                        .z
                        .max(0.02),
                },
            })
            .collect();
        log.n_matches = pairs.len();
        log.features = pairs.iter().map(|p| (p.current_px, p.goal_px)).collect();
        let c = &ctx.cfg;
        let weights = if c.controller.robust_weights(c.servo.robust_weights) {
            feature_weights(&pairs, c.servo.robust_min_scale_px)
        } else {
            vec![1.0; pairs.len()]
        };
        let result = if c.controller.holds_tilt(c.servo.hold_tilt) {
            let tilt_base = tilt_rate(
                &input.base_T_ee.rotation,
                &self.base_R_grasp,
                c.servo.tilt_gain_per_s,
            );
            held_tilt_ibvs_velocity(
                &intr,
                &pairs,
                &weights,
                &(ctx.ee_T_cam.rotation.inverse() * Vector3::z()),
                &(cam_T_base.rotation * tilt_base),
                c.servo.ibvs_gain_per_s,
                c.servo.min_features,
                c.servo.max_condition,
            )
        } else {
            weighted_ibvs_velocity(
                &intr,
                &pairs,
                &weights,
                c.servo.ibvs_gain_per_s,
                c.servo.min_features,
                c.servo.max_condition,
            )
        };
        let (gate_px, retreat_px) = c
            .controller
            .descent_thresholds_px(c.servo.descent_gate_px, c.servo.retreat_error_px);
        let rule = DescentRule {
            speed_m_s: c.servo.descent_speed_m_s,
            gate_px,
            retreat_px,
            gain_per_s: c.servo.ibvs_gain_per_s,
        };
        let descent_m_s = self.path.descent_velocity(
            input.now_s,
            result.as_ref().ok().map(|s| s.mean_error_px),
            &rule,
        );
        if self.path.rising() {
            log.note = Some("the hand fell behind: the goal goes back up");
        }
        let feed_forward = c.controller.feed_forward();
        if feed_forward == FeedForward::Kalman {
            // The object's motion from the features IBVS kept (a mismatch would move it).
            let kept = seen_features(&matched, &seen, |k| weights[k] > 0.0);
            if let Some((motion, turn_sigma_rad)) = self.object_motion(&kept, ctx) {
                let p = motion * Point2::from(self.handover_grasp_xy);
                self.track.see_features(input.now_s, p.coords, &ctx.cfg);
                let turn = motion.rotation.angle();
                let at = self.track.yaw.yaw_at(input.now_s).unwrap_or(0.0);
                let reference = *self.turn_ref_rad.get_or_insert(at - turn);
                self.track
                    .see_turn(input.now_s, reference + turn, turn_sigma_rad);
            }
        }
        match result {
            Ok(step) => {
                self.lost_since_s = None;
                let ee_twist =
                    cam_twist_to_base_ee_twist(&step.cam_twist, &base_T_cam, &input.base_T_ee);
                let twist = match feed_forward {
                    FeedForward::Kalman => {
                        // The blend starts from the last PBVS command, feed-forward included, so
                        // it blends the whole command.
                        let mut command = ee_twist
                            .capped(c.servo.ibvs_max_linear_m_s, c.servo.ibvs_max_angular_rad_s);
                        command.linear_m_s += self.track.kalman_feed_forward(input.decided_s);
                        command.angular_rad_s.z += self.track.yaw_feed_forward(c);
                        let mut twist =
                            self.blended(&command, input.now_s, c.servo.blend_rate_per_s);
                        twist.linear_m_s += descent_m_s;
                        twist
                    }
                    FeedForward::Off | FeedForward::Smoothed => {
                        let twist = self.blended(&ee_twist, input.now_s, c.servo.blend_rate_per_s);
                        // Scaled as a whole (direction kept) into the servo speeds: a few bad
                        // matches must not whip the wrist around.
                        let mut twist = twist
                            .capped(c.servo.ibvs_max_linear_m_s, c.servo.ibvs_max_angular_rad_s);
                        twist.linear_m_s += descent_m_s;
                        if feed_forward == FeedForward::Smoothed {
                            twist.linear_m_s += self.smoothed_velocity(
                                &seen_features(&matched, &seen, |_| true),
                                input,
                                ctx,
                            );
                        }
                        twist
                    }
                };
                log.mean_error_px = Some(step.mean_error_px);
                Ok(FeatureServoStep {
                    base_twist: twist,
                    mean_error_px: Some(step.mean_error_px),
                    lost_for_s: None,
                })
            }
            Err(_) => {
                let since = *self.lost_since_s.get_or_insert(input.now_s);
                if input.now_s - since >= c.servo.lost_features_timeout_s {
                    Err(AbortReason::LostFeatures)
                } else {
                    // While the features are too few, follow the object's estimated motion
                    // (nothing without the Kalman feed-forward): the command path decelerates
                    // smoothly to it.
                    let base_twist = match feed_forward {
                        FeedForward::Kalman => Twist::new(
                            self.track.kalman_feed_forward(input.decided_s),
                            Vector3::z() * self.track.yaw_feed_forward(c),
                        ),
                        _ => Twist::ZERO,
                    };
                    Ok(FeatureServoStep {
                        base_twist,
                        mean_error_px: None,
                        lost_for_s: Some(input.now_s - since),
                    })
                }
            }
        }
    }

    /// `command` plus the jump from the last PBVS command at the switch, decaying
    /// ([`blend_at_switch`]); the jump is fixed on the first IBVS command.
    fn blended(&mut self, command: &Twist, now_s: f64, rate_per_s: f64) -> Twist {
        let (jump, t0) = *self.blend.get_or_insert_with(|| {
            let j = Twist::new(
                self.pbvs_twist.linear_m_s - command.linear_m_s,
                self.pbvs_twist.angular_rad_s - command.angular_rad_s,
            );
            (j, now_s)
        });
        blend_at_switch(command, &jump, now_s - t0, rate_per_s)
    }

    /// Each seen feature's Handover point and its displacement since (base frame), from
    /// `seen`: (feature, its point now). None with fewer than `servo.min_features`.
    fn feature_motion(
        &self,
        seen: &[(usize, Point3<f64>)],
        ctx: &Ctx,
    ) -> Option<Vec<(Point3<f64>, Vector3<f64>)>> {
        let moved: Vec<(Point3<f64>, Vector3<f64>)> = seen
            .iter()
            .map(|(i, now)| (self.base_points[*i], now - self.base_points[*i]))
            .collect();
        (moved.len() >= ctx.cfg.servo.min_features).then_some(moved)
    }

    /// The object's planar rigid motion since Handover (base x, y), from the seen features:
    /// applied to the grasp point there it gives the grasp point now (a turning object's grasp,
    /// not its features' centroid); with its turn's standard deviation at the features' noise.
    fn object_motion(
        &self,
        seen: &[(usize, Point3<f64>)],
        ctx: &Ctx,
    ) -> Option<(nalgebra::Isometry2<f64>, f64)> {
        let pairs: Vec<_> = self
            .feature_motion(seen, ctx)?
            .iter()
            .map(|(then, moved)| (then.coords.xy(), (then + moved).coords.xy()))
            .collect();
        let sigma = planar_turn_sigma_rad(&pairs, ctx.cfg.object_motion.features_sigma_m);
        Some((planar_rigid_fit(&pairs)?, sigma))
    }

    /// The object's planar displacement since Handover (base frame): the seen features' mean
    /// displacement. None with fewer than `servo.min_features` features.
    fn object_displacement(
        &self,
        seen: &[(usize, Point3<f64>)],
        ctx: &Ctx,
    ) -> Option<Vector3<f64>> {
        let moved = self.feature_motion(seen, ctx)?;
        let mut sum = Vector3::zeros();
        for (_, d) in &moved {
            sum += d;
        }
        let mut displacement = sum / moved.len() as f64;
        displacement.z = 0.0;
        Some(displacement)
    }

    /// `switching-ff`'s planar object velocity: the smoothed rate of [`Self::object_displacement`]
    /// (its estimate carries the Approach's last grasp position, as in earlier rounds).
    fn smoothed_velocity(
        &mut self,
        seen: &[(usize, Point3<f64>)],
        input: &FrameInput<'_>,
        ctx: &Ctx,
    ) -> Vector3<f64> {
        if let Some(displacement) = self.object_displacement(seen, ctx) {
            self.track
                .smoothed
                .update(input.now_s, displacement, ctx.cfg.ff_smoothing);
        }
        self.track.smoothed.base_velocity_m_s
    }
}

/// The matched features (index into Θ) with a point now, those at a matched position `k` with
/// `keep(k)`.
fn seen_features(
    matched: &[(usize, Point2<f64>)],
    seen: &[Option<Point3<f64>>],
    keep: impl Fn(usize) -> bool,
) -> Vec<(usize, Point3<f64>)> {
    matched
        .iter()
        .zip(seen)
        .enumerate()
        .filter_map(|(k, ((i, _), now))| keep(k).then_some((*i, (*now)?)))
        .collect()
}

pub struct Servo {
    servo: FeatureServo,
    width_m: f64,
    frames_below: u32,
}

impl Servo {
    pub(crate) fn new(servo: FeatureServo, width_m: f64) -> Self {
        Self {
            servo,
            width_m,
            frames_below: 0,
        }
    }

    pub fn step(mut self, input: &FrameInput<'_>, ctx: &mut Ctx, log: &mut FrameLog) -> Step<Self> {
        let step = match self.servo.step(input, ctx, log) {
            Ok(s) => s,
            Err(reason) => return Step::Go(Phase::Done(Outcome::Aborted(reason))),
        };
        let lost = step
            .lost_for_s
            .is_some_and(|s| s >= ctx.cfg.reacquire.lost_features_s);
        // Only a controller that may still re-acquire projects the predicted object.
        if self.servo.may_reacquire(&ctx.cfg)
            && (lost
                || !self
                    .servo
                    .object_predicted_in_view(input, &input.base_T_cam(&ctx.ee_T_cam)))
        {
            return Step::Go(Phase::Reacquire(Reacquire::new(
                self.servo.into_track(),
                input.now_s,
            )));
        }
        match step.mean_error_px {
            Some(e) if e < ctx.cfg.servo.close_error_px => self.frames_below += 1,
            _ => self.frames_below = 0,
        }
        if !self.servo.in_pregrasp() && !self.servo.at_grasp() {
            // Descending: the goal moves, closing waits for the grasp itself.
            self.frames_below = 0;
        }
        if self.frames_below >= ctx.cfg.servo.close_frames {
            if self.servo.in_pregrasp() {
                self.servo.start_descent();
                self.frames_below = 0;
            } else {
                return Step::Go(Phase::Close(Close::new(
                    Some(self.servo),
                    step.base_twist,
                    self.width_m,
                    input.now_s,
                )));
            }
        }
        Step::Stay(self, Decision::moving(step.base_twist))
    }
}
