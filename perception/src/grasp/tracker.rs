//! Grasp tracking across frames (paper §III-A.1: "the next G* is defined as the closest local
//! maximum around G_p"), as the authors' closed-loop controller does it: with the gripper
//! higher than ~0.34 m above the table take the global maximum of Q; lower, take the local
//! maxima of Q (at least 10 map px apart, above 0.1, the 3 best) and keep the one nearest the
//! previous grasp point, the previous point itself smoothed as 0.25 new + 0.75 old.
//!
//! The previous point is kept in image pixels: a window that follows the grasp and changes its
//! size with the range (GG-CNN's metric crop) moves the maps under it from frame to frame.

use super::preprocess::mat_from;
use super::{Grasp, GraspError, GraspMaps};
use hal::Intrinsics;
use nalgebra::Point2;
use opencv::core::{Mat, Point, Scalar, BORDER_REPLICATE, CV_8U};
use opencv::imgproc;
use opencv::prelude::*;

/// Tracker parameters; the defaults are the authors'.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// With the gripper (TCP) higher than this above the table take the global maximum;
    /// lower, track local maxima (m).
    pub switch_height_m: f64,
    /// Peaks closer than this (Chebyshev distance, map px) to a stronger one are dropped.
    pub min_distance_px: usize,
    /// Only peaks with Q strictly above this count.
    pub threshold: f32,
    /// At most this many peaks are considered.
    pub num_peaks: usize,
    /// Weight of the new grasp point in the smoothed previous point.
    pub new_weight: f64,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            switch_height_m: 0.34,
            min_distance_px: 10,
            threshold: 0.1,
            num_peaks: 3,
            new_weight: 0.25,
        }
    }
}

/// Local maxima of a `size`×`size` map with `skimage.feature.peak_local_max` semantics: a
/// pixel equal to the maximum of its (2d+1)² neighbourhood, above `threshold`, at least `d`
/// from the border; strongest first, each at Chebyshev distance > `d` from every stronger kept
/// peak; at most `num_peaks`. Returns (column, row) pairs.
pub fn local_maxima(
    q: &[f32],
    size: usize,
    min_distance_px: usize,
    threshold: f32,
    num_peaks: usize,
) -> Result<Vec<(usize, usize)>, GraspError> {
    if q.len() != size * size {
        return Err(GraspError::InvalidInput(format!(
            "quality map has {} values, expected {size}x{size}",
            q.len()
        )));
    }
    let d = min_distance_px;
    if size <= 2 * d || q.iter().all(|&v| v == q[0]) {
        return Ok(Vec::new());
    }
    let side = 2 * d as i32 + 1;
    let kernel = Mat::new_rows_cols_with_default(side, side, CV_8U, Scalar::all(1.0))
        .map_err(GraspError::opencv("peak kernel"))?;
    let src = mat_from(size, size, q)?;
    let mut maxed = Mat::default();
    imgproc::dilate(
        &src,
        &mut maxed,
        &kernel,
        Point::new(-1, -1),
        1,
        BORDER_REPLICATE,
        Scalar::default(),
    )
    .map_err(GraspError::opencv("max filter"))?;
    let maxed = maxed
        .data_typed::<f32>()
        .map_err(GraspError::opencv("max filter"))?;
    let mut cands: Vec<(f32, usize, usize)> = Vec::new();
    for r in d..size - d {
        for c in d..size - d {
            let v = q[r * size + c];
            if v > threshold && v == maxed[r * size + c] {
                cands.push((v, c, r));
            }
        }
    }
    // Strongest first; ties in row-major order, as a stable sort of the scan gives.
    cands.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut kept: Vec<(usize, usize)> = Vec::new();
    for (_, c, r) in cands {
        if kept.len() == num_peaks {
            break;
        }
        if kept
            .iter()
            .all(|&(kc, kr)| kc.abs_diff(c).max(kr.abs_diff(r)) > d)
        {
            kept.push((c, r));
        }
    }
    Ok(kept)
}

/// Keeps the grasp point from frame to frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspTracker {
    pub config: TrackerConfig,
    /// The smoothed previous grasp point G_p in image pixels.
    prev_px: Option<Point2<f64>>,
}

