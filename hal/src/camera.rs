//! An RGB-D camera delivering aligned colour + depth pairs.

use crate::{DepthImage, HalError, Intrinsics, RgbImage};

/// One aligned pair: depth registered to the colour image, both with `intrinsics`.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub color: RgbImage,
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    /// When the exposure happened, on the same clock as the arm state.
    pub capture_time_s: f64,
    /// Counts frames delivered by the device; a gap means dropped frames.
    pub frame_index: u64,
}

impl RgbdFrame {
    /// Checks sizes agree, so downstream code can index without bounds surprises.
    pub fn validate(&self) -> Result<(), String> {
        let (w, h) = (self.intrinsics.width_px, self.intrinsics.height_px);
        if self.color.width != w || self.color.height != h {
            return Err(format!(
                "colour image is {}x{}, intrinsics say {w}x{h}",
                self.color.width, self.color.height
            ));
        }
        if self.depth.width != w || self.depth.height != h {
            return Err(format!(
                "depth image is {}x{}, intrinsics say {w}x{h}",
                self.depth.width, self.depth.height
            ));
        }
        if self.color.data.len() != (w * h * 3) as usize
            || self.depth.data_m.len() != (w * h) as usize
        {
            return Err("image buffer length does not match its size".into());
        }
        self.intrinsics.validate()
    }
}

pub trait RgbdCamera {
    fn intrinsics(&self) -> Intrinsics;
    /// The next frame if one has arrived since the last call; never blocks.
    fn poll_frame(&mut self) -> Result<Option<RgbdFrame>, HalError>;
}
