//! Errors a backend reports. Each says what failed in words a user can act on.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum HalError {
    /// The device did not answer or the link dropped (network, USB).
    #[error("communication with {device} failed: {detail}")]
    Communication {
        device: &'static str,
        detail: String,
    },
    /// The arm stopped itself (reflex, limit violation, external stop).
    #[error("arm fault: {0}")]
    ArmFault(crate::arm::ArmFault),
    /// The arm stopped itself during a motion; `detail` is the robot's account in words.
    #[error("arm stopped ({fault}): {detail}")]
    ArmStopped {
        fault: crate::arm::ArmFault,
        detail: String,
    },
    /// The camera delivered no frame for longer than allowed.
    #[error("camera delivered no frame for {silent_s:.3} s")]
    CameraSilent { silent_s: f64 },
    /// A request the device cannot honour (unsupported mode, width out of range, ...).
    #[error("invalid request to {device}: {detail}")]
    InvalidRequest {
        device: &'static str,
        detail: String,
    },
}