impl GraspTracker {
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            config,
            prev_px: None,
        }
    }

    /// Forget the previous grasp (e.g. when a new approach starts).
    pub fn reset(&mut self) {
        self.prev_px = None;
    }

    /// The smoothed previous grasp point in image pixels, if any.
    pub fn previous_px(&self) -> Option<Point2<f64>> {
        self.prev_px
    }

    /// The map pixel to grasp in this frame. `tcp_height_m` is the gripper's height above the
    /// table. `None` when, low down, no local maximum passes the threshold; the previous point
    /// is then kept.
    pub fn select(
        &mut self,
        maps: &GraspMaps,
        tcp_height_m: f64,
    ) -> Result<Option<(usize, usize)>, GraspError> {
        let image = |(c, r): (usize, usize)| maps.crop.map_to_image(c as f64, r as f64);
        let prev = match self.prev_px {
            Some(p) if tcp_height_m <= self.config.switch_height_m => p,
            _ => {
                let best = maps.argmax_quality();
                self.prev_px = best.map(image);
                return Ok(best);
            }
        };
        let cfg = &self.config;
        let peaks = local_maxima(
            &maps.quality,
            maps.size,
            cfg.min_distance_px,
            cfg.threshold,
            cfg.num_peaks,
        )?;
        let dist2 = |&p: &(usize, usize)| (image(p) - prev).norm_squared();
        let Some(&best) = peaks.iter().min_by(|a, b| dist2(a).total_cmp(&dist2(b))) else {
            return Ok(None);
        };
        let new = image(best);
        self.prev_px = Some(Point2::from(
            new.coords * cfg.new_weight + prev.coords * (1.0 - cfg.new_weight),
        ));
        Ok(Some(best))
    }

    /// [`GraspTracker::select`] among the peaks `fits` accepts (e.g. those the hand fits over):
    /// far up, the strongest of the `candidates` strongest peaks it accepts; low down, the one
    /// nearest the previous point of the peaks it accepts. Where it accepts none, `select`'s
    /// choice.
    pub fn select_fitting(
        &mut self,
        maps: &GraspMaps,
        tcp_height_m: f64,
        candidates: usize,
        mut fits: impl FnMut((usize, usize)) -> bool,
    ) -> Result<Option<(usize, usize)>, GraspError> {
        let image = |(c, r): (usize, usize)| maps.crop.map_to_image(c as f64, r as f64);
        let cfg = self.config;
        let near = self.prev_px.filter(|_| tcp_height_m <= cfg.switch_height_m);
        let mut peaks = local_maxima(
            &maps.quality,
            maps.size,
            cfg.min_distance_px,
            cfg.threshold,
            if near.is_some() {
                cfg.num_peaks
            } else {
                candidates
            },
        )?;
        if let Some(prev) = near {
            let dist2 = |&p: &(usize, usize)| (image(p) - prev).norm_squared();
            peaks.sort_by(|a, b| dist2(a).total_cmp(&dist2(b)));
        }
        let Some(best) = peaks.into_iter().find(|&p| fits(p)) else {
            return self.select(maps, tcp_height_m);
        };
        let new = image(best);
        self.prev_px = Some(match near {
            Some(prev) => {
                Point2::from(new.coords * cfg.new_weight + prev.coords * (1.0 - cfg.new_weight))
            }
            None => new,
        });
        Ok(Some(best))
    }

    /// [`GraspTracker::select_fitting`] lifted to a [`Grasp`]; `fits` sees each candidate's.
    pub fn track_fitting(
        &mut self,
        maps: &GraspMaps,
        intrinsics: &Intrinsics,
        tcp_height_m: f64,
        candidates: usize,
        mut fits: impl FnMut(&Grasp) -> bool,
    ) -> Result<Option<Grasp>, GraspError> {
        let pick = self.select_fitting(maps, tcp_height_m, candidates, |(c, r)| {
            maps.grasp_at(c, r, intrinsics).is_ok_and(|g| fits(&g))
        })?;
        match pick {
            Some((c, r)) => maps.grasp_at(c, r, intrinsics).map(Some),
            None => Ok(None),
        }
    }

    /// [`GraspTracker::select`] lifted to a [`Grasp`].
    pub fn track(
        &mut self,
        maps: &GraspMaps,
        intrinsics: &Intrinsics,
        tcp_height_m: f64,
    ) -> Result<Option<Grasp>, GraspError> {
        match self.select(maps, tcp_height_m)? {
            Some((c, r)) => maps.grasp_at(c, r, intrinsics).map(Some),
            None => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::CropWindow;

    const N: usize = 300;

    /// Maps whose Q is two Gaussian blobs of the given heights at the given (column, row).
    fn two_peaks(a: ((f64, f64), f64), b: ((f64, f64), f64)) -> GraspMaps {
        let mut quality = vec![0.0f32; N * N];
        for r in 0..N {
            for c in 0..N {
                let blob = |((pc, pr), h): ((f64, f64), f64)| {
                    h * (-((c as f64 - pc).powi(2) + (r as f64 - pr).powi(2))
                        / (2.0 * 12.0f64.powi(2)))
                    .exp()
                };
                quality[r * N + c] = blob(a).max(blob(b)) as f32;
            }
        }
        GraspMaps {
            size: N,
            crop: CropWindow {
                rotation_rad: 0.0,
                x0_px: 0,
                y0_px: 0,
                size_px: N as u32,
                out_size_px: N as u32,
            },
            quality,
            angle_rad: vec![0.0; N * N],
            width_px: vec![40.0; N * N],
            depth_m: vec![0.3; N * N],
        }
    }

    #[test]
    fn local_maxima_finds_blobs_in_order_and_respects_threshold() {
        let maps = two_peaks(((80.0, 150.0), 0.6), ((220.0, 140.0), 0.9));
        let p = local_maxima(&maps.quality, N, 10, 0.1, 3).unwrap();
        assert_eq!(p, vec![(220, 140), (80, 150)]);
        assert_eq!(
            local_maxima(&maps.quality, N, 10, 0.7, 3).unwrap(),
            vec![(220, 140)]
        );
        assert_eq!(
            local_maxima(&maps.quality, N, 10, 0.1, 1).unwrap(),
            vec![(220, 140)]
        );
        // A peak within min_distance of the border is excluded.
        let edge = two_peaks(((5.0, 150.0), 0.9), ((150.0, 150.0), 0.5));
        assert_eq!(
            local_maxima(&edge.quality, N, 10, 0.1, 3).unwrap(),
            vec![(150, 150)]
        );
        assert!(local_maxima(&[0.5; 16], 4, 1, 0.1, 3).unwrap().is_empty());
        assert!(local_maxima(&[0.5; 15], 4, 1, 0.1, 3).is_err());
    }

    #[test]
    fn tracker_stays_on_its_peak_when_a_similar_one_overtakes() {
        let a = (220.0, 140.0);
        let b = (80.0, 150.0);
        let mut t = GraspTracker::new(TrackerConfig::default());
        // Far away, B is the global maximum: the tracker takes it.
        let far = two_peaks((a, 0.78), (b, 0.80));
        assert_eq!(t.select(&far, 0.5).unwrap(), Some((80, 150)));
        // Close up, A is now slightly better; a fresh choice would switch, the tracker stays.
        let near = two_peaks((a, 0.80), (b, 0.79));
        assert_eq!(near.argmax_quality(), Some((220, 140)));
        for _ in 0..5 {
            assert_eq!(t.select(&near, 0.3).unwrap(), Some((80, 150)));
        }
        // Far again: back to the global maximum.
        assert_eq!(t.select(&near, 0.5).unwrap(), Some((220, 140)));
    }

    /// Far up, the strongest peak the filter accepts; low down, the nearest it accepts; when it
    /// accepts none, the unfiltered choice.
    #[test]
    fn the_filter_passes_over_refused_peaks() {
        let (a, b) = ((220.0, 140.0), (80.0, 150.0));
        let maps = two_peaks((a, 0.9), (b, 0.6));
        let mut t = GraspTracker::new(TrackerConfig::default());
        let not_a = |p: (usize, usize)| p != (220, 140);
        assert_eq!(
            t.select_fitting(&maps, 0.5, 10, not_a).unwrap(),
            Some((80, 150))
        );
        assert_eq!(t.previous_px(), Some(Point2::new(80.0, 150.0)));
        // Low down, the nearest peak (b) is refused: the accepted one, a, though farther.
        let not_b = |p: (usize, usize)| p != (80, 150);
        assert_eq!(
            t.select_fitting(&maps, 0.2, 10, not_b).unwrap(),
            Some((220, 140))
        );
        // Everything refused: what `select` picks (low down, the nearest to the smoothed
        // previous point).
        let mut plain = t.clone();
        let refused = t.select_fitting(&maps, 0.2, 10, |_| false).unwrap();
        assert_eq!(refused, plain.select(&maps, 0.2).unwrap());
        assert_eq!(t, plain);
    }

    #[test]
    fn tracking_is_in_image_pixels_when_the_window_moves() {
        let mut t = GraspTracker::new(TrackerConfig::default());
        let first = two_peaks(((100.0, 150.0), 0.9), ((200.0, 150.0), 0.85));
        assert_eq!(t.select(&first, 0.5).unwrap(), Some((100, 150)));
        // The window moved 60 image px right: the same two peaks now sit 60 map px further
        // left, and the other one is a little stronger. In map pixels the nearest peak to the
        // old (100, 150) would be the other object's; in the image it is the tracked one.
        let mut moved = two_peaks(((40.0, 150.0), 0.85), ((140.0, 150.0), 0.9));
        moved.crop.x0_px = 60;
        assert_eq!(t.select(&moved, 0.2).unwrap(), Some((40, 150)));
        assert_eq!(t.previous_px(), Some(Point2::new(100.0, 150.0)));
    }

    #[test]
    fn previous_point_is_smoothed_quarter_new() {
        let mut t = GraspTracker::new(TrackerConfig::default());
        let first = two_peaks(((100.0, 100.0), 0.9), ((250.0, 250.0), 0.2));
        t.select(&first, 1.0).unwrap();
        assert_eq!(t.previous_px(), Some(Point2::new(100.0, 100.0)));
        let moved = two_peaks(((108.0, 96.0), 0.9), ((250.0, 250.0), 0.2));
        assert_eq!(t.select(&moved, 0.2).unwrap(), Some((108, 96)));
        let p = t.previous_px().unwrap();
        assert!((p.x - 102.0).abs() < 1e-12 && (p.y - 99.0).abs() < 1e-12);
        // Nothing above threshold close up: no grasp, previous point kept.
        let weak = two_peaks(((100.0, 100.0), 0.05), ((250.0, 250.0), 0.05));
        assert_eq!(t.select(&weak, 0.2).unwrap(), None);
        assert_eq!(t.previous_px(), Some(p));
    }
}
