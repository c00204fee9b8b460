//! Everything that can go wrong while calibrating or loading a calibration, each variant saying
//! what failed and what to do about it.

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum CalibrationError {
    /// A setting is out of its valid range.
    #[error("invalid calibration setting: {0}")]
    InvalidConfig(String),
    /// The image or camera data handed in is unusable (wrong size, bad intrinsics).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// OpenCV reported an error.
    #[error("OpenCV {operation} failed: {detail}")]
    OpenCv {
        operation: &'static str,
        detail: String,
    },
    /// The chessboard was not found or its pose could not be trusted.
    #[error("target: {0}")]
    Target(String),
    /// No usable pose plan (the target is out of reach, too few reachable poses).
    #[error("pose plan: {0}")]
    Plan(String),
    /// The arm or camera failed while capturing.
    #[error("hardware: {0}")]
    Hal(#[from] hal::HalError),
    /// A motion or capture step did not complete.
    #[error("capture: {0}")]
    Capture(String),
    /// Too few or degenerate views for a solution.
    #[error("solve: {0}")]
    Solve(String),
    /// Reading or writing a calibration file failed at the file-system level.
    #[error("{path}: {detail}")]
    Io { path: PathBuf, detail: String },
    /// A calibration file is malformed: the message names the field and the fix.
    #[error("{path}: {detail}")]
    File { path: PathBuf, detail: String },
}

impl CalibrationError {
    pub(crate) fn opencv(operation: &'static str, e: opencv::Error) -> Self {
        CalibrationError::OpenCv {
            operation,
            detail: e.to_string(),
        }
    }
}
