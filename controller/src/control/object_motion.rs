//! The object's planar motion, estimated for feed-forward (the paper, §V, on its main failure,
//! fast objects leaving the view: "This could be mitigated by incorporating an object velocity
//! estimator and feed-forward control"): a constant-velocity Kalman filter on the object's position in
//! the base frame's x–y plane, fed by the tracked grasp during Approach and by the matched
//! features during Servo. Its velocity covariance decides how much of the estimate is fed
//! forward ([`ObjectMotionFilter::feed_forward_m_s`]).

use crate::geometry::camera::{back_project, camera_matrix};
use nalgebra::{
    Isometry2, Matrix2, Matrix2x4, Matrix4, Matrix4x2, Translation2, UnitComplex, Vector2, Vector4,
};
use serde::{Deserialize, Serialize};

/// Noise model and gating of the filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectMotionConfig {
    /// Standard deviation of the object's acceleration, white (m/s²): how fast a pushed object
    /// changes speed. A 15 cm/s object on a 1 rad/s path accelerates by ~0.15 m/s².
    pub accel_sigma_m_s2: f64,
    /// Prior standard deviation of each velocity component (m/s) before any measurement.
    pub initial_speed_sigma_m_s: f64,
    /// Measurement noise of the tracked grasp's position (m, each axis).
    pub grasp_sigma_m: f64,
    /// Measurement noise of the position from the matched features (m, each axis).
    pub features_sigma_m: f64,
    /// Innovations beyond this squared Mahalanobis distance are outliers (χ², 2 dof;
    /// 13.8 is the 99.9 % quantile) …
    pub gate_chi2: f64,
    /// … unless this many come in a row: then the object is where they say (a re-detected
    /// grasp), and the position is reset, the velocity kept.
    pub max_rejections_in_row: u32,
    /// Largest feed-forward speed (m/s).
    pub max_feed_forward_m_s: f64,
}

impl Default for ObjectMotionConfig {
    fn default() -> Self {
        Self {
            accel_sigma_m_s2: 0.3,
            initial_speed_sigma_m_s: 0.1,
            grasp_sigma_m: 0.003,
            features_sigma_m: 0.0015,
            gate_chi2: 13.8,
            max_rejections_in_row: 3,
            max_feed_forward_m_s: 0.25,
        }
    }
}

impl ObjectMotionConfig {
    /// The first field that is out of range, with its name and what it must be.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        for (name, v) in [
            ("object_motion.accel_sigma_m_s2", self.accel_sigma_m_s2),
            (
                "object_motion.initial_speed_sigma_m_s",
                self.initial_speed_sigma_m_s,
            ),
            ("object_motion.grasp_sigma_m", self.grasp_sigma_m),
            ("object_motion.features_sigma_m", self.features_sigma_m),
            ("object_motion.gate_chi2", self.gate_chi2),
            (
                "object_motion.max_feed_forward_m_s",
                self.max_feed_forward_m_s,
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((name, format!("{name} = {v} must be a positive number")));
            }
        }
        Ok(())
    }
}

/// What a measurement did to the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeasurementUse {
    /// The first one: the position taken as measured.
    Started,
    Fused,
    /// Beyond the gate: ignored.
    Rejected,
    /// The last of `max_rejections_in_row` outliers: the position moved there.
    Reset,
}

/// State `x = (p_x, p_y, v_x, v_y)` (base frame, m and m/s) and its covariance, at time `t_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectMotionFilter {
    cfg: ObjectMotionConfig,
    state: Option<(f64, Vector4<f64>, Matrix4<f64>)>,
    rejected_in_row: u32,
}

impl ObjectMotionFilter {
    pub fn new(cfg: ObjectMotionConfig) -> Self {
        Self {
            cfg,
            state: None,
            rejected_in_row: 0,
        }
    }

    /// Whether any measurement has come in.
    pub fn started(&self) -> bool {
        self.state.is_some()
    }

