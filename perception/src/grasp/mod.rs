//! Grasp synthesis (paper §III-A.1): a depth frame and the camera intrinsics in, the per-pixel
//! grasp maps G = (Φ, W, Q) and the best grasp G = (cam_P_s, θ, W, q) out.
//!
//! Two synthesisers implement [`GraspSynthesizer`]:
//! - [`GgCnnSynthesizer`]: GG-CNN (Morrison et al.) run in Rust on user-supplied weights, with
//!   the pre- and post-processing the authors ran ([`preprocess`], [`postprocess`]).
//! - [`AntipodalSynthesizer`]: a weight-free classical detector on the height above the table.
//!
//! [`GraspTracker`] picks the grasp from the maps frame after frame as the authors' closed-loop
//! controller does (global maximum far away, nearest local maximum close up).

pub mod antipodal;
pub mod ggcnn;
pub mod postprocess;
pub mod preprocess;
pub mod tracker;

pub use ::ggcnn::{GgCnn, GgCnnError, RawOutputs, INPUT_SIZE};
pub use antipodal::{AntipodalConfig, AntipodalSynthesizer, TablePlane};
pub use ggcnn::{GgCnnCrop, GgCnnSynthesizer};
pub use preprocess::{CropWindow, PreprocessConfig, ViewWindow};
pub use tracker::{GraspTracker, TrackerConfig};

use hal::{DepthImage, Intrinsics};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

/// What can go wrong in grasp synthesis; each variant names the problem in words a user can act
/// on.
#[derive(Debug, Error)]
pub enum GraspError {
    #[error(transparent)]
    Network(#[from] GgCnnError),
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("the depth crop has no valid pixel (all NaN, infinite or non-positive)")]
    NoValidDepth,
    #[error("no grasp found: {0}")]
    NoGrasp(String),
    #[error("OpenCV failed in {step}: {detail}")]
    OpenCv { step: &'static str, detail: String },
}

impl GraspError {
    pub(crate) fn opencv(step: &'static str) -> impl FnOnce(opencv::Error) -> GraspError {
        move |e| GraspError::OpenCv {
            step,
            detail: e.to_string(),
        }
    }
}

/// The per-pixel grasp maps over the synthesiser's square working window (`size` × `size`
/// map pixels, row-major, row index growing downwards as in the image).
///
/// Map pixel (c, r) sees image pixel `crop.map_to_image(c, r)`.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspMaps {
    pub size: usize,
    /// Where the maps sit in the full depth image.
    pub crop: CropWindow,
    /// Q: grasp quality in [0, 1).
    pub quality: Vec<f32>,
    /// Φ: jaw-axis angle in radians in (−π/2, π/2], GG-CNN's convention (see [`Grasp::theta_rad`]).
    pub angle_rad: Vec<f32>,
    /// W: jaw opening in map pixels.
    pub width_px: Vec<f32>,
    /// Depth in metres behind each map pixel, with holes filled; used to lift a pixel to 3D.
    pub depth_m: Vec<f32>,
}

impl GraspMaps {
    /// Map pixel (column, row) with the highest quality; ties go to the first in row-major order.
    /// Non-finite values are skipped; `None` if there are only those.
    pub fn argmax_quality(&self) -> Option<(usize, usize)> {
        // The maximum by lanes, then its first position: two passes that vectorise, where one
        // compare-and-keep per pixel is a serial chain.
        const LANES: usize = 16;
        let mut lanes = [f32::NEG_INFINITY; LANES];
        let chunks = self.quality.chunks_exact(LANES);
        let rest = chunks.remainder();
        for chunk in chunks {
            for (l, &q) in lanes.iter_mut().zip(chunk) {
                if q.is_finite() && q > *l {
                    *l = q;
                }
            }
        }
        for &q in rest {
            if q.is_finite() && q > lanes[0] {
                lanes[0] = q;
            }
        }
        let max = lanes.into_iter().fold(f32::NEG_INFINITY, f32::max);
        let i = self
            .quality
            .iter()
            .position(|&q| q.is_finite() && q == max)?;
        Some((i % self.size, i / self.size))
    }

