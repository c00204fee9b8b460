//! GG-CNN as a [`GraspSynthesizer`]: the authors' pre-processing, the network (the `ggcnn`
//! crate) and their post-processing, with the crop cut at a fixed size or at a metric scale.

use super::postprocess::{postprocess, PostprocessConfig};
use super::preprocess::{
    background_depth_m, preprocess, preprocess_window, PreprocessConfig, Preprocessed, ViewWindow,
};
use super::{validate_frame, Focus, GraspError, GraspMaps, GraspSynthesizer};
use ::ggcnn::INPUT_SIZE;
use ::ggcnn::{GgCnn, RawOutputs};
use hal::{DepthImage, Intrinsics};
use nalgebra::Point2;
use std::path::Path;

/// How GG-CNN's window is cut from the depth image.
///
/// GG-CNN was trained on Cornell crops zoomed by 0.4–1.0 and deployed by its authors at about
/// 670–1280 map pixels per metre (mvp_grasp: a 350 px crop resized to 300 on a ~373 px camera
/// at 0.54 → 0.25 m; ggcnn_kinova_grasping: 400 → 300 on an SR300 from ~0.42 m). The D415 at
/// 640×480 (fx ≈ 615 px) seen 1:1 through a 300 px crop gives ~1900 px/m at the start pose and
/// ~2400 px/m at the handover, where the network's quality is a ring on the object's rim and
/// ends rather than a ridge on its centre line.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum GgCnnCrop {
    /// The authors' fixed 300 px crop ([`PreprocessConfig`]), image pixels 1:1.
    Fixed,
    /// A square window whose side follows the range to the tracked grasp, so that the maps
    /// hold `px_per_m` map pixels per metre there, centred on the grasp (the image centre
    /// shifted by the crop offset before there is one); padded with the table's depth where it
    /// reaches past the image.
    Metric {
        px_per_m: f64,
        /// Windows turned by multiples of 90°/`views` (1: unturned). GG-CNN is not rotation
        /// equivariant: it misjudges some boxes at some orientations to the image (with their
        /// quality lower there), so the view whose best grasp is best is taken.
        #[serde(default = "default_views")]
        views: u32,
    },
}

fn default_views() -> u32 {
    2
}

impl Default for GgCnnCrop {
    fn default() -> Self {
        GgCnnCrop::Metric {
            px_per_m: 800.0,
            views: default_views(),
        }
    }
}

impl GgCnnCrop {
    /// Side of the window in image pixels for an object at `range_m` (`None`: the fixed crop).
    pub fn side_px(&self, range_m: f64, intrinsics: &Intrinsics) -> Option<f64> {
        match *self {
            GgCnnCrop::Fixed => None,
            GgCnnCrop::Metric { px_per_m, .. } => {
                Some(INPUT_SIZE as f64 * intrinsics.fx_px / (range_m * px_per_m))
            }
        }
    }

    /// The window turns, in radians (one, 0, for the fixed crop).
    pub fn rotations_rad(&self) -> Vec<f64> {
        let n = match *self {
            GgCnnCrop::Fixed => 1,
            GgCnnCrop::Metric { views, .. } => views,
        };
        (0..n)
            .map(|k| k as f64 * std::f64::consts::FRAC_PI_2 / n as f64)
            .collect()
    }
}

/// GG-CNN with the authors' pre- and post-processing, as a [`GraspSynthesizer`].
#[derive(Debug, Clone)]
pub struct GgCnnSynthesizer {
    pub net: GgCnn,
    pub preprocess: PreprocessConfig,
    pub postprocess: PostprocessConfig,
    pub crop: GgCnnCrop,
    focus: Focus,
    raw: RawOutputs,
    /// With several views, the raw outputs of the best one so far.
    best_raw: RawOutputs,
}

impl GgCnnSynthesizer {
    pub fn new(net: GgCnn) -> Self {
        Self {
            net,
            preprocess: PreprocessConfig::default(),
            postprocess: PostprocessConfig::default(),
            crop: GgCnnCrop::default(),
            focus: Focus::default(),
            raw: RawOutputs::default(),
            best_raw: RawOutputs::default(),
        }
    }

    /// Loads weights from `path` with the default (authors') processing.
    pub fn load(path: &Path) -> Result<Self, GraspError> {
        Ok(Self::new(GgCnn::load(path)?))
    }

    /// The raw head outputs behind the maps of the last [`GraspSynthesizer::grasp_maps`] call
    /// (of the view chosen, when there are several).
    pub fn last_raw(&self) -> &RawOutputs {
        &self.raw
    }

    /// Inference and post-processing on an already pre-processed frame (the raw outputs are
    /// kept for [`GgCnnSynthesizer::last_raw`]).
    pub fn maps_from_preprocessed(&mut self, pre: &Preprocessed) -> Result<GraspMaps, GraspError> {
        self.net.forward_into(&pre.input, &mut self.raw)?;
        postprocess(&self.raw, pre, &self.postprocess)
    }
}

