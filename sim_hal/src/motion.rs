//! Planar object motion: static, or a smooth random trajectory in (x, y, yaw) inside the object
//! zone with a set peak speed.
//!
//! Each axis is a sum of three sinusoids with seeded frequencies and phases. It is smooth (every
//! derivative continuous, as an object pushed by hand or on a conveyor), analytic (no integration
//! drift, any time can be evaluated directly, so it is bit-identical however the sim steps) and
//! its amplitudes are scaled so that the peak planar speed over the trial horizon equals the
//! configured one.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Motion settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Peak planar speed of the object centre (m/s); 0 = static.
    pub max_speed_m_s: f64,
    /// Peak yaw rate (rad/s).
    pub max_yaw_rate_rad_s: f64,
    /// Centre of the object zone in the world frame (m).
    pub zone_centre_m: [f64; 2],
    /// Full side of the square object zone (m).
    pub zone_size_m: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            max_speed_m_s: 0.0,
            max_yaw_rate_rad_s: 0.0,
            zone_centre_m: [0.45, 0.0],
            zone_size_m: 0.30,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Wave {
    amp: f64,
    omega: f64,
    phase: f64,
}

/// A planar trajectory `(x, y, yaw)(t)`.
#[derive(Debug, Clone)]
pub struct PlanarMotion {
    start: [f64; 3],
    waves: [[Wave; 3]; 3],
}

/// Time over which the peak speed is normalised (longer than any trial).
const HORIZON_S: f64 = 30.0;

impl PlanarMotion {
    /// A trajectory starting at a seeded random pose in the zone, keeping a margin for the
    /// object's footprint radius `object_radius_m`.
    pub fn new(cfg: &MotionConfig, object_radius_m: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6d6f_7469_6f6e);
        let half = (cfg.zone_size_m * 0.5 - object_radius_m).max(0.0);
        let mut waves = [[Wave {
            amp: 0.0,
            omega: 1.0,
            phase: 0.0,
        }; 3]; 3];
        for axis in waves.iter_mut() {
            for w in axis.iter_mut() {
                w.omega = rng.gen_range(0.5..1.6);
                w.phase = rng.gen_range(0.0..std::f64::consts::TAU);
                w.amp = rng.gen_range(0.5..1.0);
            }
        }
        let mut m = Self {
            start: [0.0; 3],
            waves,
        };
        // Scale amplitudes so the peak speed / yaw rate over the horizon match the settings.
        let (peak_v, peak_w) = m.peak_rates();
        let kv = if peak_v > 0.0 {
            cfg.max_speed_m_s / peak_v
        } else {
            0.0
        };
        let kw = if peak_w > 0.0 {
            cfg.max_yaw_rate_rad_s / peak_w
        } else {
            0.0
        };
        for w in m.waves[..2].iter_mut().flatten() {
            w.amp *= kv;
        }
        for w in m.waves[2].iter_mut() {
            w.amp *= kw;
        }
        // The oscillation along an axis stays within ± the sum of its amplitudes; pick the mean
        // position where the whole path stays inside the zone (the centre when it is wider).
        for (a, centre) in cfg.zone_centre_m.iter().enumerate() {
            let reach: f64 = m.waves[a].iter().map(|w| w.amp).sum();
            let room = (half - reach).max(0.0);
            m.start[a] = centre + rng.gen_range(-room..=room);
        }
        m.start[2] = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
        m
    }

    /// Oscillating part along axis `a` at time `t`.
    fn offset(&self, a: usize, t: f64) -> f64 {
        self.waves[a]
            .iter()
            .map(|w| w.amp * (w.omega * t + w.phase).sin())
            .sum()
    }

    fn rate(&self, a: usize, t: f64) -> f64 {
        self.waves[a]
            .iter()
            .map(|w| w.amp * w.omega * (w.omega * t + w.phase).cos())
            .sum()
    }

    fn peak_rates(&self) -> (f64, f64) {
        let mut pv: f64 = 0.0;
        let mut pw: f64 = 0.0;
        for k in 0..=6000 {
            let t = HORIZON_S * k as f64 / 6000.0;
            pv = pv.max(self.rate(0, t).hypot(self.rate(1, t)));
            pw = pw.max(self.rate(2, t).abs());
        }
        (pv, pw)
    }

    /// `(x_m, y_m, yaw_rad)` at time `t_s`.
    pub fn pose(&self, t_s: f64) -> [f64; 3] {
        [
            self.start[0] + self.offset(0, t_s),
            self.start[1] + self.offset(1, t_s),
            self.start[2] + self.offset(2, t_s),
        ]
    }

    /// `(vx, vy, yaw rate)` at time `t_s`.
    pub fn velocity(&self, t_s: f64) -> [f64; 3] {
        [self.rate(0, t_s), self.rate(1, t_s), self.rate(2, t_s)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn static_motion_does_not_move() {
        let m = PlanarMotion::new(&MotionConfig::default(), 0.05, 1);
        assert_eq!(m.pose(0.0), m.pose(7.3));
    }

    #[test]
    fn peak_speed_matches_and_path_stays_in_zone() {
        let cfg = MotionConfig {
            max_speed_m_s: 0.05,
            max_yaw_rate_rad_s: 0.3,
            ..Default::default()
        };
        for seed in 0..10 {
            let m = PlanarMotion::new(&cfg, 0.05, seed);
            let mut peak: f64 = 0.0;
            for k in 0..3000 {
                let t = k as f64 * 0.01;
                let v = m.velocity(t);
                peak = peak.max(v[0].hypot(v[1]));
                let p = m.pose(t);
                assert!((p[0] - 0.45).abs() <= 0.10 + 1e-9, "x {p:?}");
                assert!(p[1].abs() <= 0.10 + 1e-9, "y {p:?}");
                // Velocity is the derivative of the pose.
                let h = 1e-5;
                let (a, b) = (m.pose(t - h), m.pose(t + h));
                assert!(((b[0] - a[0]) / (2.0 * h) - v[0]).abs() < 1e-6);
            }
            assert!((peak - 0.05).abs() < 1e-3, "peak {peak}");
        }
    }
}
