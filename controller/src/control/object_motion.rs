//! The object's planar motion, estimated for feed-forward (the paper, §V, on its main failure,
//! fast objects leaving the view: "This could be mitigated by incorporating an object velocity
//! estimator and feed-forward control"): a Kalman filter on the object's position in the base
//! frame's x–y plane — constant velocity, or constant acceleration for an object whose speed
//! keeps changing — fed by the tracked grasp during Approach and by the matched features during
//! Servo. Its velocity covariance decides how much of the estimate is fed forward
//! ([`ObjectMotionFilter::feed_forward_m_s`]). A second, one-axis filter does the same for the
//! object's turn about the vertical ([`YawRateFilter`]), measured from the features' planar
//! rigid fit during Servo: a pushed object turns as it goes, and the wrist must turn with it.

use super::kalman_axis::KalmanAxis;
use crate::geometry::camera::{back_project, camera_matrix};
use nalgebra::{Isometry2, Matrix3, Translation2, UnitComplex, Vector2};
use serde::{Deserialize, Serialize};

/// How the object's position is assumed to evolve between frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// Velocity constant but for white acceleration (`accel_sigma_m_s2`).
    ConstantVelocity,
    /// Acceleration constant but for white jerk (`jerk_sigma_m_s3`) over a frame, fading
    /// over `accel_decay_s` (Singer 1970): follows an object that speeds up, slows down and
    /// turns back without the constant-velocity model's lag, and extrapolated over a gap (a
    /// lost object) its velocity settles at `v + a τ` instead of growing without bound.
    ConstantAcceleration,
}

/// Noise model and gating of the filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObjectMotionConfig {
    pub model: MotionModel,
    /// Standard deviation of the object's acceleration, white (m/s²; constant velocity): how
    /// fast a pushed object changes speed. A 15 cm/s object on a 1 rad/s path accelerates by
    /// ~0.15 m/s².
    pub accel_sigma_m_s2: f64,
    /// Standard deviation of the object's jerk, white (m/s³; constant acceleration). The same
    /// object: ~0.15 m/s³.
    pub jerk_sigma_m_s3: f64,
    /// Time constant of the acceleration (s, constant acceleration): how long a push lasts.
    /// An object on a 1.5 rad/s path: ~0.5 s.
    pub accel_decay_s: f64,
    /// Prior standard deviation of each velocity component (m/s) before any measurement.
    pub initial_speed_sigma_m_s: f64,
    /// Prior standard deviation of each acceleration component (m/s², constant acceleration).
    pub initial_accel_sigma_m_s2: f64,
    /// Measurement noise of the tracked grasp's position (m, each axis).
    pub grasp_sigma_m: f64,
    /// Measurement noise of the position from the matched features (m, each axis), also taken
    /// as each feature point's in the turn ([`planar_turn_sigma_rad`]).
    pub features_sigma_m: f64,
    /// Innovations beyond this squared Mahalanobis distance are outliers (χ², 2 dof;
    /// 13.8 is the 99.9 % quantile) …
    pub gate_chi2: f64,
    /// … unless this many come in a row: then the object is where they say (a re-detected
    /// grasp), and the position is reset, the velocity kept.
    pub max_rejections_in_row: u32,
    /// A measurement this long (s) after the last one used starts the filter afresh: after a
    /// gap the prediction's covariance is all process noise, and the Kalman update reads the
    /// innovation — mostly the grasp point's own jump to another peak — as motion (on a static
    /// tuning mesh, 1.5 s unmeasured while a cut-off object was centred, one such update put the
    /// velocity at the 0.25 m/s cap, `random:18` seed 1001).
    pub restart_after_s: f64,
    /// Largest feed-forward speed (m/s).
    pub max_feed_forward_m_s: f64,
    /// Whether `switching` feeds the estimated turn rate forward to the wrist's yaw in Servo.
    pub feed_yaw_forward: bool,
    /// Standard deviation of the object's angular acceleration about the vertical, white
    /// (rad/s²). An object turning at 0.45 rad/s on a 1 rad/s path: ~0.45 rad/s².
    pub yaw_accel_sigma_rad_s2: f64,
    /// Prior standard deviation of the turn rate (rad/s) before any measurement.
    pub initial_yaw_rate_sigma_rad_s: f64,
    /// Largest turn rate fed forward (rad/s).
    pub max_yaw_feed_forward_rad_s: f64,
}

