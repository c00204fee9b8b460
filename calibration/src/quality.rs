//! Is the pose set good enough? AX = XB fixes the mount's rotation only if the relative arm
//! rotations turn about at least two non-parallel axes, and the translation along an axis the
//! arm never turned about is unobservable (Tsai & Lenz; Shiu & Ahmad). Small rotations amplify
//! noise, so the literature and easy_handeye/ViSP users advise large rotations about all axes.

use nalgebra::{Isometry3, Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Thresholds of the conditioning check.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditioningLimits {
    /// Below this spread about the second principal axis the rotations are essentially about
    /// one axis: poorly conditioned.
    pub min_second_axis_deg: f64,
    /// Below this about the third axis: a warning (solvable, but weaker than it could be).
    pub min_third_axis_deg: f64,
    /// The largest rotation between any two poses must reach this: poorly conditioned if not.
    pub min_largest_relative_deg: f64,
}

impl Default for ConditioningLimits {
    fn default() -> Self {
        Self {
            min_second_axis_deg: 5.0,
            min_third_axis_deg: 2.0,
            min_largest_relative_deg: 15.0,
        }
    }
}

/// How the end-effector rotations of a pose set spread.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationSpread {
    /// RMS over all pose pairs of the relative rotation vector's component along each principal
    /// axis, largest first (deg). Rotations all about one axis give (θ, 0, 0).
    pub principal_deg: [f64; 3],
    /// Largest rotation between any two poses (deg).
    pub largest_relative_deg: f64,
    pub poorly_conditioned: bool,
    /// What is wrong and what to do, for the report.
    pub warnings: Vec<String>,
}

/// Principal spread of the relative rotations `ee_i_R_ee_j = base_R_ee_iᵀ · base_R_ee_j` over all
/// pairs: eigenvalues of the mean outer product of their rotation vectors (in the ee frame, where
/// AX = XB's rotation axes live).
pub fn rotation_spread(
    base_T_ee: &[Isometry3<f64>],
    limits: &ConditioningLimits,
) -> RotationSpread {
    let mut scatter = Matrix3::zeros();
    let mut pairs = 0usize;
    let mut largest = 0.0f64;
    for (i, a) in base_T_ee.iter().enumerate() {
        for b in &base_T_ee[i + 1..] {
            let w: Vector3<f64> = (a.rotation.inverse() * b.rotation).scaled_axis();
            scatter += w * w.transpose();
            largest = largest.max(w.norm());
            pairs += 1;
        }
    }
    let mut principal_deg = [0.0; 3];
    if pairs > 0 {
        let eig = (scatter / pairs as f64).symmetric_eigen();
        let mut ev: Vec<f64> = eig.eigenvalues.iter().map(|l| l.max(0.0)).collect();
        ev.sort_by(|x, y| y.total_cmp(x));
        for (p, l) in principal_deg.iter_mut().zip(ev) {
            *p = l.sqrt().to_degrees();
        }
    }
    let largest_relative_deg = largest.to_degrees();
    let mut warnings = Vec::new();
    let mut poorly = false;
    if base_T_ee.len() < 3 {
        poorly = true;
        warnings.push(format!(
            "only {} poses: hand-eye calibration needs at least 3, and 10–20 give a robust answer",
            base_T_ee.len()
        ));
    }
    if principal_deg[1] < limits.min_second_axis_deg {
        poorly = true;
        warnings.push(format!(
            "poorly conditioned: the rotations between poses are essentially about one axis \
             (spread {:.1}°, {:.1}°, {:.1}° about the principal axes; needs ≥ {:.0}° about a \
             second); the mount's rotation about that axis and its offset along it are not \
             determined — add poses tilted about other axes",
            principal_deg[0], principal_deg[1], principal_deg[2], limits.min_second_axis_deg
        ));
    } else if principal_deg[2] < limits.min_third_axis_deg {
        warnings.push(format!(
            "rotations span only two axes (spread {:.1}°, {:.1}°, {:.1}°): add poses rotated about \
             the third for a more robust answer",
            principal_deg[0], principal_deg[1], principal_deg[2]
        ));
    }
    if largest_relative_deg < limits.min_largest_relative_deg {
        poorly = true;
        warnings.push(format!(
            "poorly conditioned: the largest rotation between poses is {largest_relative_deg:.1}° \
             (needs ≥ {:.0}°): small rotations amplify measurement noise — vary the poses more",
            limits.min_largest_relative_deg
        ));
    }
    RotationSpread {
        principal_deg,
        largest_relative_deg,
        poorly_conditioned: poorly,
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn about(axis: Vector3<f64>, deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.4, 0.0, 0.4),
            UnitQuaternion::from_scaled_axis(axis.normalize() * deg.to_radians()),
        )
    }

    /// Rotations about one axis: the relative rotation vectors are (a_j − a_i) along it, so the
    /// first spread is their RMS and the others vanish.
    #[test]
    fn rotations_about_one_axis_are_flagged() {
        let angles = [-40.0, -15.0, 0.0, 20.0, 45.0];
        let poses: Vec<_> = angles.iter().map(|a| about(Vector3::x(), *a)).collect();
        let s = rotation_spread(&poses, &ConditioningLimits::default());
        let mut sq = 0.0;
        let mut n = 0.0;
        for (i, a) in angles.iter().enumerate() {
            for b in &angles[i + 1..] {
                sq += (b - a) * (b - a);
                n += 1.0;
            }
        }
        assert!((s.principal_deg[0] - (sq / n).sqrt()).abs() < 1e-9, "{s:?}");
        assert!(s.principal_deg[1] < 1e-6 && s.principal_deg[2] < 1e-6);
        assert!((s.largest_relative_deg - 85.0).abs() < 1e-9);
        assert!(s.poorly_conditioned);
        assert!(s.warnings[0].contains("one axis"), "{:?}", s.warnings);
    }

    #[test]
    fn rotations_about_three_axes_pass_and_small_ones_are_flagged() {
        let base = about(Vector3::x(), 180.0);
        let poses: Vec<_> = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.5, 0.0, 0.0),
            Vector3::new(0.0, 0.5, 0.0),
            Vector3::new(0.0, 0.0, 0.8),
            Vector3::new(-0.4, 0.3, -0.5),
        ]
        .iter()
        .map(|w| base * Isometry3::rotation(*w))
        .collect();
        let s = rotation_spread(&poses, &ConditioningLimits::default());
        assert!(!s.poorly_conditioned && s.warnings.is_empty(), "{s:?}");
        assert!(s.principal_deg[2] > 10.0);

        let tiny: Vec<_> = poses
            .iter()
            .map(|p| base * Isometry3::rotation((base.inverse() * p).rotation.scaled_axis() * 0.05))
            .collect();
        let s = rotation_spread(&tiny, &ConditioningLimits::default());
        assert!(s.poorly_conditioned);
        assert!(
            s.warnings.iter().any(|w| w.contains("largest rotation")),
            "{s:?}"
        );
    }
}
