//! Perception: point features Θ (eq. eq:features) and their robust matching (§III-B.3), and the
//! binary blob features of Experiment 1.

pub mod blobs;
pub mod features;
pub mod matching;
pub mod synthetic;
pub mod tracker;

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
