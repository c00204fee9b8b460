//! The 1 kHz command path between the 30 Hz controller and the arm.
//!
//! The controller publishes a target twist into a lock-free single-producer/single-consumer
//! queue ([`mailbox`]); every command tick the [`shaper`] takes the newest target, applies the
//! watchdog, the workspace box and table floor, the continuity filter and the Panda's rate
//! limits, and produces the arm command. Nothing on this path allocates or blocks.

pub mod mailbox;
pub mod shaper;
pub mod state_ring;

pub use mailbox::{Mailbox, TimedTwist};
pub use shaper::{CommandShaper, JointStreamLimits, ShaperConfig, ShaperStatus, Workspace};
pub use state_ring::{StateRing, StateSample};