impl GraspSynthesizer for GgCnnSynthesizer {
    fn grasp_maps(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<GraspMaps, GraspError> {
        validate_frame(depth, intrinsics)?;
        let Some(window) = self.window(depth, intrinsics)? else {
            let pre = preprocess(depth, &self.preprocess)?;
            return self.maps_from_preprocessed(&pre);
        };
        // One view per turn of the window; the maps whose best grasp is best.
        // (maps, their best quality); `None` quality (no finite value) loses to any other.
        let mut best: Option<(GraspMaps, Option<f32>)> = None;
        for rotation_rad in self.crop.rotations_rad() {
            let w = ViewWindow {
                rotation_rad: rotation_rad + self.focus.window_rotation_rad,
                ..window
            };
            let maps =
                self.maps_from_preprocessed(&preprocess_window(depth, &w, &self.preprocess)?)?;
            let q = maps
                .argmax_quality()
                .map(|(c, r)| maps.quality[r * maps.size + c]);
            if best.as_ref().is_none_or(|(_, bq)| q > *bq) {
                best = Some((maps, q));
                // Keep this view's raw outputs for `last_raw`; the next view writes into the
                // other buffer (no copy).
                std::mem::swap(&mut self.raw, &mut self.best_raw);
            }
        }
        std::mem::swap(&mut self.raw, &mut self.best_raw);
        best.map(|(maps, _)| maps)
            .ok_or_else(|| GraspError::InvalidInput("ggcnn_crop metric views must be ≥ 1".into()))
    }

    fn focus(&mut self, focus: &Focus) {
        self.focus = *focus;
    }
}

impl GgCnnSynthesizer {
    /// This frame's window ([`GgCnnCrop`]); `None` for the fixed crop. Before a grasp is
    /// tracked, the range is the table's distance (the object is nearer, so its scale comes out
    /// a little above `px_per_m` on the first frame).
    pub fn window(
        &self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<Option<ViewWindow>, GraspError> {
        if self.crop == GgCnnCrop::Fixed {
            return Ok(None);
        }
        let background_m = background_depth_m(depth).ok_or(GraspError::NoValidDepth)?;
        let range_m = self
            .focus
            .range_m
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(background_m as f64);
        let (dx, dy) = self.preprocess.crop_offset_px;
        let centre_px = self
            .focus
            .image_px
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .unwrap_or(Point2::new(
                intrinsics.cx_px + dx as f64,
                intrinsics.cy_px + dy as f64,
            ));
        Ok(self
            .crop
            .side_px(range_m, intrinsics)
            .map(|side_px| ViewWindow {
                centre_px,
                side_px,
                background_m,
                rotation_rad: 0.0,
            }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn with_two_views_last_raw_is_the_chosen_views_output() {
        // A 14 × 6 cm box at 0.45 m on a table at 0.5 m, its long side at `beta` to the rows.
        let k = Intrinsics::d415_640x480();
        let mut chosen = Vec::new();
        for beta in [0.0f64, 0.6, 1.2, 1.9] {
            let mut depth = DepthImage::new(k.width_px, k.height_px);
            for v in 0..k.height_px {
                for u in 0..k.width_px {
                    let r = k.pixel_ray(u as f64, v as f64) * 0.45;
                    let along = r.x * beta.cos() + r.y * beta.sin();
                    let across = -r.x * beta.sin() + r.y * beta.cos();
                    let on = along.abs() < 0.07 && across.abs() < 0.03;
                    depth.data_m[(v * k.width_px + u) as usize] = if on { 0.45 } else { 0.5 };
                }
            }
            let mut syn = GgCnnSynthesizer::new(GgCnn::shipped().unwrap());
            syn.focus(&Focus {
                image_px: Some(Point2::new(319.5, 239.5)),
                range_m: Some(0.45),
                ..Focus::default()
            });
            assert_eq!(syn.crop.rotations_rad().len(), 2);
            let maps = syn.grasp_maps(&depth, &k).unwrap();
            // Recompute the chosen view alone: its raw outputs are what `last_raw` holds.
            let c = maps.crop;
            chosen.push(c.rotation_rad);
            let w = ViewWindow {
                centre_px: c.map_to_image(149.5, 149.5),
                side_px: c.size_px as f64,
                background_m: 0.5,
                rotation_rad: c.rotation_rad,
            };
            let pre = preprocess_window(&depth, &w, &syn.preprocess).unwrap();
            assert_eq!(pre.crop, c);
            let raw = GgCnn::shipped().unwrap().forward(&pre.input).unwrap();
            assert_eq!(syn.last_raw().pos, raw.pos, "beta {beta}");
            assert_eq!(syn.last_raw().sin, raw.sin, "beta {beta}");
        }
        // Both views won somewhere, so both orders of the buffers were exercised.
        assert!(
            chosen.contains(&0.0) && chosen.iter().any(|&r| r > 0.0),
            "{chosen:?}"
        );
    }
}