impl Default for ObjectMotionConfig {
    fn default() -> Self {
        Self {
            model: MotionModel::ConstantAcceleration,
            accel_sigma_m_s2: 0.3,
            jerk_sigma_m_s3: 0.5,
            accel_decay_s: 0.5,
            initial_speed_sigma_m_s: 0.1,
            initial_accel_sigma_m_s2: 0.2,
            grasp_sigma_m: 0.003,
            features_sigma_m: 0.0015,
            gate_chi2: 13.8,
            max_rejections_in_row: 3,
            restart_after_s: 0.5,
            max_feed_forward_m_s: 0.25,
            feed_yaw_forward: true,
            yaw_accel_sigma_rad_s2: 1.0,
            initial_yaw_rate_sigma_rad_s: 0.5,
            max_yaw_feed_forward_rad_s: 0.8,
        }
    }
}

impl ObjectMotionConfig {
    /// The first field that is out of range, with its name and what it must be.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        for (name, v) in [
            ("object_motion.accel_sigma_m_s2", self.accel_sigma_m_s2),
            ("object_motion.jerk_sigma_m_s3", self.jerk_sigma_m_s3),
            ("object_motion.accel_decay_s", self.accel_decay_s),
            (
                "object_motion.initial_speed_sigma_m_s",
                self.initial_speed_sigma_m_s,
            ),
            (
                "object_motion.initial_accel_sigma_m_s2",
                self.initial_accel_sigma_m_s2,
            ),
            ("object_motion.grasp_sigma_m", self.grasp_sigma_m),
            ("object_motion.features_sigma_m", self.features_sigma_m),
            ("object_motion.gate_chi2", self.gate_chi2),
            ("object_motion.restart_after_s", self.restart_after_s),
            (
                "object_motion.max_feed_forward_m_s",
                self.max_feed_forward_m_s,
            ),
            (
                "object_motion.yaw_accel_sigma_rad_s2",
                self.yaw_accel_sigma_rad_s2,
            ),
            (
                "object_motion.initial_yaw_rate_sigma_rad_s",
                self.initial_yaw_rate_sigma_rad_s,
            ),
            (
                "object_motion.max_yaw_feed_forward_rad_s",
                self.max_yaw_feed_forward_rad_s,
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

/// The gate on innovations shared by the filters: outliers are ignored unless they persist.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Gate {
    chi2: f64,
    max_in_row: u32,
    rejected_in_row: u32,
    /// The last rejected measurement (its first `A` entries), while rejections run in a row.
    last_rejected: [f64; 2],
}

impl Gate {
    fn new(cfg: &ObjectMotionConfig) -> Self {
        Self {
            chi2: cfg.gate_chi2,
            max_in_row: cfg.max_rejections_in_row.max(1),
            rejected_in_row: 0,
            last_rejected: [f64::NAN; 2],
        }
    }

    /// [`Gate::apply`] to the axes `predicted` and their measurements `z` (variance `r`).
    fn measured<const N: usize, const A: usize>(
        &mut self,
        predicted: [KalmanAxis<N>; A],
        z: [f64; A],
        r: f64,
    ) -> ([KalmanAxis<N>; A], MeasurementUse) {
        let nu = std::array::from_fn(|a| predicted[a].innovation(z[a], r).0);
        self.apply(predicted, nu, z, r)
    }

    /// Each predicted axis with its innovation `nu[a]` (variance `r`): fused when their summed
    /// squared Mahalanobis distance is inside the gate, else left as predicted, or — the
    /// `max_in_row`-th outlier in a row — moved to the measurement `z[a]`. After outliers, one
    /// nearer the last of them than the prediction counts as another (the object re-detected
    /// there), even inside the gate: the prediction's covariance grows while outliers are
    /// ignored, and fused, such a jump reads as motion (GG-CNN's first grasps on a static
    /// tuning mesh jumped 3.6 cm in 0.1 s and, fused, gave 0.31 m/s, `random:63` seed 1001).
    fn apply<const N: usize, const A: usize>(
        &mut self,
        predicted: [KalmanAxis<N>; A],
        nu: [f64; A],
        z: [f64; A],
        r: f64,
    ) -> ([KalmanAxis<N>; A], MeasurementUse) {
        let s: [f64; A] = std::array::from_fn(|a| predicted[a].p[(0, 0)] + r);
        let d2: f64 = (0..A).map(|a| nu[a] * nu[a] / s[a]).sum();
        let d2_rejected: f64 = (0..A)
            .map(|a| (z[a] - self.last_rejected[a]).powi(2) / s[a])
            .sum();
        // NaN (no rejection in a row) compares false.
        let persistent = self.rejected_in_row > 0 && d2_rejected < d2;
        if d2 > self.chi2 || persistent {
            self.last_rejected[..A].copy_from_slice(&z);
            self.rejected_in_row += 1;
            if self.rejected_in_row < self.max_in_row {
                return (predicted, MeasurementUse::Rejected);
            }
            self.rejected_in_row = 0;
            self.last_rejected = [f64::NAN; 2];
            let reset = std::array::from_fn(|a| predicted[a].reset_value(z[a], r));
            return (reset, MeasurementUse::Reset);
        }
        self.rejected_in_row = 0;
        self.last_rejected = [f64::NAN; 2];
        let fused = std::array::from_fn(|a| predicted[a].corrected(nu[a], s[a], r));
        (fused, MeasurementUse::Fused)
    }
}

/// The summed variance of the velocity over the axes `a` (m²/s²).
fn velocity_variance<const N: usize, const A: usize>(a: &[KalmanAxis<N>; A]) -> f64 {
    a.iter().map(|axis| axis.p[(1, 1)]).sum()
}

/// The two planar axes under one motion model.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PlanarAxes {
    Velocity([KalmanAxis<2>; 2]),
    Acceleration([KalmanAxis<3>; 2]),
}

