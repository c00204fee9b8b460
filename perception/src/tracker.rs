//! The per-frame perception step of the IBVS phase: extract features of the current image and
//! match them to the stored `Θᶠ`, within a time budget.
//!
//! Raw SIFT on a full 640×480 frame costs ~80 ms on one core, more than the 33 ms of a 30 Hz
//! loop, so the step restricts work by design:
//! - **ROI**: after the first frame, detection runs only in the bounding box of the features
//!   matched in the previous frame, grown by a motion margin;
//! - **pyramid level**: the detection image is down-scaled so that it has at most
//!   `max_detect_px` pixels (default 256 × 192; OpenCV's SIFT doubles its input internally, so
//!   this is the work of a 512 × 384 image), and further by the observed scale ratio between the current and the
//!   reference features (as the camera closes in, the object appears larger than in `Θᶠ`, so a
//!   coarser level still matches the reference scale);
//! - the full-image, full-resolution extraction with depth happens once, for `Θᶠ`.

use std::time::Instant;

use hal::{Intrinsics, RgbImage};
use nalgebra::Point2;
use serde::{Deserialize, Serialize};

use super::features::{
    extract_features, ExtractionConfig, ExtractionDiagnostics, ExtractionInput, FeatureDetector,
    FeatureSet, MaskRule, RoiPx,
};
use super::matching::{match_features, Match, MatchDiagnostics, MatcherConfig};
use super::PerceptionError;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackerConfig {
    /// Extraction of the current image (`n`, detector); the goal-view quota does not apply.
    pub extraction: ExtractionConfig,
    pub matcher: MatcherConfig,
    /// Pixel budget of the detection image (ROI after scaling).
    pub max_detect_px: u32,
    /// ROI margin around the previous matches: `margin_px + margin_fraction · box size`.
    pub roi_margin_px: f64,
    pub roi_margin_fraction: f64,
    /// Below this many previous matches the whole image is searched.
    pub min_matches_for_roi: usize,
    /// Never detect on a coarser image than this scale.
    pub min_scale: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            extraction: ExtractionConfig {
                n_features: 500,
                min_in_goal_view: 0,
                ..ExtractionConfig::default()
            },
            matcher: MatcherConfig::default(),
            max_detect_px: 256 * 192,
            roi_margin_px: 40.0,
            roi_margin_fraction: 0.25,
            min_matches_for_roi: 8,
            min_scale: 0.25,
        }
    }
}

/// Counts and times of one [`Tracker::track`] call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDiagnostics {
    pub roi: RoiPx,
    /// Detection scale (pyramid level) used.
    pub scale: f64,
    pub extraction: ExtractionDiagnostics,
    pub matching: MatchDiagnostics,
    pub t_plan_ms: f64,
    pub t_total_ms: f64,
}

/// One frame's result: the current features and their matches to the reference.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackResult {
    pub current: FeatureSet,
    pub matches: Vec<Match>,
    pub diagnostics: StepDiagnostics,
}

impl TrackResult {
    /// Current pixel positions of the matched reference features, `(ref_index, p_px)`.
    pub fn matched_points(&self) -> Vec<(usize, Point2<f64>)> {
        self.matches
            .iter()
            .map(|m| (m.ref_index, self.current.features[m.cur_index].p_px))
            .collect()
    }
}

/// Tracks `Θᶠ` through the images of the IBVS phase.
pub struct Tracker {
    detector: Box<dyn FeatureDetector>,
    reference: FeatureSet,
    config: TrackerConfig,
    /// Positions and size ratios (current / reference) of the previous frame's matches.
    previous: Vec<(Point2<f64>, f64)>,
}

impl Tracker {
    pub fn new(
        detector: Box<dyn FeatureDetector>,
        reference: FeatureSet,
        config: TrackerConfig,
    ) -> Result<Self, PerceptionError> {
        if detector.kind() != reference.kind {
            return Err(PerceptionError::InvalidInput(format!(
                "reference features are {:?}, detector is {:?}",
                reference.kind,
                detector.kind()
            )));
        }
        Ok(Self {
            detector,
            reference,
            config,
            previous: Vec::new(),
        })
    }

    pub fn reference(&self) -> &FeatureSet {
        &self.reference
    }

    /// Forget the previous frame (e.g. after losing track): the next call searches everything.
    pub fn reset(&mut self) {
        self.previous.clear();
    }

    /// The ROI and detection scale for the next frame of size `width × height`.
    pub fn plan(&self, width: u32, height: u32) -> (RoiPx, f64) {
        let c = &self.config;
        let roi = if self.previous.len() >= c.min_matches_for_roi {
            let pts: Vec<Point2<f64>> = self.previous.iter().map(|(p, _)| *p).collect();
            let bb = RoiPx::around(pts.iter().copied(), 0.0, width, height);
            bb.and_then(|b| {
                let m = c.roi_margin_px + c.roi_margin_fraction * b.width.max(b.height) as f64;
                RoiPx::around(pts.iter().copied(), m, width, height)
            })
            .unwrap_or(RoiPx::full(width, height))
        } else {
            RoiPx::full(width, height)
        };
        let area = (roi.width as f64) * (roi.height as f64);
        let budget_scale = (c.max_detect_px as f64 / area).sqrt().min(1.0);
        let mut ratios: Vec<f64> = self.previous.iter().map(|(_, r)| *r).collect();
        ratios.sort_by(f64::total_cmp);
        let zoom_scale = ratios
            .get(ratios.len() / 2)
            .map(|r| (1.0 / r).min(1.0))
            .unwrap_or(1.0);
        let scale = budget_scale.min(zoom_scale).max(c.min_scale).min(1.0);
        (roi, scale)
    }

    /// Extracts the current features (in the planned ROI, at the planned scale) and matches them
    /// to the reference with the full hierarchy.
    pub fn track(
        &mut self,
        image: &RgbImage,
        intrinsics: &Intrinsics,
    ) -> Result<TrackResult, PerceptionError> {
        let t0 = Instant::now();
        let (roi, scale) = self.plan(image.width, image.height);
        let t_plan_ms = t0.elapsed().as_secs_f64() * 1e3;
        let input = ExtractionInput {
            image,
            depth: None,
            intrinsics,
            mask: MaskRule::Everything,
            roi: Some(roi),
            scale,
            goal_footprint: None,
        };
        let (current, extraction) =
            extract_features(self.detector.as_mut(), &self.config.extraction, &input)?;
        let (matches, matching) = match_features(&self.reference, &current, &self.config.matcher)?;
        self.previous = matches
            .iter()
            .map(|m| {
                let cur = &current.features[m.cur_index];
                let refr = &self.reference.features[m.ref_index];
                let ratio = if refr.size_px > 0.0 {
                    (cur.size_px / refr.size_px) as f64
                } else {
                    1.0
                };
                (cur.p_px, ratio)
            })
            .collect();
        let diagnostics = StepDiagnostics {
            roi,
            scale,
            extraction,
            matching,
            t_plan_ms,
            t_total_ms: t0.elapsed().as_secs_f64() * 1e3,
        };
        Ok(TrackResult {
            current,
            matches,
            diagnostics,
        })
    }
}