    /// The grasp at map pixel (column `c`, row `r`): the pixel lifted to 3D with its depth, the
    /// width converted to metres with the pinhole model.
    pub fn grasp_at(
        &self,
        c: usize,
        r: usize,
        intrinsics: &Intrinsics,
    ) -> Result<Grasp, GraspError> {
        if c >= self.size || r >= self.size {
            return Err(GraspError::InvalidInput(format!(
                "map pixel ({c}, {r}) outside the {}x{} maps",
                self.size, self.size
            )));
        }
        let i = r * self.size + c;
        let depth_m = self.depth_m[i] as f64;
        if !(depth_m.is_finite() && depth_m > 0.0) {
            return Err(GraspError::NoGrasp(format!(
                "no valid depth at map pixel ({c}, {r})"
            )));
        }
        let theta_rad = self.crop.map_angle_to_image(self.angle_rad[i] as f64);
        let image_uv_px = self.crop.map_to_image(c as f64, r as f64);
        let width_image_px = self.width_px[i] as f64 * self.crop.image_px_per_map_px();
        Ok(Grasp {
            cam_P_s: intrinsics.deproject(&image_uv_px, depth_m),
            theta_rad,
            width_m: width_px_to_m(width_image_px, theta_rad, depth_m, intrinsics),
            quality: self.quality[i] as f64,
            image_uv_px,
            map_px: (c, r),
        })
    }

    /// The globally best grasp, `max_Q G` of the paper.
    pub fn best_grasp(&self, intrinsics: &Intrinsics) -> Result<Grasp, GraspError> {
        let (c, r) = self
            .argmax_quality()
            .ok_or_else(|| GraspError::NoGrasp("quality map is empty or all NaN".into()))?;
        self.grasp_at(c, r, intrinsics)
    }
}

/// One grasp G = (cam_P_s, θ, W, q) (paper §III-A.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// Grasp centre in the camera frame (z forward, x right, y down), metres.
    pub cam_P_s: Point3<f64>,
    /// Jaw-axis angle in the image plane, GG-CNN's convention: the angle from the image +u axis
    /// (camera +x) to the line joining the fingertips, positive *counter-clockwise as the image
    /// is displayed* (rows grow downwards, so a positive angle tilts the axis towards −v). The
    /// jaw axis in the camera frame is therefore `(cos θ, −sin θ, 0)`, i.e. camera +x rotated by
    /// **−θ about camera +z**. θ ∈ (−π/2, π/2]; θ and θ + π are the same grasp. θ is measured
    /// in the image; with square pixels (fx = fy, as on the D415) it is also the angle in the
    /// camera's x–y plane.
    pub theta_rad: f64,
    /// Jaw opening that spans the object at this grasp, metres.
    pub width_m: f64,
    /// Quality q in [0, 1).
    pub quality: f64,
    /// The grasp centre in full-image pixel coordinates.
    pub image_uv_px: Point2<f64>,
    /// The grasp centre in map pixels (column, row).
    pub map_px: (usize, usize),
}

impl Grasp {
    /// Unit jaw axis in the camera frame: `(cos θ, −sin θ, 0)` (see [`Grasp::theta_rad`]).
    pub fn cam_jaw_axis(&self) -> Vector3<f64> {
        Vector3::new(self.theta_rad.cos(), -self.theta_rad.sin(), 0.0)
    }

    /// The grasp as JSON, units in the key names.
    pub fn to_json(&self) -> serde_json::Value {
        let p = &self.cam_P_s;
        serde_json::json!({
            "cam_P_s_m": [p.x, p.y, p.z],
            "theta_rad": self.theta_rad,
            "width_m": self.width_m,
            "quality": self.quality,
            "image_uv_px": [self.image_uv_px.x, self.image_uv_px.y],
            "map_px": [self.map_px.0, self.map_px.1],
        })
    }