    /// Fuse a measured position `base_p_m` (x, y) taken at `t_s` with noise `sigma_m` (each
    /// axis); the filter is first predicted to `t_s` (a measurement older than the state only
    /// updates it, without going back in time).
    pub fn update(&mut self, t_s: f64, base_p_m: Vector2<f64>, sigma_m: f64) -> MeasurementUse {
        if !(t_s.is_finite() && base_p_m.iter().all(|c| c.is_finite())) {
            return MeasurementUse::Rejected;
        }
        let Some((t0, x0, p0)) = self.state else {
            let s_v = self.cfg.initial_speed_sigma_m_s;
            let p = Matrix4::from_diagonal(&Vector4::new(
                sigma_m * sigma_m,
                sigma_m * sigma_m,
                s_v * s_v,
                s_v * s_v,
            ));
            self.state = Some((t_s, Vector4::new(base_p_m.x, base_p_m.y, 0.0, 0.0), p));
            return MeasurementUse::Started;
        };
        let (x, p) = predict(&x0, &p0, (t_s - t0).max(0.0), self.cfg.accel_sigma_m_s2);
        let h = measurement_matrix();
        let r = Matrix2::identity() * (sigma_m * sigma_m);
        let innovation = base_p_m - h * x;
        let s = h * p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return MeasurementUse::Rejected;
        };
        let t = t_s.max(t0);
        let d2 = (innovation.transpose() * s_inv * innovation)[(0, 0)];
        if d2 > self.cfg.gate_chi2 {
            self.rejected_in_row += 1;
            if self.rejected_in_row < self.cfg.max_rejections_in_row.max(1) {
                // Keep the prediction's time base: the next measurement predicts from here.
                self.state = Some((t, x, p));
                return MeasurementUse::Rejected;
            }
            self.rejected_in_row = 0;
            let mut x = x;
            x.x = base_p_m.x;
            x.y = base_p_m.y;
            let mut p = p;
            for i in 0..4 {
                p[(0, i)] = 0.0;
                p[(1, i)] = 0.0;
                p[(i, 0)] = 0.0;
                p[(i, 1)] = 0.0;
            }
            p[(0, 0)] = sigma_m * sigma_m;
            p[(1, 1)] = sigma_m * sigma_m;
            self.state = Some((t, x, p));
            return MeasurementUse::Reset;
        }
        self.rejected_in_row = 0;
        let k: Matrix4x2<f64> = p * h.transpose() * s_inv;
        let x = x + k * innovation;
        // Joseph form: stays symmetric positive definite in floating point.
        let i_kh = Matrix4::identity() - k * h;
        let p = i_kh * p * i_kh.transpose() + k * r * k.transpose();
        self.state = Some((t, x, p));
        MeasurementUse::Fused
    }

    /// Estimated position (x, y) at `t_s` (extrapolated at the estimated velocity).
    pub fn position_at(&self, t_s: f64) -> Option<Vector2<f64>> {
        self.state.map(|(t0, x, _)| {
            let dt = (t_s - t0).max(0.0);
            Vector2::new(x[0] + x[2] * dt, x[1] + x[3] * dt)
        })
    }

    /// Estimated velocity (x, y) and the trace of its covariance (m²/s²).
    pub fn velocity(&self) -> Option<(Vector2<f64>, f64)> {
        self.state
            .map(|(_, x, p)| (Vector2::new(x[2], x[3]), p[(2, 2)] + p[(3, 3)]))
    }

    /// The velocity to feed forward: the estimate `v̂` shrunk by its uncertainty,
    /// `v̂ · |v̂|² / (|v̂|² + tr Σ_v)` (the gain that minimises the expected squared error of
    /// `k v̂` as an estimate of `v`, with `k` from the estimate itself), capped at
    /// `max_feed_forward_m_s`. A fresh filter (large Σ_v) or a static object (small `v̂`) feeds
    /// nearly nothing forward; a well-tracked moving object is fed forward in full.
    pub fn feed_forward_m_s(&self) -> Vector2<f64> {
        let Some((v, trace)) = self.velocity() else {
            return Vector2::zeros();
        };
        let v2 = v.norm_squared();
        if v2 <= 0.0 {
            return Vector2::zeros();
        }
        let ff = v * (v2 / (v2 + trace));
        let cap = self.cfg.max_feed_forward_m_s;
        if ff.norm() > cap {
            ff * (cap / ff.norm())
        } else {
            ff
        }
    }
}

