//! Spatial velocity. The frame it is expressed in is part of the variable name, never the type.

use nalgebra::{Isometry3, Vector3, Vector6};

/// A twist: linear velocity of the frame origin and angular velocity, in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    pub linear_m_s: Vector3<f64>,
    pub angular_rad_s: Vector3<f64>,
}

impl Twist {
    pub const ZERO: Twist = Twist {
        linear_m_s: Vector3::new(0.0, 0.0, 0.0),
        angular_rad_s: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn new(linear_m_s: Vector3<f64>, angular_rad_s: Vector3<f64>) -> Self {
        Self {
            linear_m_s,
            angular_rad_s,
        }
    }

    /// `(v, ω)` stacked, the ordering of the paper's ν.
    pub fn from_vector(nu: &Vector6<f64>) -> Self {
        Self::new(nu.fixed_rows::<3>(0).into(), nu.fixed_rows::<3>(3).into())
    }

    pub fn to_vector(&self) -> Vector6<f64> {
        let mut nu = Vector6::zeros();
        nu.fixed_rows_mut::<3>(0).copy_from(&self.linear_m_s);
        nu.fixed_rows_mut::<3>(3).copy_from(&self.angular_rad_s);
        nu
    }

    /// The same twist scaled as a whole (direction kept) so that neither its linear nor its
    /// angular speed exceeds the caps.
    pub fn capped(&self, max_linear_m_s: f64, max_angular_rad_s: f64) -> Self {
        let k = (max_linear_m_s / self.linear_m_s.norm().max(1e-12))
            .min(max_angular_rad_s / self.angular_rad_s.norm().max(1e-12))
            .min(1.0);
        Self::new(self.linear_m_s * k, self.angular_rad_s * k)
    }

    pub fn is_finite(&self) -> bool {
        self.linear_m_s
            .iter()
            .chain(self.angular_rad_s.iter())
            .all(|x| x.is_finite())
    }

    /// Re-express the rotation of the components into another frame without moving the reference
    /// point: for `a_R_b`, a twist in `b` becomes the same motion's components in `a`.
    pub fn rotated(&self, a_T_b: &Isometry3<f64>) -> Self {
        let r = a_T_b.rotation;
        Self::new(r * self.linear_m_s, r * self.angular_rad_s)
    }

    /// Twist of a frame `b` rigidly attached to frame `a`, both expressed in base: given the base
    /// twist of `a`'s origin, the base twist of a point offset by `base_offset_m` (from `a` to `b`).
    pub fn shifted_origin(&self, base_offset_m: &Vector3<f64>) -> Self {
        Self::new(
            self.linear_m_s + self.angular_rad_s.cross(base_offset_m),
            self.angular_rad_s,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capped_scales_both_parts_by_the_tighter_cap() {
        let t = Twist::new(Vector3::new(0.3, 0.4, 0.0), Vector3::new(0.0, 0.0, 0.2));
        let c = t.capped(0.25, 1.0);
        assert!((c.linear_m_s.norm() - 0.25).abs() < 1e-12);
        assert!((c.angular_rad_s.z - 0.1).abs() < 1e-12);
        assert_eq!(t.capped(1.0, 1.0), t);
    }
}
