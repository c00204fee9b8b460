//! Why the network could not be loaded or run.

use thiserror::Error;

/// A weights file that does not hold GG-CNN, or an input the network cannot take.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GgCnnError {
    #[error("cannot read weights file {path}: {detail}")]
    WeightsFile { path: String, detail: String },
    #[error("weights file has no tensor named `{name}`")]
    MissingTensor { name: String },
    #[error(
        "weights tensor `{name}` has shape {got:?} and dtype {dtype}, expected F32 {expected:?}"
    )]
    WrongShape {
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
        dtype: String,
    },
    #[error("invalid input: {0}")]
    InvalidInput(String),
}