/// The object's planar position, velocity (and, constant-acceleration, acceleration) in the
/// base frame at time `t_s`, with covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectMotionFilter {
    cfg: ObjectMotionConfig,
    state: Option<(f64, PlanarAxes)>,
    gate: Gate,
    /// When the last measurement was used (fused, started or reset to).
    used_s: f64,
}

impl ObjectMotionFilter {
    pub fn new(cfg: ObjectMotionConfig) -> Self {
        Self {
            cfg,
            state: None,
            gate: Gate::new(&cfg),
            used_s: f64::NEG_INFINITY,
        }
    }

    /// Whether any measurement has come in.
    pub fn started(&self) -> bool {
        self.state.is_some()
    }

    /// Fuse a measured position `base_p_m` (x, y) taken at `t_s` with noise `sigma_m` (each
    /// axis); the filter is first predicted to `t_s` (a measurement older than the state only
    /// updates it, without going back in time). More than `restart_after_s` after the last
    /// measurement used, it starts afresh from this one.
    pub fn update(&mut self, t_s: f64, base_p_m: Vector2<f64>, sigma_m: f64) -> MeasurementUse {
        if !(t_s.is_finite() && base_p_m.iter().all(|c| c.is_finite())) {
            return MeasurementUse::Rejected;
        }
        if t_s - self.used_s > self.cfg.restart_after_s {
            self.state = None;
            self.gate = Gate::new(&self.cfg);
        }
        let used = self.measured(t_s, base_p_m, sigma_m);
        if used != MeasurementUse::Rejected {
            self.used_s = self.used_s.max(t_s);
        }
        used
    }

    /// [`ObjectMotionFilter::update`] on the state as it stands.
    fn measured(&mut self, t_s: f64, base_p_m: Vector2<f64>, sigma_m: f64) -> MeasurementUse {
        let r = sigma_m * sigma_m;
        let z = [base_p_m.x, base_p_m.y];
        let c = &self.cfg;
        let Some((t0, axes)) = self.state else {
            let v2 = c.initial_speed_sigma_m_s.powi(2);
            let a2 = c.initial_accel_sigma_m_s2.powi(2);
            let axes = match c.model {
                MotionModel::ConstantVelocity => {
                    PlanarAxes::Velocity(z.map(|z| KalmanAxis::start(z, r, &[v2])))
                }
                MotionModel::ConstantAcceleration => {
                    PlanarAxes::Acceleration(z.map(|z| KalmanAxis::start(z, r, &[v2, a2])))
                }
            };
            self.state = Some((t_s, axes));
            return MeasurementUse::Started;
        };
        let (axes, used) = match predicted(c, &axes, (t_s - t0).max(0.0)) {
            PlanarAxes::Velocity(predicted) => {
                let (axes, used) = self.gate.measured(predicted, z, r);
                (PlanarAxes::Velocity(axes), used)
            }
            PlanarAxes::Acceleration(predicted) => {
                let (axes, used) = self.gate.measured(predicted, z, r);
                (PlanarAxes::Acceleration(axes), used)
            }
        };
        // A rejected measurement keeps the prediction's time base: the next predicts from here.
        self.state = Some((t_s.max(t0), axes));
        used
    }

    /// Derivative `k` of the position (x, y) at `t_s` (extrapolated by the model).
    fn derivative_at(&self, k: usize, t_s: f64) -> Option<Vector2<f64>> {
        self.state.map(|(t0, axes)| {
            let dt = (t_s - t0).max(0.0);
            match axes {
                PlanarAxes::Velocity(a) => {
                    Vector2::new(a[0].derivative_at(k, dt), a[1].derivative_at(k, dt))
                }
                PlanarAxes::Acceleration(a) => {
                    let f = singer_transition(dt, self.cfg.accel_decay_s);
                    Vector2::new((f * a[0].x)[k], (f * a[1].x)[k])
                }
            }
        })
    }

