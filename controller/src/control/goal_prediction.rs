//! Goal-feature prediction, paper §III-B.2: from the last frame with valid depth (features `Θᶠ`
//! with depth, camera frame `{c}` of that frame), back-project each feature with eq. (1),
//! move it into the frame the camera will have when the end-effector is at the grasp pose
//! (eq. (2)), and re-project.

use hal::Intrinsics;
use nalgebra::{Isometry3, Point2, Point3, Vector3};

use crate::control::pbvs::desired_camera_pose;
use crate::geometry::camera::{back_project, camera_matrix, project, GeometryError};
use perception::features::Feature;

/// One predicted goal feature `f*ᵢ`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalFeature {
    /// Index into the input features (`Θᶠ`).
    pub index: usize,
    /// Predicted pixel position at the goal pose.
    pub goal_px: Point2<f64>,
    /// Predicted depth at the goal pose (for the interaction matrix).
    pub goal_depth_m: f64,
    /// The back-projected point in the camera frame of the `Θᶠ` frame.
    pub cam_p_m: Point3<f64>,
}

/// Predicted goal features and what was dropped, by reason.
#[derive(Debug, Clone, PartialEq)]
pub struct GoalPrediction {
    pub features: Vec<GoalFeature>,
    /// `cam_T_cam*` used for the prediction.
    pub cam_T_goal_cam: Isometry3<f64>,
    pub n_input: usize,
    /// No valid depth `zᵢ`.
    pub dropped_no_depth: usize,
    /// eq. (1) had no solution (non-finite pixel, non-positive depth).
    pub dropped_back_projection: usize,
    /// At or behind the goal camera's image plane.
    pub dropped_behind: usize,
    /// In front of the goal camera but outside its image.
    pub dropped_outside: usize,
}

/// Predicts the goal image features (paper §III-B.2).
///
/// `features` are `Θᶠ` of the last valid-depth frame, `intrinsics` the camera's, `cam_T_grasp`
/// the grasp pose in that frame's camera frame and `ee_T_cam` the hand–eye transform. The world
/// frame of eq. (1) is the camera frame of `Θᶠ`, so `C = K [I | 0]` and `Z = zᵢ`; the goal view
/// projects with `C(cam_T_cam*)`. Features without depth, behind the goal camera or outside its
/// image are dropped and counted.
pub fn predict_goal_features(
    features: &[Feature],
    intrinsics: &Intrinsics,
    cam_T_grasp: &Isometry3<f64>,
    ee_T_cam: &Isometry3<f64>,
) -> GoalPrediction {
    let cam_T_goal_cam = desired_camera_pose(cam_T_grasp, ee_T_cam);
    let c_f = camera_matrix(intrinsics, &Isometry3::identity());
    let c_goal = camera_matrix(intrinsics, &cam_T_goal_cam);
    let goal_cam_T_cam = cam_T_goal_cam.inverse();
    let mut out = GoalPrediction {
        features: Vec::with_capacity(features.len()),
        cam_T_goal_cam,
        n_input: features.len(),
        dropped_no_depth: 0,
        dropped_back_projection: 0,
        dropped_behind: 0,
        dropped_outside: 0,
    };
    for (index, f) in features.iter().enumerate() {
        let Some(z_m) = f.z_m else {
            out.dropped_no_depth += 1;
            continue;
        };
        let cam_p_m = match back_project(&c_f, &f.p_px, z_m) {
            Ok(p) => p,
            Err(_) => {
                out.dropped_back_projection += 1;
                continue;
            }
        };
        let goal_px = match project(&c_goal, &cam_p_m) {
            Ok(p) => p,
            Err(GeometryError::BehindCamera { .. }) => {
                out.dropped_behind += 1;
                continue;
            }
            Err(_) => {
                out.dropped_back_projection += 1;
                continue;
            }
        };
        if !intrinsics.contains(&goal_px) {
            out.dropped_outside += 1;
            continue;
        }
        out.features.push(GoalFeature {
            index,
            goal_px,
            goal_depth_m: (goal_cam_T_cam * cam_p_m).z,
            cam_p_m,
        });
    }
    out
}