    /// Pose of the grasp frame g in the camera frame, `cam_T_g` = (cam_P_s, roll 0, pitch 0,
    /// yaw −θ about camera z): g's x axis is the jaw axis, its z axis the camera's optical axis,
    /// the fingers assumed normal to the table as in the paper.
    pub fn cam_T_g(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.cam_P_s.coords),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -self.theta_rad),
        )
    }
}

/// A segment of `width_px` image pixels along image direction θ at depth Z spans
/// `width_px · Z · sqrt((cos θ / fx)² + (sin θ / fy)²)` metres (pinhole model; reduces to
/// `width_px · Z / f` for square pixels).
pub fn width_px_to_m(width_px: f64, theta_rad: f64, depth_m: f64, intrinsics: &Intrinsics) -> f64 {
    let per_px = ((theta_rad.cos() / intrinsics.fx_px).powi(2)
        + (theta_rad.sin() / intrinsics.fy_px).powi(2))
    .sqrt();
    width_px * depth_m * per_px
}

/// What the controller knows of the tracked grasp, for a synthesiser whose window follows it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Focus {
    /// The tracked grasp in the image (px).
    pub image_px: Option<Point2<f64>>,
    /// Its depth along the optical axis (m).
    pub range_m: Option<f64>,
    /// Turn of the working window from the image's axes, counter-clockwise as displayed (rad):
    /// the controller turns it against the wrist's yaw so that the window keeps its orientation
    /// on the table while the camera turns (see `GgCnnCrop`).
    pub window_rotation_rad: f64,
}