/// The planar rigid motion (a turn, then a shift) that maps each pair's first point onto its
/// second best in least squares: Umeyama's closed form (1991) without scale, which in 2-D is
/// the turn `atan2(Σ p̃ × q̃, Σ p̃ · q̃)` over the pairs centred on their means, and the shift that
/// maps one mean onto the other. Why not the mean displacement: a turning object moves each of
/// its points differently, and the matched features are a different subset every frame.
/// `None` without a pair; points that coincide give no turn (`atan2(0, 0) = 0`).
pub fn planar_rigid_fit(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> Option<Isometry2<f64>> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let (from_mean, to_mean) = pairs
        .iter()
        .fold((Vector2::zeros(), Vector2::zeros()), |(a, b), (p, q)| {
            (a + p / n, b + q / n)
        });
    let (cross, dot) = pairs.iter().fold((0.0, 0.0), |(c, d), (p, q)| {
        let (p, q) = (p - from_mean, q - to_mean);
        (c + p.perp(&q), d + p.dot(&q))
    });
    let turn = UnitComplex::new(cross.atan2(dot));
    Some(Isometry2::from_parts(
        Translation2::from(to_mean - turn * from_mean),
        turn,
    ))
}

/// Where each feature is now on an object that moves on the table: the ray through its pixel
/// `pixels_px[k]` in the camera at `base_T_cam`, back-projected (paper eq. (1)) onto the height
/// of its point at Handover, `base_then[k]` — a planar motion (shifts, turns about the
/// vertical) keeps every point's height. The point at its Handover depth in the current camera
/// would be off by the object's travel times the sine of the camera's tilt, a bias that grows
/// with the travel. None where the ray meets that plane behind the camera or nowhere.
pub fn points_on_their_heights(
    intr: &hal::Intrinsics,
    base_T_cam: &nalgebra::Isometry3<f64>,
    pixels_px: &[nalgebra::Point2<f64>],
    base_then: &[nalgebra::Point3<f64>],
) -> Vec<Option<nalgebra::Point3<f64>>> {
    let c = camera_matrix(intr, base_T_cam);
    pixels_px
        .iter()
        .zip(base_then)
        .map(|(px, then)| back_project(&c, px, then.z).ok())
        .collect()
}