/// The goal camera's field of view on the plane `z = plane_depth_m` of the current camera frame,
/// as a quadrilateral in the current image: the corners of the goal image cast onto that plane
/// and projected. Used to keep enough features inside the goal view when selecting `Θ`. `None`
/// when a corner ray does not hit the plane in front of both cameras.
pub fn goal_footprint(
    intrinsics: &Intrinsics,
    cam_T_goal_cam: &Isometry3<f64>,
    plane_depth_m: f64,
) -> Option<[Point2<f64>; 4]> {
    if !(plane_depth_m.is_finite() && plane_depth_m > 0.0) {
        return None;
    }
    let (w, h) = (
        intrinsics.width_px as f64 - 0.5,
        intrinsics.height_px as f64 - 0.5,
    );
    let corners = [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)];
    let origin = cam_T_goal_cam.translation.vector;
    let mut quad = [Point2::origin(); 4];
    for (q, (u, v)) in quad.iter_mut().zip(corners) {
        let dir: Vector3<f64> = cam_T_goal_cam.rotation * intrinsics.pixel_ray(u, v);
        if dir.z.abs() < 1e-12 {
            return None;
        }
        let t = (plane_depth_m - origin.z) / dir.z;
        if t.is_nan() || t <= 0.0 {
            return None;
        }
        let p = Point3::from(origin + dir * t);
        *q = intrinsics.project(&p)?;
    }
    Some(quad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn intr() -> Intrinsics {
        Intrinsics::d415_640x480()
    }

    fn feature(p_px: Point2<f64>, z_m: Option<f64>) -> Feature {
        Feature {
            p_px,
            z_m,
            response: 1.0,
            size_px: 4.0,
            angle_deg: 0.0,
        }
    }

    /// A camera 5 cm above the fingertips' frame, looking along its z.
    fn ee_T_cam() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.06, -0.05),
            UnitQuaternion::identity(),
        )
    }

    /// Independent check: the world point is placed first, both views are projected with the
    /// plain pinhole model, and the prediction from the first view must land on the second.
    #[test]
    fn prediction_matches_direct_projection_at_goal() {
        let k = intr();
        let cam_T_grasp = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.20),
            UnitQuaternion::from_euler_angles(0.05, -0.03, 0.6),
        );
        let cam_T_goal = desired_camera_pose(&cam_T_grasp, &ee_T_cam());
        let mut feats = Vec::new();
        let mut truth = Vec::new();
        for i in 0..50 {
            let cam_p = Point3::new(
                -0.05 + 0.1 * (i as f64 * 0.37).fract(),
                -0.04 + 0.08 * (i as f64 * 0.71).fract(),
                0.25 + 0.01 * (i as f64 * 0.13).fract(),
            );
            feats.push(feature(k.project(&cam_p).unwrap(), Some(cam_p.z)));
            truth.push(k.project(&(cam_T_goal.inverse() * cam_p)));
        }
        let pred = predict_goal_features(&feats, &k, &cam_T_grasp, &ee_T_cam());
        assert!(!pred.features.is_empty());
        assert_eq!(
            pred.features.len()
                + pred.dropped_outside
                + pred.dropped_behind
                + pred.dropped_no_depth
                + pred.dropped_back_projection,
            50
        );
        for g in &pred.features {
            let t = truth[g.index].unwrap();
            assert!((g.goal_px - t).norm() < 1e-9, "{} vs {}", g.goal_px, t);
        }
        let n_truth_inside = truth
            .iter()
            .filter(|t| t.is_some_and(|t| k.contains(&t)))
            .count();
        assert_eq!(pred.features.len(), n_truth_inside);
    }

    #[test]
    fn drops_are_counted_by_reason() {
        let k = intr();
        // Goal camera 10 cm forward: points nearer than that end up behind it.
        let cam_T_grasp = Isometry3::translation(0.0, -0.06, 0.15);
        let feats = vec![
            feature(Point2::new(320.0, 240.0), None),
            feature(Point2::new(320.0, 240.0), Some(0.05)),
            feature(Point2::new(f64::NAN, 240.0), Some(0.3)),
            feature(Point2::new(5.0, 5.0), Some(0.3)),
            feature(Point2::new(330.0, 250.0), Some(0.3)),
        ];
        let pred = predict_goal_features(&feats, &k, &cam_T_grasp, &ee_T_cam());
        assert_eq!(pred.dropped_no_depth, 1);
        assert_eq!(pred.dropped_behind, 1);
        assert_eq!(pred.dropped_back_projection, 1);
        assert_eq!(pred.dropped_outside, 1);
        assert_eq!(pred.features.len(), 1);
        assert_eq!(pred.features[0].index, 4);
        // Depth 0.3 m seen from 0.1 m closer.
        assert!((pred.features[0].goal_depth_m - 0.2).abs() < 1e-12);
    }

    #[test]
    fn footprint_of_a_closer_camera_is_a_central_shrunk_rectangle() {
        let k = intr();
        // Goal camera 15 cm closer to a plane 25 cm away: the view shrinks to 0.1/0.25 = 40 %.
        let cam_T_goal = Isometry3::translation(0.0, 0.0, 0.15);
        let quad = goal_footprint(&k, &cam_T_goal, 0.25).unwrap();
        let cx = k.cx_px;
        assert!((quad[0].x - (cx + 0.4 * (-0.5 - cx))).abs() < 1e-9);
        assert!((quad[2].x - (cx + 0.4 * (639.5 - cx))).abs() < 1e-9);
        assert!(goal_footprint(&k, &cam_T_goal, 0.1).is_none());
        assert!(goal_footprint(&k, &cam_T_goal, f64::NAN).is_none());
    }
}
