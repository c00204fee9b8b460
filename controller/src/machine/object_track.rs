//! What the machine knows of the object's motion, carried from state to state: the feed-forward
//! estimates and how many re-acquisitions the trial has used.

use crate::config::{ControllerConfig, FeedForward};
use crate::control::object_motion::{ObjectMotionFilter, YawRateFilter};
use nalgebra::{Isometry3, Point3, Vector2, Vector3};

/// Planar velocity of the object from successive positions (`switching-ff`).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct VelocityEstimate {
    last: Option<(f64, Vector3<f64>)>,
    pub base_velocity_m_s: Vector3<f64>,
}

impl VelocityEstimate {
    /// Exponentially smoothed finite difference of planar positions.
    pub fn update(&mut self, t_s: f64, base_p: Vector3<f64>, smoothing: f64) {
        if let Some((t0, p0)) = self.last {
            let dt = t_s - t0;
            if dt > 1e-3 {
                let mut v = (base_p - p0) / dt;
                v.z = 0.0;
                self.base_velocity_m_s = self.base_velocity_m_s * (1.0 - smoothing) + v * smoothing;
            }
        }
        self.last = Some((t_s, base_p));
    }
}

/// The object's motion as the controller estimates it, and the trial's re-acquisitions.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ObjectTrack {
    /// `switching-ff`'s estimate.
    pub smoothed: VelocityEstimate,
    /// `switching`'s Kalman filter of the grasp point's planar position.
    pub filter: ObjectMotionFilter,
    /// `switching`'s Kalman filter of the object's turn about the vertical (Servo).
    pub yaw: YawRateFilter,
    /// Height of the grasp point in the base frame (m), last seen.
    pub grasp_z_m: Option<f64>,
    /// Re-acquisitions started so far.
    pub reacquisitions: u32,
}

impl ObjectTrack {
    pub fn new(cfg: &ControllerConfig) -> Self {
        Self {
            smoothed: VelocityEstimate::default(),
            filter: ObjectMotionFilter::new(cfg.object_motion),
            yaw: YawRateFilter::new(cfg.object_motion),
            grasp_z_m: None,
            reacquisitions: 0,
        }
    }

    /// The tracked grasp at `t_s` (Approach): the controller's estimate updated, and what it
    /// feeds forward at `ff_at_s` (base frame, planar).
    pub fn see_grasp(
        &mut self,
        t_s: f64,
        base_p: Vector3<f64>,
        cfg: &ControllerConfig,
        ff_at_s: f64,
    ) -> Vector3<f64> {
        self.grasp_z_m = Some(base_p.z);
        match cfg.controller.feed_forward() {
            FeedForward::Off => {}
            FeedForward::Smoothed => self.smoothed.update(t_s, base_p, cfg.ff_smoothing),
            FeedForward::Kalman => {
                self.filter
                    .update(t_s, base_p.xy(), cfg.object_motion.grasp_sigma_m);
            }
        }
        self.feed_forward(cfg, ff_at_s)
    }

    /// What is fed forward at `ff_at_s` without a new measurement (base frame, planar).
    pub fn feed_forward(&self, cfg: &ControllerConfig, ff_at_s: f64) -> Vector3<f64> {
        match cfg.controller.feed_forward() {
            FeedForward::Off => Vector3::zeros(),
            FeedForward::Smoothed => self.smoothed.base_velocity_m_s,
            FeedForward::Kalman => self.kalman_feed_forward(ff_at_s),
        }
    }

    /// The grasp point's planar position measured from the matched features at `t_s` (Servo).
    pub fn see_features(&mut self, t_s: f64, base_p: Vector2<f64>, cfg: &ControllerConfig) {
        self.filter
            .update(t_s, base_p, cfg.object_motion.features_sigma_m);
    }

    /// The object's turn measured from the matched features at `t_s` (Servo), against the
    /// filter's reference.
    pub fn see_turn(&mut self, t_s: f64, yaw_rad: f64, sigma_rad: f64) {
        self.yaw.update(t_s, yaw_rad, sigma_rad);
    }

    /// The turn rate about the base z axis to feed forward to the wrist (rad/s; 0 unless
    /// `object_motion.feed_yaw_forward`).
    pub fn yaw_feed_forward(&self, cfg: &ControllerConfig) -> f64 {
        if cfg.object_motion.feed_yaw_forward {
            self.yaw.feed_forward_rad_s()
        } else {
            0.0
        }
    }

    /// The Kalman filter's feed-forward at `t_s` as a base-frame velocity (m/s).
    pub fn kalman_feed_forward(&self, t_s: f64) -> Vector3<f64> {
        let v = self.filter.feed_forward_m_s(t_s);
        Vector3::new(v.x, v.y, 0.0)
    }

    /// `base_T`, seen at `then_s`, moved on to `now_s` by what the Kalman filter feeds forward
    /// (unchanged for the controllers without it, before it has a velocity, or backwards).
    pub fn carried_forward(
        &self,
        base_T: &Isometry3<f64>,
        then_s: f64,
        now_s: f64,
    ) -> Isometry3<f64> {
        let mut moved = *base_T;
        moved.translation.vector += self.kalman_feed_forward(now_s) * (now_s - then_s).max(0.0);
        moved
    }

    /// Where the grasp point is predicted at `t_s` (base frame), once it has been seen.
    pub fn predicted_grasp_point(&self, t_s: f64) -> Option<Point3<f64>> {
        let p = self.filter.position_at(t_s)?;
        Some(Point3::new(p.x, p.y, self.grasp_z_m?))
    }

    /// Whether another re-acquisition is allowed.
    pub fn may_reacquire(&self, cfg: &ControllerConfig) -> bool {
        cfg.controller.reacquires()
            && self.reacquisitions < cfg.reacquire.max_attempts
            && self.filter.started()
    }
}