    /// Estimated position (x, y) at `t_s` (extrapolated by the model).
    pub fn position_at(&self, t_s: f64) -> Option<Vector2<f64>> {
        self.derivative_at(0, t_s)
    }

    /// Estimated velocity (x, y) at the last measurement and the trace of its covariance
    /// (m²/s²).
    pub fn velocity(&self) -> Option<(Vector2<f64>, f64)> {
        let (t0, axes) = self.state?;
        let trace = match axes {
            PlanarAxes::Velocity(a) => velocity_variance(&a),
            PlanarAxes::Acceleration(a) => velocity_variance(&a),
        };
        Some((self.derivative_at(1, t0)?, trace))
    }

    /// The velocity to feed forward at `t_s` (when the command takes effect): the estimate
    /// predicted to `t_s`, `v̂` with covariance `Σ_v`, shrunk by its uncertainty,
    /// `v̂ · |v̂|² / (|v̂|² + tr Σ_v)` (the gain that minimises the expected squared error of
    /// `k v̂` as an estimate of `v`, with `k` from the estimate itself), capped at
    /// `max_feed_forward_m_s`. A fresh filter (large Σ_v) or a static object (small `v̂`) feeds
    /// nearly nothing forward; a well-tracked moving object is fed forward in full; an estimate
    /// not measured for a while fades as its predicted covariance grows (an object hidden for
    /// seconds is not chased at the speed it had).
    pub fn feed_forward_m_s(&self, t_s: f64) -> Vector2<f64> {
        let Some((t0, axes)) = self.state else {
            return Vector2::zeros();
        };
        let (v, trace) = match predicted(&self.cfg, &axes, (t_s - t0).max(0.0)) {
            PlanarAxes::Velocity(a) => (Vector2::new(a[0].x[1], a[1].x[1]), velocity_variance(&a)),
            PlanarAxes::Acceleration(a) => {
                (Vector2::new(a[0].x[1], a[1].x[1]), velocity_variance(&a))
            }
        };
        let ff = v * confidence(v.norm_squared(), trace);
        let cap = self.cfg.max_feed_forward_m_s;
        if ff.norm() > cap {
            ff * (cap / ff.norm())
        } else {
            ff
        }
    }
}

/// The axes `axes` predicted `dt_s` on by their motion model (with its process noise).
fn predicted(cfg: &ObjectMotionConfig, axes: &PlanarAxes, dt_s: f64) -> PlanarAxes {
    match axes {
        PlanarAxes::Velocity(a) => {
            PlanarAxes::Velocity(a.map(|a| a.predicted(dt_s, cfg.accel_sigma_m_s2)))
        }
        PlanarAxes::Acceleration(a) => {
            let f = singer_transition(dt_s, cfg.accel_decay_s);
            PlanarAxes::Acceleration(a.map(|a| a.propagated(&f, dt_s, cfg.jerk_sigma_m_s3)))
        }
    }
}

/// Singer's transition of (position, velocity, acceleration) over `dt_s` for an acceleration
/// that fades with time constant `tau_s`: `a e^{−dt/τ}`, the velocity gaining `a τ (1 − e^{−dt/τ})`
/// and the position `a τ² (e^{−dt/τ} − 1 + dt/τ)`. To first order in `dt/τ` it is the constant-
/// acceleration transition.
fn singer_transition(dt_s: f64, tau_s: f64) -> Matrix3<f64> {
    let r = dt_s / tau_s;
    // `τ² (e^{−r} − 1 + r)` cancels for small `r`: its series `dt²/2 (1 − r/3 + r²/12)` there.
    let position = if r < 1e-3 {
        dt_s * dt_s / 2.0 * (1.0 - r / 3.0 + r * r / 12.0)
    } else {
        tau_s * tau_s * ((-r).exp_m1() + r)
    };
    Matrix3::new(
        1.0,
        dt_s,
        position,
        0.0,
        1.0,
        -tau_s * (-r).exp_m1(),
        0.0,
        0.0,
        (-r).exp(),
    )
}

/// `|x̂|² / (|x̂|² + tr Σ)`: how much of an estimate `x̂` with covariance trace `tr Σ` to feed
/// forward (0 for a zero estimate).
fn confidence(estimate_sq: f64, trace: f64) -> f64 {
    if estimate_sq > 0.0 {
        estimate_sq / (estimate_sq + trace)
    } else {
        0.0
    }
}

