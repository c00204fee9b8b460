//! The table's height as the camera sees it, to check the height the user configured.
//!
//! The controller is told the table height (`table_height_m`): it sets the floor the TCP may not
//! cross and which features count as on the object. A wrong value is dangerous (the floor sits in
//! or under the table) and nothing else would notice, so the approach's first frames compare it
//! with the table in the depth image: the plane most of the points seen lie on, the table being
//! the largest surface in view at the start.

use hal::{DepthImage, Intrinsics};
use nalgebra::{Isometry3, Point3};
use perception::grasp::antipodal::{estimate_table_plane, AntipodalConfig};

/// Every `STEP`-th pixel in each direction is enough for a plane fit (~19 000 points).
const STEP: usize = 4;
/// The plane must hold at least this share of the sampled valid pixels to be called the table.
const MIN_SHARE: f64 = 0.2;

/// The base-frame height of the dominant plane in `depth` seen from `base_T_cam`: the antipodal
/// detector's RANSAC table fit ([`estimate_table_plane`], with its iterations and inlier
/// tolerance), at the plane's point below the camera. `None` if under a fifth of the valid
/// points lie on it (no surface dominates, e.g. the view is filled by the object or the depth is
/// mostly invalid).
pub fn estimate_table_height_m(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
    base_T_cam: &Isometry3<f64>,
) -> Option<f64> {
    let w = depth.width as usize;
    let cam_points: Vec<Point3<f64>> = (0..depth.height as usize)
        .step_by(STEP)
        .flat_map(|v| (0..w).step_by(STEP).map(move |u| (u, v)))
        .filter_map(|(u, v)| {
            let z = depth.data_m[v * w + u];
            (z.is_finite() && z > 0.0)
                .then(|| Point3::from(intrinsics.pixel_ray(u as f64, v as f64) * z as f64))
        })
        .collect();
    let cfg = AntipodalConfig::default();
    let plane = estimate_table_plane(&cam_points, cfg.ransac_iterations, cfg.plane_tolerance_m)?;
    let on_plane = cam_points
        .iter()
        .filter(|p| plane.height_m(p).abs() <= cfg.plane_tolerance_m)
        .count();
    (on_plane as f64 >= MIN_SHARE * cam_points.len() as f64).then(|| {
        let cam_below = Point3::from(-plane.cam_normal.into_inner() * plane.offset_m);
        (base_T_cam * cam_below).z
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A camera at height `cam_z_m` looking down, tilted 15° about its x axis, over a table at
    /// `table_m` with a 10 cm box of height 7 cm under the image centre. Depth by ray casting.
    fn scene(cam_z_m: f64, table_m: f64) -> (DepthImage, Isometry3<f64>) {
        let k = Intrinsics::d415_640x480();
        let base_T_cam = Isometry3::from_parts(
            Translation3::new(0.4, 0.0, cam_z_m),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
                * UnitQuaternion::from_euler_angles(0.26, 0.0, 0.0),
        );
        let centre = {
            let ray = base_T_cam.rotation * k.pixel_ray(k.cx_px, k.cy_px);
            let t = (table_m - cam_z_m) / ray.z;
            base_T_cam.translation.vector + ray * t
        };
        let mut depth = DepthImage::new(k.width_px, k.height_px);
        for v in 0..k.height_px as usize {
            for u in 0..k.width_px as usize {
                let cam_ray = k.pixel_ray(u as f64, v as f64);
                let ray = base_T_cam.rotation * cam_ray;
                let mut t = (table_m - cam_z_m) / ray.z;
                let top_t = (table_m + 0.07 - cam_z_m) / ray.z;
                let top = base_T_cam.translation.vector + ray * top_t;
                if (top.x - centre.x).abs() < 0.05 && (top.y - centre.y).abs() < 0.05 {
                    t = top_t;
                }
                // Depth is the camera-frame z of the point hit.
                depth.data_m[v * k.width_px as usize + u] = (cam_ray.z * t) as f32;
            }
        }
        (depth, base_T_cam)
    }

    #[test]
    fn finds_the_table_under_a_box_from_a_tilted_camera() {
        let k = Intrinsics::d415_640x480();
        for table_m in [0.0, 0.05, -0.12] {
            let (depth, base_T_cam) = scene(table_m + 0.4, table_m);
            let h = estimate_table_height_m(&depth, &k, &base_T_cam).unwrap();
            assert!(
                (h - table_m).abs() < 0.001,
                "table at {table_m} m seen at {h} m"
            );
        }
    }

    #[test]
    fn refuses_when_no_surface_dominates() {
        let k = Intrinsics::d415_640x480();
        let (mut depth, base_T_cam) = scene(0.4, 0.0);
        // Depth valid only on a few scattered pixels at random-looking ranges.
        for (i, d) in depth.data_m.iter_mut().enumerate() {
            *d = if i % 97 == 0 {
                0.2 + (i % 1013) as f32 * 3e-4
            } else {
                f32::NAN
            };
        }
        assert_eq!(estimate_table_height_m(&depth, &k, &base_T_cam), None);
        let empty = DepthImage::new(k.width_px, k.height_px);
        assert_eq!(estimate_table_height_m(&empty, &k, &base_T_cam), None);
    }
}
