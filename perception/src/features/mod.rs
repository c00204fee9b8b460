//! Feature extraction, paper eq. (3): `Θ = ((p₁, d₁, z₁), …, (pₙ, dₙ, zₙ))`, the `n`
//! strongest keypoints on the object with their descriptors and, where depth is valid, their
//! depth.
//!
//! The detector is behind [`FeatureDetector`] (SIFT as in the paper, ORB and AKAZE for
//! comparison). The object mask comes from the depth image ([`MaskRule`]). Because the camera at
//! the grasp pose sees only a small patch around the grasp point, a selection quota keeps at least
//! `min_in_goal_view` features inside the goal view's footprint in this image (see
//! `control::goal_prediction::goal_footprint`).
//!
//! Speed: detection can be restricted to a region of interest and run on a down-scaled image
//! (a pyramid level); keypoint coordinates are always reported in full-resolution pixels.
//!
//! Types here; the detectors in [`detector`], the masked extraction in [`extract`].

mod detector;
mod extract;

pub use detector::{
    make_detector, AkazeConfig, DetectorConfig, FeatureDetector, OpenCvDetector, OrbConfig,
    SiftConfig,
};
pub use extract::{
    depth_at, extract_features, point_in_convex, select_strongest, ExtractionConfig,
    ExtractionDiagnostics, ExtractionInput, MaskRule, RoiPx,
};

use crate::PerceptionError;
use nalgebra::Point2;
use opencv::core::Mat;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Which detector/descriptor produced a feature set; sets of different kinds cannot be matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DetectorKind {
    Sift,
    Orb,
    Akaze,
}

/// Descriptor rows of a feature set, stored contiguously (row `i` belongs to feature `i`).
#[derive(Debug, Clone, PartialEq)]
pub enum Descriptors {
    /// Real-valued descriptors compared with the L2 norm (SIFT: `dim = 128`).
    Float { dim: usize, data: Vec<f32> },
    /// Binary descriptors compared with the Hamming distance (ORB: 32 bytes, AKAZE MLDB: 61).
    Binary { bytes: usize, data: Vec<u8> },
}

impl Descriptors {
    pub fn len(&self) -> usize {
        match self {
            Descriptors::Float { dim, data } => data.len().checked_div(*dim).unwrap_or(0),
            Descriptors::Binary { bytes, data } => data.len().checked_div(*bytes).unwrap_or(0),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Length of one descriptor in its element type (floats or bytes).
    pub fn width(&self) -> usize {
        match self {
            Descriptors::Float { dim, .. } => *dim,
            Descriptors::Binary { bytes, .. } => *bytes,
        }
    }

    /// The rows as an OpenCV matrix (CV_32F or CV_8U), for distance computations.
    pub fn to_mat(&self) -> Result<Mat, PerceptionError> {
        let rows = self.len() as i32;
        let mat = match self {
            Descriptors::Float { dim, data } => {
                Mat::new_rows_cols_with_data(rows, *dim as i32, data)?.try_clone()?
            }
            Descriptors::Binary { bytes, data } => {
                Mat::new_rows_cols_with_data(rows, *bytes as i32, data)?.try_clone()?
            }
        };
        Ok(mat)
    }

    fn from_mat(mat: &Mat, rows: &[usize]) -> Result<Self, PerceptionError> {
        let width = mat.cols().max(0) as usize;
        match mat.depth() {
            opencv::core::CV_32F => {
                let mut data = Vec::with_capacity(rows.len() * width);
                for &r in rows {
                    data.extend_from_slice(mat.at_row::<f32>(r as i32)?);
                }
                Ok(Descriptors::Float { dim: width, data })
            }
            opencv::core::CV_8U => {
                let mut data = Vec::with_capacity(rows.len() * width);
                for &r in rows {
                    data.extend_from_slice(mat.at_row::<u8>(r as i32)?);
                }
                Ok(Descriptors::Binary { bytes: width, data })
            }
            d => Err(PerceptionError::InvalidInput(format!(
                "unsupported descriptor depth {d}"
            ))),
        }
    }

    fn empty_like(kind: DetectorKind) -> Self {
        match kind {
            DetectorKind::Sift => Descriptors::Float {
                dim: 128,
                data: Vec::new(),
            },
            DetectorKind::Orb => Descriptors::Binary {
                bytes: 32,
                data: Vec::new(),
            },
            DetectorKind::Akaze => Descriptors::Binary {
                bytes: 61,
                data: Vec::new(),
            },
        }
    }
}

/// One element `(pᵢ, dᵢ, zᵢ)` of Θ without its descriptor row (held in [`FeatureSet::descriptors`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// `pᵢ`, full-resolution pixel coordinates (pixel centres at integers).
    pub p_px: Point2<f64>,
    /// `zᵢ`, depth along the optical axis where the depth image is valid around `pᵢ`.
    pub z_m: Option<f64>,
    /// Detector response (strength); larger is stronger.
    pub response: f32,
    /// Keypoint diameter in full-resolution pixels.
    pub size_px: f32,
    pub angle_deg: f32,
}

/// Θ of eq. (3): the features of one image, strongest first.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureSet {
    pub kind: DetectorKind,
    pub features: Vec<Feature>,
    /// `dᵢ`, row `i` for `features[i]`.
    pub descriptors: Descriptors,
    /// Size of the image the features come from, for the matching grid.
    pub image_width_px: u32,
    pub image_height_px: u32,
}