/// The object's turn about the vertical, `x = (θ, ω)` (rad, rad/s) at `t_s`, with covariance: a
/// constant-rate Kalman filter ([`KalmanAxis`]). `θ` is measured against any fixed reference
/// (the caller keeps it across re-acquisitions); innovations are wrapped to (−π, π].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YawRateFilter {
    cfg: ObjectMotionConfig,
    state: Option<(f64, KalmanAxis<2>)>,
    gate: Gate,
}

impl YawRateFilter {
    pub fn new(cfg: ObjectMotionConfig) -> Self {
        Self {
            cfg,
            state: None,
            gate: Gate::new(&cfg),
        }
    }

    /// Fuse a measured turn `yaw_rad` with standard deviation `sigma_rad` taken at `t_s`,
    /// gated as the position is (a reset keeps the rate).
    pub fn update(&mut self, t_s: f64, yaw_rad: f64, sigma_rad: f64) -> MeasurementUse {
        if !(t_s.is_finite() && yaw_rad.is_finite() && sigma_rad.is_finite() && sigma_rad > 0.0) {
            return MeasurementUse::Rejected;
        }
        let r = sigma_rad * sigma_rad;
        let Some((t0, axis)) = self.state else {
            let w2 = self.cfg.initial_yaw_rate_sigma_rad_s.powi(2);
            self.state = Some((t_s, KalmanAxis::start(yaw_rad, r, &[w2])));
            return MeasurementUse::Started;
        };
        let predicted = axis.predicted((t_s - t0).max(0.0), self.cfg.yaw_accel_sigma_rad_s2);
        let nu = wrap_angle(predicted.innovation(yaw_rad, r).0);
        let ([axis], used) = self.gate.apply([predicted], [nu], [yaw_rad], r);
        self.state = Some((t_s.max(t0), axis));
        used
    }

    /// Estimated turn at `t_s` (extrapolated at the estimated rate).
    pub fn yaw_at(&self, t_s: f64) -> Option<f64> {
        self.state
            .map(|(t0, a)| a.derivative_at(0, (t_s - t0).max(0.0)))
    }

    /// Estimated turn rate and its variance.
    pub fn rate(&self) -> Option<(f64, f64)> {
        self.state.map(|(_, a)| (a.x[1], a.p[(1, 1)]))
    }

    /// The turn rate to feed forward: shrunk by its variance as
    /// [`ObjectMotionFilter::feed_forward_m_s`], capped at `max_yaw_feed_forward_rad_s`.
    pub fn feed_forward_rad_s(&self) -> f64 {
        let Some((w, var)) = self.rate() else {
            return 0.0;
        };
        let cap = self.cfg.max_yaw_feed_forward_rad_s;
        (w * confidence(w * w, var)).clamp(-cap, cap)
    }
}

