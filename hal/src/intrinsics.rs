//! Pinhole intrinsics of the colour camera (depth is aligned to it).

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole camera intrinsics in pixels. The camera frame has z along the optical axis, x to the
/// right of the image and y down, so pixel `(u, v) = (fx X/Z + cx, fy Y/Z + cy)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Intrinsics {
    /// D415 colour stream at 640x480: fx = fy ≈ 615 px, principal point at the centre.
    pub fn d415_640x480() -> Self {
        Self {
            width_px: 640,
            height_px: 480,
            fx_px: 615.0,
            fy_px: 615.0,
            cx_px: 319.5,
            cy_px: 239.5,
        }
    }

    /// The 3x3 camera matrix K.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        )
    }

    /// Project a point in the camera frame; `None` when it is not in front of the camera.
    pub fn project(&self, cam_p_m: &Point3<f64>) -> Option<Point2<f64>> {
        if cam_p_m.z <= 0.0 || !cam_p_m.coords.iter().all(|c| c.is_finite()) {
            return None;
        }
        Some(Point2::new(
            self.fx_px * cam_p_m.x / cam_p_m.z + self.cx_px,
            self.fy_px * cam_p_m.y / cam_p_m.z + self.cy_px,
        ))
    }

    /// Direction (z = 1) of the ray through pixel coordinates `(u, v)`; pixel centres are at
    /// integer coordinates.
    pub fn pixel_ray(&self, u_px: f64, v_px: f64) -> Vector3<f64> {
        Vector3::new(
            (u_px - self.cx_px) / self.fx_px,
            (v_px - self.cy_px) / self.fy_px,
            1.0,
        )
    }

    /// The point in the camera frame at depth `z_m` on the ray through pixel `uv_px`: the
    /// pinhole inverse (librealsense's `rs2_deproject_pixel_to_point` without distortion).
    pub fn deproject(&self, uv_px: &Point2<f64>, z_m: f64) -> Point3<f64> {
        Point3::from(self.pixel_ray(uv_px.x, uv_px.y) * z_m)
    }

    pub fn contains(&self, uv_px: &Point2<f64>) -> bool {
        uv_px.x >= -0.5
            && uv_px.y >= -0.5
            && uv_px.x < self.width_px as f64 - 0.5
            && uv_px.y < self.height_px as f64 - 0.5
    }

    /// Checks a user-supplied value: positive focal lengths, a principal point inside the image.
    pub fn validate(&self) -> Result<(), String> {
        let finite = [self.fx_px, self.fy_px, self.cx_px, self.cy_px]
            .iter()
            .all(|x| x.is_finite());
        if !finite {
            return Err("intrinsics contain NaN or infinity".into());
        }
        if self.width_px == 0 || self.height_px == 0 {
            return Err("image size must be positive".into());
        }
        if self.fx_px <= 0.0 || self.fy_px <= 0.0 {
            return Err(format!(
                "focal lengths must be positive pixels, got fx={} fy={}",
                self.fx_px, self.fy_px
            ));
        }
        if self.cx_px < 0.0
            || self.cy_px < 0.0
            || self.cx_px > self.width_px as f64
            || self.cy_px > self.height_px as f64
        {
            return Err(format!(
                "principal point ({}, {}) lies outside the {}x{} image",
                self.cx_px, self.cy_px, self.width_px, self.height_px
            ));
        }
        Ok(())
    }
}