/// `H`: the position is measured.
fn measurement_matrix() -> Matrix2x4<f64> {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

/// Constant-velocity prediction over `dt_s` with white acceleration noise of standard deviation
/// `accel_sigma`: `x ← F x`, `P ← F P Fᵀ + Q`, `Q` per axis `σ² [[dt⁴/4, dt³/2], [dt³/2, dt²]]`.
fn predict(
    x: &Vector4<f64>,
    p: &Matrix4<f64>,
    dt_s: f64,
    accel_sigma: f64,
) -> (Vector4<f64>, Matrix4<f64>) {
    let mut f = Matrix4::identity();
    f[(0, 2)] = dt_s;
    f[(1, 3)] = dt_s;
    let q2 = accel_sigma * accel_sigma;
    let (a, b, c) = (
        dt_s.powi(4) / 4.0 * q2,
        dt_s.powi(3) / 2.0 * q2,
        dt_s * dt_s * q2,
    );
    let mut q = Matrix4::zeros();
    for axis in 0..2 {
        q[(axis, axis)] = a;
        q[(axis, axis + 2)] = b;
        q[(axis + 2, axis)] = b;
        q[(axis + 2, axis + 2)] = c;
    }
    (f * x, f * p * f.transpose() + q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// An object shifted and turned on the table, seen by a camera tilted 15° from vertical
    /// that has moved too: each feature's pixel lands back on the point it moved to.
    #[test]
    fn features_of_an_object_moved_on_the_table_are_found_where_they_went() {
        use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
        let intr = hal::Intrinsics::d415_640x480();
        let then = [
            Point3::new(0.44, 0.01, 0.03),
            Point3::new(0.47, -0.02, 0.05),
            Point3::new(0.45, 0.03, 0.02),
        ];
        let motion = Isometry3::from_parts(
            Translation3::new(0.08, -0.05, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let about = Point3::new(0.45, 0.0, 0.0);
        let moved: Vec<Point3<f64>> = then.iter().map(|p| about + motion * (p - about)).collect();
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.26);
        let base_T_cam = Isometry3::from_parts(Translation3::new(0.55, -0.05, 0.2), down * tilt);
        let pixels: Vec<_> = moved
            .iter()
            .map(|p| intr.project(&(base_T_cam.inverse() * p)).unwrap())
            .collect();
        let found = points_on_their_heights(&intr, &base_T_cam, &pixels, &then);
        for (f, m) in found.iter().zip(&moved) {
            let d = (f.unwrap() - m).norm();
            assert!(d < 1e-9, "{d} m off");
        }
    }

    /// Without process noise and from a diffuse prior, the filter is recursive least squares:
    /// its velocity is the slope of the straight-line fit to the positions, and its position
    /// that line at the last time. Checked against the closed-form fit.
    #[test]
    fn without_process_noise_it_is_the_least_squares_line() {
        let cfg = ObjectMotionConfig {
            accel_sigma_m_s2: 1e-12,
            initial_speed_sigma_m_s: 1e4,
            gate_chi2: 1e12,
            ..Default::default()
        };
        let mut f = ObjectMotionFilter::new(cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (ts, xs): (Vec<f64>, Vec<f64>) = (0..20)
            .map(|i| {
                let t = i as f64 / 30.0;
                (t, 0.4 + 0.07 * t + rng.gen_range(-0.002..0.002))
            })
            .unzip();
        for (t, x) in ts.iter().zip(&xs) {
            f.update(*t, Vector2::new(*x, -0.5 * *x), 0.001);
        }
        let n = ts.len() as f64;
        let (mt, mx) = (ts.iter().sum::<f64>() / n, xs.iter().sum::<f64>() / n);
        let sxy: f64 = ts.iter().zip(&xs).map(|(t, x)| (t - mt) * (x - mx)).sum();
        let sxx: f64 = ts.iter().map(|t| (t - mt).powi(2)).sum();
        let slope = sxy / sxx;
        let last = mx + slope * (ts[19] - mt);
        let (v, _) = f.velocity().unwrap();
        assert!((v.x - slope).abs() < 1e-6, "{} vs {slope}", v.x);
        assert!((v.y + 0.5 * slope).abs() < 1e-6);
        let p = f.position_at(ts[19]).unwrap();
        assert!((p.x - last).abs() < 1e-7, "{} vs {last}", p.x);
    }

    /// A 10 cm/s object on a circle seen with 3 mm noise at 30 Hz: after a second the velocity
    /// is within 2.5 cm/s, the feed-forward nearly all of it; a static object gets almost none.
    #[test]
    fn tracks_a_moving_object_and_feeds_forward_with_confidence() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut f = ObjectMotionFilter::new(ObjectMotionConfig::default());
        let mut still = ObjectMotionFilter::new(ObjectMotionConfig::default());
        let truth = |t: f64| Vector2::new(0.1 * t.sin(), 0.1 * (1.0 - t.cos()));
        let mut first_ff = None;
        for i in 0..=45 {
            let t = i as f64 / 30.0;
            let noise = Vector2::new(rng.gen_range(-0.005..0.005), rng.gen_range(-0.005..0.005));
            f.update(t, truth(t) + noise, 0.003);
            still.update(t, Vector2::new(0.45, 0.0) + noise, 0.003);
            first_ff.get_or_insert(f.feed_forward_m_s().norm());
        }
        let t: f64 = 1.5;
        let v_true = Vector2::new(0.1 * t.cos(), 0.1 * t.sin());
        let (v, _) = f.velocity().unwrap();
        assert!((v - v_true).norm() < 0.025, "{v} vs {v_true}");
        assert_eq!(
            first_ff,
            Some(0.0),
            "nothing is fed forward on one measurement"
        );
        let ff = f.feed_forward_m_s();
        assert!(ff.norm() > 0.8 * v.norm(), "{ff} of {v}");
        assert!(still.feed_forward_m_s().norm() < 0.01);
    }

    #[test]
    fn outliers_are_gated_and_a_persistent_jump_resets_the_position() {
        let mut f = ObjectMotionFilter::new(ObjectMotionConfig::default());
        for i in 0..30 {
            let t = i as f64 / 30.0;
            assert_ne!(
                f.update(t, Vector2::new(0.05 * t, 0.0), 0.003),
                MeasurementUse::Rejected
            );
        }
        let before = f.velocity().unwrap().0;
        // One mismatched grasp 5 cm off: ignored, the velocity untouched.
        assert_eq!(
            f.update(1.0, Vector2::new(0.1, 0.05), 0.003),
            MeasurementUse::Rejected
        );
        assert_eq!(f.velocity().unwrap().0, before);
        // Three in a row: the object is there now.
        f.update(1.033, Vector2::new(0.1, 0.05), 0.003);
        assert_eq!(
            f.update(1.067, Vector2::new(0.1, 0.05), 0.003),
            MeasurementUse::Reset
        );
        let p = f.position_at(1.067).unwrap();
        assert!((p - Vector2::new(0.1, 0.05)).norm() < 1e-12);
        // Non-finite input never enters.
        assert_eq!(
            f.update(1.1, Vector2::new(f64::NAN, 0.0), 0.003),
            MeasurementUse::Rejected
        );
        assert!(f.position_at(1.1).unwrap().iter().all(|c| c.is_finite()));
    }

    /// The closed-form fit against a search: the turn minimising the summed squared residual
    /// over a fine grid of angles (each with its best shift, the means' difference), refined by
    /// bisection on the residual's slope; on a turned and shifted noisy point set, with the
    /// pairs' subset of a turning object.
    #[test]
    fn the_planar_rigid_fit_is_the_least_squares_turn_and_shift() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let truth = Isometry2::new(Vector2::new(0.03, -0.02), 0.7);
        let pairs: Vec<(Vector2<f64>, Vector2<f64>)> = (0..12)
            .map(|_| {
                let p = Vector2::new(rng.gen_range(0.4..0.46), rng.gen_range(-0.03..0.03));
                let noise = Vector2::new(rng.gen_range(-3e-4..3e-4), rng.gen_range(-3e-4..3e-4));
                (p, (truth * nalgebra::Point2::from(p)).coords + noise)
            })
            .collect();
        let cost = |angle: f64| {
            let r = UnitComplex::new(angle);
            let n = pairs.len() as f64;
            let shift: Vector2<f64> =
                pairs.iter().map(|(p, q)| q - r * p).sum::<Vector2<f64>>() / n;
            pairs
                .iter()
                .map(|(p, q)| (r * p + shift - q).norm_squared())
                .sum::<f64>()
        };
        let grid_best = (0..3600)
            .map(|i| -std::f64::consts::PI + i as f64 * std::f64::consts::TAU / 3600.0)
            .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
            .unwrap();
        let (mut lo, mut hi) = (grid_best - 0.002, grid_best + 0.002);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if cost(mid + 1e-9) > cost(mid - 1e-9) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let searched = 0.5 * (lo + hi);
        let fit = planar_rigid_fit(&pairs).unwrap();
        assert!(
            (fit.rotation.angle() - searched).abs() < 1e-6,
            "{fit} vs {searched}"
        );
        assert!(
            (fit.rotation.angle() - 0.7).abs() < 0.01,
            "{}",
            fit.rotation.angle()
        );
        // A grasp point off the features' centroid: where the fit puts it, not the mean shift.
        let grasp = nalgebra::Point2::new(0.47, 0.01);
        assert!((fit * grasp - truth * grasp).norm() < 5e-4);
        // A lone pair: the shift alone; none: nothing.
        let one = planar_rigid_fit(&pairs[..1]).unwrap();
        assert_eq!(one.rotation.angle(), 0.0);
        assert!(planar_rigid_fit(&[]).is_none());
    }

    #[test]
    fn feed_forward_is_capped() {
        let cfg = ObjectMotionConfig {
            max_feed_forward_m_s: 0.05,
            ..Default::default()
        };
        let mut f = ObjectMotionFilter::new(cfg);
        for i in 0..60 {
            let t = i as f64 / 30.0;
            f.update(t, Vector2::new(0.2 * t, 0.0), 0.001);
        }
        assert!((f.feed_forward_m_s().norm() - 0.05).abs() < 1e-12);
    }
}