/// `a` wrapped to (−π, π].
fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// Standard deviation of [`planar_rigid_fit`]'s turn when every point of both sets has noise
/// `point_sigma_m` per axis: to first order `σ_θ² = 2 σ² / Σ |p̃ᵢ|²`, the `p̃ᵢ` the first points
/// centred on their mean — a few features close together measure the turn poorly. Infinite
/// without spread.
pub fn planar_turn_sigma_rad(pairs: &[(Vector2<f64>, Vector2<f64>)], point_sigma_m: f64) -> f64 {
    let n = pairs.len() as f64;
    let mean = pairs.iter().map(|(p, _)| p).sum::<Vector2<f64>>() / n.max(1.0);
    let spread: f64 = pairs.iter().map(|(p, _)| (p - mean).norm_squared()).sum();
    if spread > 0.0 {
        (2.0 * point_sigma_m * point_sigma_m / spread).sqrt()
    } else {
        f64::INFINITY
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
            model: MotionModel::ConstantVelocity,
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
            first_ff.get_or_insert(f.feed_forward_m_s(t).norm());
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
        let ff = f.feed_forward_m_s(t);
        assert!(ff.norm() > 0.8 * v.norm(), "{ff} of {v}");
        assert!(still.feed_forward_m_s(t).norm() < 0.01);
    }

    /// The constant-acceleration model without process noise and from a diffuse prior is
    /// least squares on a parabola: its velocity at the last time is the fitted parabola's slope
    /// there (normal equations solved independently).
    #[test]
    fn constant_acceleration_without_process_noise_is_the_least_squares_parabola() {
        let cfg = ObjectMotionConfig {
            model: MotionModel::ConstantAcceleration,
            jerk_sigma_m_s3: 1e-12,
            accel_decay_s: 1e12,
            initial_speed_sigma_m_s: 1e4,
            initial_accel_sigma_m_s2: 1e4,
            gate_chi2: 1e12,
            ..Default::default()
        };
        let mut f = ObjectMotionFilter::new(cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let samples: Vec<(f64, f64)> = (0..30)
            .map(|i| {
                let t = i as f64 / 30.0;
                (
                    t,
                    0.4 + 0.07 * t - 0.3 * t * t + rng.gen_range(-0.002..0.002),
                )
            })
            .collect();
        for (t, x) in &samples {
            f.update(*t, Vector2::new(*x, 0.0), 0.001);
        }
        let mut ata = nalgebra::Matrix3::zeros();
        let mut atb = nalgebra::Vector3::zeros();
        for (t, x) in &samples {
            let row = nalgebra::Vector3::new(1.0, *t, t * t);
            ata += row * row.transpose();
            atb += row * *x;
        }
        let c = ata.lu().solve(&atb).unwrap();
        let t_last = samples[29].0;
        let slope = c[1] + 2.0 * c[2] * t_last;
        let (v, _) = f.velocity().unwrap();
        assert!((v.x - slope).abs() < 1e-5, "{} vs {slope}", v.x);
        let p = f.position_at(t_last).unwrap();
        assert!((p.x - (c[0] + c[1] * t_last + c[2] * t_last * t_last)).abs() < 1e-6);
        // Fed forward for a command 0.1 s later: the slope there.
        let later = f.derivative_at(1, t_last + 0.1).unwrap();
        assert!((later.x - (slope + 2.0 * c[2] * 0.1)).abs() < 1e-5);
    }

    /// Singer's transition is the constant-acceleration one for a lasting acceleration (to
    /// first order in `dt/τ` for a frame), and over a long gap the velocity settles at `v + a τ`
    /// while the position grows linearly, not quadratically.
    #[test]
    fn singer_transition_is_constant_acceleration_over_a_frame_and_bounded_over_a_gap() {
        let ca = |dt: f64| Matrix3::new(1.0, dt, dt * dt / 2.0, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
        assert!((singer_transition(0.033, 1e9) - ca(0.033)).norm() < 1e-9);
        let (singer, constant) = (singer_transition(0.033, 0.5), ca(0.033));
        for (s, c) in singer.iter().zip(constant.iter()) {
            assert!(
                (s - c).abs() <= 0.033 / 0.5 * c.abs(),
                "{singer} vs {constant}"
            );
        }
        // Either side of the series' switch: continuous.
        let (below, above) = (
            singer_transition(0.4999e-3, 0.5),
            singer_transition(0.5001e-3, 0.5),
        );
        assert!((below - above).norm() < 1e-6);
        let x = nalgebra::Vector3::new(0.0, 0.1, 0.3);
        let later = singer_transition(10.0, 0.5) * x;
        assert!((later[1] - (0.1 + 0.3 * 0.5)).abs() < 1e-6, "{later}");
        assert!((later[0] - (0.1 * 10.0 + 0.3 * 0.25 * (10.0 / 0.5 - 1.0))).abs() < 1e-6);
    }

    /// An object going back and forth at up to 15 cm/s (1.5 rad/s, the d415 world's fastest
    /// path) seen with 1.5 mm noise: the constant-acceleration model's velocity error (RMS over
    /// 1–4 s) is well under the constant-velocity model's, which lags every change of speed.
    #[test]
    fn constant_acceleration_lags_a_turning_back_object_less() {
        let rms_velocity_error = |model| {
            let mut f = ObjectMotionFilter::new(ObjectMotionConfig {
                model,
                ..Default::default()
            });
            let mut rng = ChaCha8Rng::seed_from_u64(23);
            let mut sq = Vec::new();
            for i in 0..=120 {
                let t = i as f64 / 30.0;
                let noise = Vector2::new(rng.gen_range(-0.0026..0.0026), 0.0);
                f.update(t, Vector2::new(0.1 * (1.5 * t).sin(), 0.0) + noise, 0.0015);
                if t >= 1.0 {
                    sq.push((f.velocity().unwrap().0.x - 0.15 * (1.5 * t).cos()).powi(2));
                }
            }
            (sq.iter().sum::<f64>() / sq.len() as f64).sqrt()
        };
        let cv = rms_velocity_error(MotionModel::ConstantVelocity);
        let ca = rms_velocity_error(MotionModel::ConstantAcceleration);
        assert!(ca < 0.8 * cv, "{ca} vs {cv} m/s");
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
        let predicted = f.derivative_at(1, 1.0).unwrap();
        // One mismatched grasp 5 cm off: ignored, the velocity only predicted on.
        assert_eq!(
            f.update(1.0, Vector2::new(0.1, 0.05), 0.003),
            MeasurementUse::Rejected
        );
        assert!((f.velocity().unwrap().0 - predicted).norm() < 1e-12);
        // Three in a row: the object is there now.
        f.update(1.033, Vector2::new(0.1, 0.05), 0.003);
        assert_eq!(
            f.update(1.067, Vector2::new(0.1, 0.05), 0.003),
            MeasurementUse::Reset
        );
        let p = f.position_at(1.067).unwrap();
        assert!((p - Vector2::new(0.1, 0.05)).norm() < 1e-12);
        // A fresh filter, its first grasp 36 mm from the next ones (the synthesiser's first
        // view): those are outliers, and the third — inside the gate by then, the prediction's
        // covariance grown — is nearer them than the prediction: the position is reset there,
        // no velocity read into the jump.
        let mut g = ObjectMotionFilter::new(ObjectMotionConfig::default());
        g.update(0.0, Vector2::new(0.408, 0.074), 0.003);
        for t in [0.033, 0.067] {
            assert_eq!(
                g.update(t, Vector2::new(0.4445, 0.073), 0.003),
                MeasurementUse::Rejected
            );
        }
        assert_eq!(
            g.update(0.1, Vector2::new(0.4445, 0.073), 0.003),
            MeasurementUse::Reset
        );
        assert_eq!(g.velocity().unwrap().0, Vector2::zeros());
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

    /// The turn filter without process noise is the least-squares line through the turns, here
    /// across the ±π seam (measured wrapped, the truth 3.0 + 0.5 t rad).
    #[test]
    fn without_process_noise_the_turn_is_the_least_squares_line_across_the_seam() {
        let cfg = ObjectMotionConfig {
            yaw_accel_sigma_rad_s2: 1e-12,
            initial_yaw_rate_sigma_rad_s: 1e4,
            gate_chi2: 1e12,
            ..Default::default()
        };
        let mut f = YawRateFilter::new(cfg);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (ts, ys): (Vec<f64>, Vec<f64>) = (0..30)
            .map(|i| {
                let t = i as f64 / 30.0;
                (t, 3.0 + 0.5 * t + rng.gen_range(-0.02..0.02))
            })
            .unzip();
        for (t, y) in ts.iter().zip(&ys) {
            f.update(*t, wrap_angle(*y), 0.01);
        }
        let n = ts.len() as f64;
        let (mt, my) = (ts.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
        let sxy: f64 = ts.iter().zip(&ys).map(|(t, y)| (t - mt) * (y - my)).sum();
        let sxx: f64 = ts.iter().map(|t| (t - mt).powi(2)).sum();
        let slope = sxy / sxx;
        let (w, _) = f.rate().unwrap();
        assert!((w - slope).abs() < 1e-6, "{w} vs {slope}");
        let last = my + slope * (ts[29] - mt);
        let at = f.yaw_at(ts[29]).unwrap();
        assert!(wrap_angle(at - last).abs() < 1e-7, "{at} vs {last}");
    }

    /// An object turning as `0.45 sin t` (the d415 world's peak at 15 cm/s) measured with
    /// 0.01 rad noise at 30 Hz: after 1 s the rate is within 0.08 rad/s (the constant-rate
    /// model lags a turn that slows at 0.38 rad/s²) and mostly fed forward; a still object gets almost none, and
    /// the feed-forward is capped.
    #[test]
    fn tracks_a_turning_object_and_feeds_its_rate_forward_with_confidence() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let cfg = ObjectMotionConfig::default();
        let (mut f, mut still) = (YawRateFilter::new(cfg), YawRateFilter::new(cfg));
        for i in 0..=30 {
            let t = i as f64 / 30.0;
            let noise = rng.gen_range(-0.017..0.017);
            f.update(t, 0.45 * t.sin() + noise, 0.01);
            still.update(t, 0.2 + noise, 0.01);
        }
        let truth = 0.45 * 1.0_f64.cos();
        let (w, _) = f.rate().unwrap();
        assert!((w - truth).abs() < 0.08, "{w} vs {truth}");
        assert!(
            f.feed_forward_rad_s() > 0.8 * w,
            "{} of {w}",
            f.feed_forward_rad_s()
        );
        assert!(still.feed_forward_rad_s().abs() < 0.02);
        let capped = YawRateFilter {
            cfg: ObjectMotionConfig {
                max_yaw_feed_forward_rad_s: 0.01,
                ..cfg
            },
            ..f
        };
        assert_eq!(capped.feed_forward_rad_s(), 0.01);
        assert_eq!(
            f.update(2.0, f64::NAN, 0.01),
            MeasurementUse::Rejected,
            "non-finite input never enters"
        );
    }

    /// The turn's first-order standard deviation against the spread of the fit's turns over
    /// many noisy draws of the same points.
    #[test]
    fn the_turn_sigma_matches_the_fits_scatter() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let points: Vec<Vector2<f64>> = (0..20)
            .map(|_| Vector2::new(rng.gen_range(0.42..0.48), rng.gen_range(-0.02..0.02)))
            .collect();
        let sigma = 0.001;
        let truth = Isometry2::new(Vector2::new(0.01, 0.0), 0.2);
        let mut gauss = || {
            // Box–Muller: a normal deviate from two uniform ones.
            let (u, v): (f64, f64) = (rng.gen_range(1e-12..1.0), rng.gen_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let turns: Vec<f64> = (0..4000)
            .map(|_| {
                let pairs: Vec<_> = points
                    .iter()
                    .map(|p| {
                        let a = p + Vector2::new(gauss(), gauss()) * sigma;
                        let b = (truth * nalgebra::Point2::from(*p)).coords
                            + Vector2::new(gauss(), gauss()) * sigma;
                        (a, b)
                    })
                    .collect();
                planar_rigid_fit(&pairs).unwrap().rotation.angle()
            })
            .collect();
        let mean = turns.iter().sum::<f64>() / turns.len() as f64;
        let scatter =
            (turns.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / turns.len() as f64).sqrt();
        let pairs: Vec<_> = points.iter().map(|p| (*p, *p)).collect();
        let predicted = planar_turn_sigma_rad(&pairs, sigma);
        assert!(
            (scatter / predicted - 1.0).abs() < 0.08,
            "{scatter} vs {predicted}"
        );
        assert_eq!(planar_turn_sigma_rad(&pairs[..1], sigma), f64::INFINITY);
    }

    /// Unmeasured, the estimate's predicted covariance grows and its feed-forward fades: a
    /// frame after the last measurement nearly all of it, seconds after nearly nothing (an
    /// object lost from view is not chased at its old speed).
    #[test]
    fn feed_forward_fades_without_measurements() {
        for model in [
            MotionModel::ConstantVelocity,
            MotionModel::ConstantAcceleration,
        ] {
            let cfg = ObjectMotionConfig {
                model,
                ..Default::default()
            };
            let mut f = ObjectMotionFilter::new(cfg);
            for i in 0..=45 {
                let t = i as f64 / 30.0;
                f.update(t, Vector2::new(0.1 * t, 0.0), 0.001);
            }
            let soon = f.feed_forward_m_s(1.5 + 1.0 / 30.0).x;
            let late = f.feed_forward_m_s(1.5 + 3.0).x;
            assert!(soon > 0.09, "{model:?}: {soon}");
            assert!(late.abs() < 0.01, "{model:?}: {late}");
        }
    }

    /// A static grasp point seen for a second, unmeasured for 1.5 s, then seen 5 cm away (the
    /// synthesiser's peak on another part of the object): the filter starts afresh there and
    /// feeds nothing forward, where the update over the gap read the jump as a fast motion.
    /// A moving object unmeasured for less than the restart time keeps its velocity.
    #[test]
    fn a_measurement_after_a_long_gap_starts_the_filter_afresh() {
        let jump = |restart_after_s: f64| {
            let mut f = ObjectMotionFilter::new(ObjectMotionConfig {
                restart_after_s,
                ..Default::default()
            });
            for i in 0..=30 {
                f.update(i as f64 / 30.0, Vector2::zeros(), 0.003);
            }
            let used = f.update(2.5, Vector2::new(0.05, 0.0), 0.003);
            (
                used,
                f.feed_forward_m_s(2.5 + 1.0 / 30.0),
                f.position_at(2.5).unwrap(),
            )
        };
        let (used, ff, p) = jump(0.5);
        assert_eq!(used, MeasurementUse::Started);
        assert_eq!(ff, Vector2::zeros());
        assert_eq!(p, Vector2::new(0.05, 0.0));
        let (used, ff, _) = jump(f64::INFINITY);
        assert_eq!(used, MeasurementUse::Fused);
        assert!(ff.x > 0.02, "{ff}");

        let mut f = ObjectMotionFilter::new(ObjectMotionConfig::default());
        for i in 0..=45 {
            let t = i as f64 / 30.0;
            f.update(t, Vector2::new(0.1 * t, 0.0), 0.001);
        }
        assert_eq!(
            f.update(1.8, Vector2::new(0.18, 0.0), 0.001),
            MeasurementUse::Fused
        );
        assert!(f.feed_forward_m_s(1.8).x > 0.09);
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
        assert!((f.feed_forward_m_s(2.0).norm() - 0.05).abs() < 1e-12);
    }
}
