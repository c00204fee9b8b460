//! Reacquire: the features were lost (or the object is predicted out of the image) too near for
//! depth. The paper's controller would stop there; this one backs off along the approach axis,
//! following the object's estimated motion and keeping it under the camera, until depth at the
//! object is valid again, and starts a new Approach (which re-detects the grasp, re-records Θ
//! and hands over again). A bounded number of times per trial, then the named abort.

use super::approach::centring_velocity;
use super::object_track::ObjectTrack;
use super::{AbortReason, Approach, Ctx, Decision, FrameInput, FrameLog, Outcome, Phase, Step};
use crate::control::depth_validity::depth_validity;
use hal::Twist;
use nalgebra::{Isometry3, Point3, Vector3};

pub struct Reacquire {
    track: ObjectTrack,
    started_s: f64,
}

impl Reacquire {
    /// Counts as one of the trial's re-acquisitions.
    pub(crate) fn new(mut track: ObjectTrack, now_s: f64) -> Self {
        track.reacquisitions += 1;
        Self {
            track,
            started_s: now_s,
        }
    }

    pub fn step(self, input: &FrameInput<'_>, ctx: &mut Ctx, log: &mut FrameLog) -> Step<Self> {
        let c = &ctx.cfg;
        if input.now_s - self.started_s > c.reacquire.timeout_s {
            return Step::Go(Phase::Done(Outcome::Aborted(AbortReason::LostFeatures)));
        }
        let Some(base_p) = self.track.predicted_grasp_point(input.now_s) else {
            return Step::Go(Phase::Done(Outcome::Aborted(AbortReason::LostFeatures)));
        };
        let base_T_cam = input.base_T_cam(&ctx.ee_T_cam);
        let intr = input.intrinsics();
        let seen = intr
            .project(&(base_T_cam.inverse() * base_p))
            .filter(|uv| intr.contains(uv))
            .map(|uv| {
                depth_validity(
                    &input.frame.depth,
                    &uv,
                    c.handover.depth_window_px,
                    c.reacquire.clear_range_m,
                    c.handover.max_invalid_depth_fraction,
                )
            });
        log.object_depth_m = seen.and_then(|v| v.object_depth_m);
        if seen.is_some_and(|v| v.valid) {
            return Step::Go(Phase::Approach(Approach::resume(c, self.track)));
        }
        log.note = Some("re-acquiring: backing off until depth is valid");
        let twist = back_off_twist(
            &input.base_T_ee,
            &base_T_cam,
            &base_p,
            self.track.kalman_feed_forward(input.decided_s),
            c.reacquire.back_off_speed_m_s,
            c.approach.pbvs_gains.linear_per_s[0],
            c.approach.pbvs_gains.max_linear_m_s,
        );
        Step::Stay(self, Decision::moving(twist))
    }
}

/// Up the approach axis (the end-effector's z) at `speed_m_s`, plus the object's feed-forward
/// velocity and a planar proportional term (`gain_per_s`, capped at `max_planar_m_s`) that
/// brings the optical axis over the predicted grasp point `base_p`. No rotation.
fn back_off_twist(
    base_T_ee: &Isometry3<f64>,
    base_T_cam: &Isometry3<f64>,
    base_p: &Point3<f64>,
    feed_forward_m_s: Vector3<f64>,
    speed_m_s: f64,
    gain_per_s: f64,
    max_planar_m_s: f64,
) -> Twist {
    let approach_axis = base_T_ee.rotation * Vector3::z();
    let centring = centring_velocity(base_T_cam, &base_p.coords, gain_per_s, max_planar_m_s)
        .unwrap_or_else(Vector3::zeros);
    Twist::new(
        -approach_axis * speed_m_s + centring + feed_forward_m_s,
        Vector3::zeros(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A hand pointing straight down backs off straight up; a camera looking straight down at a
    /// point 3 cm to its +x is moved towards +x (capped), and the feed-forward adds on top.
    #[test]
    fn backs_off_up_the_approach_axis_and_centres_the_object() {
        let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
        let base_T_ee = Isometry3::from_parts(Translation3::new(0.45, 0.0, 0.2), down);
        let base_T_cam = base_T_ee;
        let twist = back_off_twist(
            &base_T_ee,
            &base_T_cam,
            &Point3::new(0.48, 0.0, 0.05),
            Vector3::zeros(),
            0.1,
            1.0,
            0.02,
        );
        assert!((twist.linear_m_s - Vector3::new(0.02, 0.0, 0.1)).norm() < 1e-12);
        assert_eq!(twist.angular_rad_s, Vector3::zeros());
        let centred = back_off_twist(
            &base_T_ee,
            &base_T_cam,
            &Point3::new(0.45, 0.0, 0.05),
            Vector3::new(0.0, 0.05, 0.0),
            0.1,
            1.0,
            0.02,
        );
        assert!((centred.linear_m_s - Vector3::new(0.0, 0.05, 0.1)).norm() < 1e-12);
    }
}