/// Something that turns one depth frame into grasp maps and the best grasp in it.
pub trait GraspSynthesizer {
    /// The maps for this frame.
    fn grasp_maps(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<GraspMaps, GraspError>;

    /// Where the tracked object was last seen. A synthesiser whose window can move centres it
    /// there, so an object near the image border is not cut by the window's edge; GG-CNN also
    /// sizes its window by the range (see [`GgCnnCrop`]).
    fn focus(&mut self, _focus: &Focus) {}

    /// The maps and the globally best grasp (`max_Q G`).
    fn synthesize(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<(GraspMaps, Grasp), GraspError> {
        let maps = self.grasp_maps(depth, intrinsics)?;
        let grasp = maps.best_grasp(intrinsics)?;
        Ok((maps, grasp))
    }
}

/// Checks a depth frame against its intrinsics before any indexing.
pub(crate) fn validate_frame(
    depth: &DepthImage,
    intrinsics: &Intrinsics,
) -> Result<(), GraspError> {
    intrinsics.validate().map_err(GraspError::InvalidInput)?;
    if depth.width != intrinsics.width_px || depth.height != intrinsics.height_px {
        return Err(GraspError::InvalidInput(format!(
            "depth image is {}x{} but the intrinsics are for {}x{}",
            depth.width, depth.height, intrinsics.width_px, intrinsics.height_px
        )));
    }
    if depth.data_m.len() != depth.width as usize * depth.height as usize {
        return Err(GraspError::InvalidInput(format!(
            "depth buffer holds {} values, a {}x{} image needs {}",
            depth.data_m.len(),
            depth.width,
            depth.height,
            depth.width as usize * depth.height as usize
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr() -> Intrinsics {
        Intrinsics {
            width_px: 640,
            height_px: 480,
            fx_px: 600.0,
            fy_px: 500.0,
            cx_px: 320.0,
            cy_px: 240.0,
        }
    }

    #[test]
    fn argmax_takes_the_first_finite_maximum() {
        let maps = |quality: Vec<f32>| GraspMaps {
            size: 7,
            crop: CropWindow {
                rotation_rad: 0.0,
                x0_px: 0,
                y0_px: 0,
                size_px: 7,
                out_size_px: 7,
            },
            depth_m: vec![0.5; quality.len()],
            angle_rad: vec![0.0; quality.len()],
            width_px: vec![0.0; quality.len()],
            quality,
        };
        // 49 values: three chunks of 16 and one left over.
        let mut q: Vec<f32> = (0..49).map(|i| -1.0 - i as f32).collect();
        assert_eq!(maps(q.clone()).argmax_quality(), Some((0, 0)));
        q[3] = f32::INFINITY;
        q[5] = f32::NAN;
        q[20] = 0.7;
        q[35] = 0.7;
        assert_eq!(
            maps(q.clone()).argmax_quality(),
            Some((6, 2)),
            "first of the tie"
        );
        q[48] = 0.9;
        assert_eq!(
            maps(q.clone()).argmax_quality(),
            Some((6, 6)),
            "the left-over value"
        );
        let none = vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
        assert_eq!(maps(none).argmax_quality(), None);
    }

    #[test]
    fn width_conversion_matches_pinhole_projection() {
        // Independent check: project the two fingertips of a 50 mm jaw at 0.5 m and measure
        // their pixel distance; converting that distance back must give 50 mm.
        let k = intr();
        for beta in [0.0f64, 0.4, -1.1, std::f64::consts::FRAC_PI_2] {
            let axis = Vector3::new(beta.cos(), -beta.sin(), 0.0);
            let c = Point3::new(0.03, -0.02, 0.5);
            let a = k.project(&(c + axis * 0.025)).unwrap();
            let b = k.project(&(c - axis * 0.025)).unwrap();
            let px = (a - b).norm();
            // The segment's angle in the image (differs from β when fx ≠ fy).
            let theta = (-(a.y - b.y)).atan2(a.x - b.x);
            let m = width_px_to_m(px, theta, 0.5, &k);
            assert!((m - 0.05).abs() < 1e-9, "beta {beta}: {m}");
        }
        // Square pixels: the plain pinhole formula w Z / f.
        let mut sq = k;
        sq.fy_px = sq.fx_px;
        assert!((width_px_to_m(60.0, 0.7, 0.4, &sq) - 60.0 * 0.4 / 600.0).abs() < 1e-12);
    }

    #[test]
    fn grasp_frame_x_axis_is_the_jaw_axis() {
        let g = Grasp {
            cam_P_s: Point3::new(0.0, 0.0, 0.5),
            theta_rad: 0.5,
            width_m: 0.04,
            quality: 0.9,
            image_uv_px: Point2::new(320.0, 240.0),
            map_px: (150, 150),
        };
        // A jaw axis tilted counter-clockwise on screen points to +u and −v (up).
        let k = intr();
        let tip = g.cam_T_g() * Point3::new(0.02, 0.0, 0.0);
        let uv = k.project(&tip).unwrap();
        assert!(uv.x > 320.0 && uv.y < 240.0);
        assert!((g.cam_T_g() * Vector3::x() - g.cam_jaw_axis()).norm() < 1e-12);
    }

    #[test]
    fn grasp_at_rejects_outside_and_missing_depth() {
        let n = 4;
        let maps = GraspMaps {
            size: n,
            crop: CropWindow {
                rotation_rad: 0.0,
                x0_px: 0,
                y0_px: 0,
                size_px: n as u32,
                out_size_px: n as u32,
            },
            quality: vec![0.5; n * n],
            angle_rad: vec![0.0; n * n],
            width_px: vec![10.0; n * n],
            depth_m: vec![f32::NAN; n * n],
        };
        assert!(matches!(
            maps.grasp_at(5, 0, &intr()),
            Err(GraspError::InvalidInput(_))
        ));
        assert!(matches!(
            maps.grasp_at(1, 1, &intr()),
            Err(GraspError::NoGrasp(_))
        ));
    }
}
