//! The OpenCV feature detectors behind [`FeatureDetector`]: SIFT (the paper's), ORB, AKAZE.

use super::DetectorKind;
use crate::PerceptionError;
use opencv::core::{KeyPoint, Mat, Ptr, Vector};
use opencv::features2d::{self, AKAZE, ORB, SIFT};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// SIFT parameters (OpenCV names). `n_octave_layers = 3`, `contrast_threshold = 0.04`,
/// `edge_threshold = 10`, `sigma = 1.6` are Lowe's values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SiftConfig {
    pub n_octave_layers: i32,
    pub contrast_threshold: f64,
    pub edge_threshold: f64,
    pub sigma: f64,
}

impl Default for SiftConfig {
    fn default() -> Self {
        Self {
            n_octave_layers: 3,
            contrast_threshold: 0.04,
            edge_threshold: 10.0,
            sigma: 1.6,
        }
    }
}

/// ORB parameters (OpenCV names). `max_features` bounds detection (ORB needs a cap up front).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OrbConfig {
    pub max_features: i32,
    pub scale_factor: f32,
    pub n_levels: i32,
    pub fast_threshold: i32,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self {
            max_features: 2000,
            scale_factor: 1.2,
            n_levels: 8,
            fast_threshold: 20,
        }
    }
}

/// AKAZE parameters (OpenCV names), MLDB descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AkazeConfig {
    pub threshold: f32,
    pub n_octaves: i32,
    pub n_octave_layers: i32,
}

impl Default for AkazeConfig {
    fn default() -> Self {
        Self {
            threshold: 0.001,
            n_octaves: 4,
            n_octave_layers: 4,
        }
    }
}

/// Detector choice and parameters; SIFT is the default, as in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DetectorConfig {
    Sift(SiftConfig),
    Orb(OrbConfig),
    Akaze(AkazeConfig),
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig::Sift(SiftConfig::default())
    }
}

/// A keypoint detector + descriptor extractor on 8-bit grey images.
pub trait FeatureDetector {
    fn kind(&self) -> DetectorKind;
    /// Keypoints and their descriptor rows (same order), restricted to the non-zero pixels of
    /// `mask` (an empty `Mat` means the whole image). With `max_keypoints`, only about that many
    /// of the strongest keypoints get descriptors (detectors that cannot limit return all).
    fn detect_and_compute(
        &mut self,
        gray: &Mat,
        mask: &Mat,
        max_keypoints: Option<usize>,
    ) -> Result<(Vector<KeyPoint>, Mat), PerceptionError>;
}

enum Backend {
    /// OpenCV's SIFT takes its keypoint limit at construction: one instance per limit in use.
    Sift {
        config: SiftConfig,
        limit: usize,
        inner: Ptr<SIFT>,
    },
    Orb {
        config: OrbConfig,
        inner: Ptr<ORB>,
    },
    Akaze {
        inner: Ptr<AKAZE>,
    },
}

/// SIFT, ORB or AKAZE from OpenCV behind [`FeatureDetector`].
pub struct OpenCvDetector {
    backend: Backend,
}

fn run<P: features2d::Feature2DTrait>(
    inner: &mut P,
    gray: &Mat,
    mask: &Mat,
) -> Result<(Vector<KeyPoint>, Mat), PerceptionError> {
    let mut keypoints = Vector::<KeyPoint>::new();
    let mut descriptors = Mat::default();
    inner.detect_and_compute(gray, mask, &mut keypoints, &mut descriptors, false)?;
    Ok((keypoints, descriptors))
}

fn sift(config: &SiftConfig, limit: usize) -> Result<Ptr<SIFT>, PerceptionError> {
    Ok(SIFT::create(
        limit as i32,
        config.n_octave_layers,
        config.contrast_threshold,
        config.edge_threshold,
        config.sigma,
    )?)
}

impl FeatureDetector for OpenCvDetector {
    fn kind(&self) -> DetectorKind {
        match self.backend {
            Backend::Sift { .. } => DetectorKind::Sift,
            Backend::Orb { .. } => DetectorKind::Orb,
            Backend::Akaze { .. } => DetectorKind::Akaze,
        }
    }

    fn detect_and_compute(
        &mut self,
        gray: &Mat,
        mask: &Mat,
        max_keypoints: Option<usize>,
    ) -> Result<(Vector<KeyPoint>, Mat), PerceptionError> {
        match &mut self.backend {
            Backend::Sift {
                config,
                limit,
                inner,
            } => {
                // 0 = no limit. OpenCV keeps the strongest before masking, so a limit is only
                // used by callers without a mask.
                let want = max_keypoints.unwrap_or(0);
                if want != *limit {
                    *inner = sift(config, want)?;
                    *limit = want;
                }
                run(inner, gray, mask)
            }
            Backend::Orb { config, inner } => {
                let cap = max_keypoints.map_or(config.max_features, |m| m as i32);
                inner.set_max_features(cap.min(config.max_features))?;
                run(inner, gray, mask)
            }
            Backend::Akaze { inner } => run(inner, gray, mask),
        }
    }
}

/// Builds the configured detector.
pub fn make_detector(config: &DetectorConfig) -> Result<Box<dyn FeatureDetector>, PerceptionError> {
    let backend = match *config {
        DetectorConfig::Sift(c) => Backend::Sift {
            config: c,
            limit: 0,
            inner: sift(&c, 0)?,
        },
        DetectorConfig::Orb(c) => Backend::Orb {
            config: c,
            inner: ORB::create(
                c.max_features,
                c.scale_factor,
                c.n_levels,
                31,
                0,
                2,
                features2d::ORB_ScoreType::HARRIS_SCORE,
                31,
                c.fast_threshold,
            )?,
        },
        DetectorConfig::Akaze(c) => Backend::Akaze {
            inner: AKAZE::create(
                features2d::AKAZE_DescriptorType::DESCRIPTOR_MLDB,
                0,
                3,
                c.threshold,
                c.n_octaves,
                c.n_octave_layers,
                features2d::KAZE_DiffusivityType::DIFF_PM_G2,
            )?,
        },
    };
    Ok(Box::new(OpenCvDetector { backend }))
}
