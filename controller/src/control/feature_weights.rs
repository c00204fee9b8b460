//! Weights that take mismatched features out of IBVS (not in the paper). Under 8 matches the
//! fundamental-matrix RANSAC cannot run (`perception::matching`), and near the grasp 5–7
//! matches are common: one mismatch, hundreds of pixels off its goal, then moves the mean error
//! by tens of pixels and pulls the twist with it. The features of one rigid object, seen from
//! one camera, move together: their errors `e_i = f_i − f*_i` cluster, a mismatch's does not.
//! So each feature is weighted by how far its error is from the median error, Tukey's biweight
//! on a scale from the median absolute deviation (the M-estimator of robust visual servoing,
//! Comport, Marchand & Chaumette, IEEE T-RO 2006).

use super::ibvs::FeaturePair;
use perception::median;

/// Tukey's constant: 95 % efficiency under Gaussian noise.
const TUKEY_C: f64 = 4.6851;
/// A Gaussian's standard deviation is this times its median absolute deviation.
const MAD_TO_SIGMA: f64 = 1.4826;

/// Tukey's biweight of each feature's error against the median error: `r_i = |e_i − med(e)|`
/// (the median taken per image axis), `σ = max(1.4826 · med(r), min_scale_px)`, and
/// `w_i = (1 − (r_i / (c σ))²)²` for `r_i < c σ`, else 0, `c = 4.6851`. `min_scale_px` keeps a
/// tight cluster (a converged servo, errors within a pixel) from rejecting features a few
/// pixels off it. Non-finite errors get weight 0; an empty slice gives no weights.
pub fn feature_weights(pairs: &[FeaturePair], min_scale_px: f64) -> Vec<f64> {
    let errors: Vec<(f64, f64)> = pairs
        .iter()
        .map(|p| (p.current_px.x - p.goal_px.x, p.current_px.y - p.goal_px.y))
        .collect();
    let finite = |e: &(f64, f64)| e.0.is_finite() && e.1.is_finite();
    let (Some(med_u), Some(med_v)) = (
        median(errors.iter().filter(|e| finite(e)).map(|e| e.0).collect()),
        median(errors.iter().filter(|e| finite(e)).map(|e| e.1).collect()),
    ) else {
        return vec![0.0; pairs.len()];
    };
    let residuals: Vec<f64> = errors
        .iter()
        .map(|e| (e.0 - med_u).hypot(e.1 - med_v))
        .collect();
    let mad = median(
        residuals
            .iter()
            .copied()
            .filter(|r| r.is_finite())
            .collect(),
    )
    .unwrap_or(0.0);
    let cut = TUKEY_C * (MAD_TO_SIGMA * mad).max(min_scale_px);
    residuals
        .iter()
        .map(|r| {
            if r.is_finite() && *r < cut {
                let q = r / cut;
                (1.0 - q * q).powi(2)
            } else {
                0.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::ibvs::{ibvs_velocity, weighted_ibvs_velocity};
    use hal::Intrinsics;
    use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion};

    /// Five points on an object 0.15 m below the camera, seen from a camera slightly off
    /// its goal pose: every feature's error has the same origin.
    fn rigid_pairs() -> Vec<FeaturePair> {
        let k = Intrinsics::d415_640x480();
        let goal = Isometry3::identity();
        let now = Isometry3::from_parts(
            Translation3::new(0.004, -0.003, -0.01),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.03),
        );
        [
            (-0.02, -0.01),
            (0.025, -0.015),
            (0.02, 0.02),
            (-0.015, 0.025),
            (0.0, 0.0),
        ]
        .iter()
        .map(|(x, y)| {
            let p = Point3::new(*x, *y, 0.15);
            let c = now.inverse() * p;
            FeaturePair {
                current_px: k.project(&c).unwrap(),
                goal_px: k.project(&(goal.inverse() * p)).unwrap(),
                depth_m: c.z,
            }
        })
        .collect()
    }

    #[test]
    fn the_features_of_one_rigid_motion_keep_nearly_full_weight() {
        let w = feature_weights(&rigid_pairs(), 2.0);
        assert!(w.iter().all(|w| *w > 0.5), "{w:?}");
    }

    #[test]
    fn a_mismatch_gets_no_weight_and_the_twist_is_nearly_the_one_without_it() {
        let k = Intrinsics::d415_640x480();
        let clean = rigid_pairs();
        let mut with_mismatch = clean.clone();
        let mut bad = clean[2];
        bad.current_px = Point2::new(bad.goal_px.x - 300.0, bad.goal_px.y + 70.0);
        with_mismatch.push(bad);
        let w = feature_weights(&with_mismatch, 2.0);
        assert_eq!(w[5], 0.0, "{w:?}");
        let twist = |r: Result<crate::control::ibvs::IbvsStep, _>| r.unwrap().cam_twist.to_vector();
        let robust = twist(weighted_ibvs_velocity(&k, &with_mismatch, &w, 1.0, 3, 1e6));
        let pulled = twist(ibvs_velocity(&k, &with_mismatch, 1.0, 3, 1e6));
        let truth = twist(ibvs_velocity(&k, &clean, 1.0, 3, 1e6));
        assert!(
            (robust - truth).norm() < 0.1 * (pulled - truth).norm(),
            "robust {robust:?}, plain {pulled:?}, without the mismatch {truth:?}"
        );
    }

    #[test]
    fn a_weight_of_zero_is_the_plain_law_without_that_feature() {
        let k = Intrinsics::d415_640x480();
        let pairs = rigid_pairs();
        let w = [1.0, 1.0, 1.0, 1.0, 0.0];
        let weighted = weighted_ibvs_velocity(&k, &pairs, &w, 2.0, 3, 1e6).unwrap();
        let plain = ibvs_velocity(&k, &pairs[..4], 2.0, 3, 1e6).unwrap();
        let d = weighted.cam_twist.to_vector() - plain.cam_twist.to_vector();
        assert!(d.norm() < 1e-12, "{d:?}");
        assert!((weighted.mean_error_px - plain.mean_error_px).abs() < 1e-12);
    }

    #[test]
    fn weights_of_zero_drop_features_from_the_count() {
        let mut pairs = rigid_pairs();
        pairs.truncate(4);
        let k = Intrinsics::d415_640x480();
        let w = [1.0, 1.0, 0.0, 0.0];
        assert!(matches!(
            weighted_ibvs_velocity(&k, &pairs, &w, 1.0, 3, 1e6),
            Err(crate::control::ibvs::IbvsError::TooFewFeatures { got: 2, need: 3 })
        ));
    }

    #[test]
    fn a_tight_cluster_keeps_features_a_pixel_off() {
        let p = |du: f64| FeaturePair {
            current_px: Point2::new(300.0 + du, 200.0),
            goal_px: Point2::new(300.0, 200.0),
            depth_m: 0.1,
        };
        let w = feature_weights(&[p(0.0), p(0.0), p(0.0), p(1.0)], 2.0);
        assert!(w[3] > 0.9, "{w:?}");
        assert_eq!(feature_weights(&[], 2.0), Vec::<f64>::new());
        let mut nan = vec![p(0.0), p(0.0), p(0.0)];
        nan[1].current_px.x = f64::NAN;
        assert_eq!(feature_weights(&nan, 2.0)[1], 0.0);
    }
}
