//! Perception: grasp synthesis on depth images (§III-A.1: GG-CNN or the antipodal detector,
//! and the grasp tracker), point features Θ (eq. (3)) and their robust matching
//! (§III-B.3), and the binary blob features of Experiment 1.
#![allow(non_snake_case)] // frames in names: `cam_T_g`, `cam_P_s`

pub mod blobs;
pub mod features;
pub mod grasp;
pub mod matching;
pub mod synthetic;
pub mod tracker;

use std::time::Instant;

use thiserror::Error;

/// Why a perception call produced no result. Empty results (no features, no matches) are not
/// errors; these are.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PerceptionError {
    #[error("invalid input: {0}")]
    InvalidInput(String),
    #[error("OpenCV: {0}")]
    OpenCv(String),
}

impl From<opencv::Error> for PerceptionError {
    fn from(e: opencv::Error) -> Self {
        PerceptionError::OpenCv(e.to_string())
    }
}

/// Milliseconds elapsed since `t` (for the per-stage timings perception reports).
pub fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The median (the mean of the middle two of an even count); None when empty.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}
