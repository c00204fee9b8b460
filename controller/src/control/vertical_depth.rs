//! GG-CNN assumes the camera looks straight down at the table (paper §III-A.1: the camera axis
//! normal to the table). A wrist camera tilted towards the gripper sees the table as a slope,
//! which the network reads as geometry. Replacing each depth by the point's distance below the
//! camera along the table normal makes the table flat again, as in the training views.

use hal::{DepthImage, Intrinsics};
use nalgebra::Vector3;

/// Depth along `cam_down` (unit vector, camera frame, pointing into the table) instead of along
/// the optical axis; invalid pixels stay NaN. For a camera looking straight down this is the
/// identity.
pub fn depth_along_normal(
    depth: &DepthImage,
    intr: &Intrinsics,
    cam_down: &Vector3<f64>,
) -> DepthImage {
    let mut out = DepthImage::new(depth.width, depth.height);
    let w = depth.width as usize;
    for (i, (o, d)) in out.data_m.iter_mut().zip(depth.data_m.iter()).enumerate() {
        if d.is_finite() && *d > 0.0 {
            let ray = intr.pixel_ray((i % w) as f64, (i / w) as f64);
            *o = (*d as f64 * ray.dot(cam_down)) as f32;
        }
    }
    out
}

/// The camera-frame point that a synthesiser reported from normal-depth input (`cam_p` on the
/// pixel's ray at "depth" `cam_p.z` measured along `cam_down`), moved to its true place on the
/// ray: `P = p · p_z / (p · down)`.
pub fn point_from_normal_depth(
    cam_p: &nalgebra::Point3<f64>,
    cam_down: &Vector3<f64>,
) -> Option<nalgebra::Point3<f64>> {
    let along = cam_p.coords.dot(cam_down);
    (along > 1e-9 && cam_p.z > 0.0)
        .then(|| nalgebra::Point3::from(cam_p.coords * (cam_p.z / along)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, UnitQuaternion};

    #[test]
    fn a_tilted_view_of_a_plane_becomes_constant_depth() {
        let intr = Intrinsics {
            width_px: 64,
            height_px: 48,
            fx_px: 60.0,
            fy_px: 60.0,
            cx_px: 31.5,
            cy_px: 23.5,
        };
        // Camera 0.4 m above the plane z = 0, looking down, tilted 20° about its y axis.
        let world_T_cam = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.4),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
                * UnitQuaternion::from_euler_angles(0.0, 0.35, 0.0),
        );
        let mut depth = DepthImage::new(64, 48);
        for v in 0..48 {
            for u in 0..64 {
                let ray = world_T_cam.rotation * intr.pixel_ray(u as f64, v as f64);
                let t = -0.4 / ray.z;
                depth.data_m[(v * 64 + u) as usize] = t as f32; // Z in the camera frame (ray has z = 1)
            }
        }
        let cam_down = world_T_cam.rotation.inverse() * Vector3::new(0.0, 0.0, -1.0);
        let flat = depth_along_normal(&depth, &intr, &cam_down);
        for d in &flat.data_m {
            assert!((*d as f64 - 0.4).abs() < 1e-6, "{d}");
        }
        // A synthesiser treating the flat value as Z puts the point on the right ray at the
        // wrong distance; the correction restores the true point.
        let (u, v) = (10.0, 40.0);
        let true_p = intr.pixel_ray(u, v) * depth.data_m[40 * 64 + 10] as f64;
        let reported =
            nalgebra::Point3::from(intr.pixel_ray(u, v) * flat.data_m[40 * 64 + 10] as f64);
        let fixed = point_from_normal_depth(&reported, &cam_down).unwrap();
        assert!((fixed.coords - true_p).norm() < 1e-6);
    }
}