impl FeatureSet {
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// The features at `indices` (in that order) with their descriptor rows.
    pub fn subset(&self, indices: &[usize]) -> FeatureSet {
        let descriptors = match &self.descriptors {
            Descriptors::Float { dim, data } => Descriptors::Float {
                dim: *dim,
                data: indices
                    .iter()
                    .flat_map(|&i| data[i * dim..(i + 1) * dim].iter().copied())
                    .collect(),
            },
            Descriptors::Binary { bytes, data } => Descriptors::Binary {
                bytes: *bytes,
                data: indices
                    .iter()
                    .flat_map(|&i| data[i * bytes..(i + 1) * bytes].iter().copied())
                    .collect(),
            },
        };
        FeatureSet {
            kind: self.kind,
            features: indices.iter().map(|&i| self.features[i]).collect(),
            descriptors,
            image_width_px: self.image_width_px,
            image_height_px: self.image_height_px,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::{DepthImage, Intrinsics, RgbImage};
    use nalgebra::Vector3;

    #[test]
    fn selection_honours_the_goal_view_quota() {
        let resp = [9.0, 8.0, 7.0, 6.0, 5.0, 4.0];
        let inside = [false, false, false, true, false, true];
        assert_eq!(select_strongest(&resp, &inside, 3, 0), vec![0, 1, 2]);
        // Two of three must be inside: the two inside ones displace the weaker outside ones.
        assert_eq!(select_strongest(&resp, &inside, 3, 2), vec![0, 3, 5]);
        // Quota larger than n is capped; more than available takes what there is.
        assert_eq!(select_strongest(&resp, &inside, 2, 5), vec![3, 5]);
        assert_eq!(select_strongest(&resp, &inside, 10, 4).len(), 6);
        assert!(select_strongest(&[], &[], 3, 1).is_empty());
    }

    #[test]
    fn convex_polygon_containment() {
        let sq = [
            Point2::new(0.0, 0.0),
            Point2::new(10.0, 0.0),
            Point2::new(10.0, 10.0),
            Point2::new(0.0, 10.0),
        ];
        assert!(point_in_convex(&sq, &Point2::new(5.0, 5.0)));
        assert!(point_in_convex(&sq, &Point2::new(10.0, 5.0)));
        assert!(!point_in_convex(&sq, &Point2::new(10.1, 5.0)));
        let rev: Vec<_> = sq.iter().rev().copied().collect();
        assert!(point_in_convex(&rev, &Point2::new(1.0, 9.0)));
        assert!(!point_in_convex(&sq[..2], &Point2::new(1.0, 0.0)));
    }

    /// A tilted plane: 1/Z is affine in the image, so the interpolated depth is exact.
    #[test]
    fn depth_at_is_exact_on_a_plane_and_rejects_edges() {
        let k = Intrinsics::d415_640x480();
        let mut d = DepthImage::new(64, 48);
        // Plane 0.02 X + 0.01 Y + Z = 0.3 seen by camera k: Z = 0.3 / (0.02 x + 0.01 y + 1).
        let z_of = |u: f64, v: f64| {
            let r = k.pixel_ray(u, v);
            0.3 / (0.02 * r.x + 0.01 * r.y + 1.0)
        };
        for v in 0..48 {
            for u in 0..64 {
                d.data_m[(v * 64 + u) as usize] = z_of(u as f64, v as f64) as f32;
            }
        }
        let p = Point2::new(20.3, 17.8);
        let z = depth_at(&d, &p, 1, Some(0.01)).unwrap();
        assert!(
            (z - z_of(p.x, p.y)).abs() < 1e-6,
            "{z} vs {}",
            z_of(p.x, p.y)
        );
        // A step of 5 cm next to the point: ambiguous, no depth.
        d.data_m[(18 * 64 + 21) as usize] += 0.05;
        assert_eq!(depth_at(&d, &p, 1, Some(0.01)), None);
        assert!(depth_at(&d, &p, 1, None).is_some());
        assert_eq!(depth_at(&d, &Point2::new(f64::NAN, 1.0), 1, None), None);
        assert_eq!(
            depth_at(&DepthImage::new(8, 8), &Point2::new(3.0, 3.0), 1, None),
            None
        );
    }

    #[test]
    fn roi_around_points_is_clipped() {
        let pts = [Point2::new(10.0, 20.0), Point2::new(50.0, 30.0)];
        let r = RoiPx::around(pts, 15.0, 640, 480).unwrap();
        assert_eq!((r.x, r.y, r.width, r.height), (0, 5, 66, 41));
        assert!(RoiPx::around(Vec::<Point2<f64>>::new(), 5.0, 640, 480).is_none());
        assert!(RoiPx::around([Point2::new(900.0, 900.0)], 5.0, 640, 480).is_none());
    }

    fn textured(w: u32, h: u32) -> RgbImage {
        let mut img = RgbImage::new(w, h);
        for v in 0..h {
            for u in 0..w {
                let g = (((u / 7) * 37 + (v / 5) * 91 + (u * v) % 13) % 256) as u8;
                let i = ((v * w + u) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&[g, g, g]);
            }
        }
        img
    }

    #[test]
    fn extraction_rejects_bad_input_and_handles_blank_images() {
        let k = Intrinsics::d415_640x480();
        let mut det = make_detector(&DetectorConfig::default()).unwrap();
        let cfg = ExtractionConfig::default();
        let img = textured(640, 480);
        let base = ExtractionInput {
            image: &img,
            depth: None,
            intrinsics: &k,
            mask: MaskRule::Everything,
            roi: None,
            scale: 1.0,
            goal_footprint: None,
        };
        let bad_scale = ExtractionInput { scale: 0.0, ..base };
        assert!(extract_features(det.as_mut(), &cfg, &bad_scale).is_err());
        let bad_roi = ExtractionInput {
            roi: Some(RoiPx {
                x: 600,
                y: 0,
                width: 100,
                height: 10,
            }),
            ..base
        };
        assert!(extract_features(det.as_mut(), &cfg, &bad_roi).is_err());
        let small = DepthImage::new(10, 10);
        let bad_depth = ExtractionInput {
            depth: Some(&small),
            ..base
        };
        assert!(extract_features(det.as_mut(), &cfg, &bad_depth).is_err());
        let nan_mask = ExtractionInput {
            mask: MaskRule::AroundPixel {
                center_px: Point2::new(f64::NAN, 0.0),
                radius_px: 5.0,
            },
            ..base
        };
        assert!(extract_features(det.as_mut(), &cfg, &nan_mask).is_err());
        let no_depth = ExtractionInput {
            mask: MaskRule::AboveTable {
                cam_normal: Vector3::z_axis(),
                offset_m: 0.3,
                min_height_m: 0.01,
            },
            ..base
        };
        assert!(extract_features(det.as_mut(), &cfg, &no_depth).is_err());
        // A uniform image has no features: an empty Θ, not an error.
        let blank = RgbImage::new(640, 480);
        let (theta, d) = extract_features(
            det.as_mut(),
            &cfg,
            &ExtractionInput {
                image: &blank,
                ..base
            },
        )
        .unwrap();
        assert!(theta.is_empty());
        assert_eq!(d.n_detected, 0);
    }

    /// Features come only from the mask: a box top 5 cm above a table, and a disc.
    #[test]
    fn masks_restrict_features() {
        let k = Intrinsics::d415_640x480();
        let mut det = make_detector(&DetectorConfig::default()).unwrap();
        let cfg = ExtractionConfig {
            n_features: 1000,
            ..ExtractionConfig::default()
        };
        let img = textured(640, 480);
        // Camera looking straight down: table at Z = 0.30, box top at Z = 0.25 in the middle.
        let mut depth = DepthImage::new(640, 480);
        let in_box = |u: f64, v: f64| (200.0..440.0).contains(&u) && (150.0..330.0).contains(&v);
        for v in 0..480 {
            for u in 0..640 {
                depth.data_m[(v * 640 + u) as usize] = if in_box(u as f64, v as f64) {
                    0.25
                } else {
                    0.30
                };
            }
        }
        let table = MaskRule::AboveTable {
            cam_normal: -Vector3::z_axis(),
            offset_m: -0.30,
            min_height_m: 0.01,
        };
        let input = ExtractionInput {
            image: &img,
            depth: Some(&depth),
            intrinsics: &k,
            mask: table,
            roi: None,
            scale: 1.0,
            goal_footprint: None,
        };
        let (theta, d) = extract_features(det.as_mut(), &cfg, &input).unwrap();
        assert_eq!(d.n_mask_px, 240 * 180);
        assert!(theta.len() > 10);
        // OpenCV tests the mask at the rounded keypoint position.
        assert!(theta
            .features
            .iter()
            .all(|f| in_box(f.p_px.x.round(), f.p_px.y.round())));
        assert!(theta
            .features
            .iter()
            .all(|f| f.z_m.is_none_or(|z| (z - 0.25).abs() < 1e-6)));
        let disc = MaskRule::AroundPixel {
            center_px: Point2::new(100.0, 100.0),
            radius_px: 60.0,
        };
        // ROI and half scale: coordinates still in full-resolution pixels.
        let (theta, _) = extract_features(
            det.as_mut(),
            &cfg,
            &ExtractionInput {
                mask: disc,
                roi: Some(RoiPx {
                    x: 20,
                    y: 20,
                    width: 200,
                    height: 200,
                }),
                scale: 0.5,
                ..input
            },
        )
        .unwrap();
        assert!(!theta.is_empty());
        assert!(theta
            .features
            .iter()
            .all(|f| (f.p_px - Point2::new(100.0, 100.0)).norm() <= 62.0));
    }
}
