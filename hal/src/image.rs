//! Plain image buffers, row-major, top-left origin.

/// 8-bit RGB image, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; (width * height * 3) as usize],
        }
    }

    pub fn pixel(&self, u: u32, v: u32) -> [u8; 3] {
        let i = ((v * self.width + u) * 3) as usize;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Luminance (ITU-R BT.601), what feature detectors see.
    pub fn to_gray(&self) -> Vec<u8> {
        self.data
            .chunks_exact(3)
            .map(|p| {
                ((299 * p[0] as u32 + 587 * p[1] as u32 + 114 * p[2] as u32 + 500) / 1000) as u8
            })
            .collect()
    }
}

/// Depth in metres along the optical axis (Z, not ray length); `NaN` where the sensor has no
/// valid measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data_m: Vec<f32>,
}

impl DepthImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data_m: vec![f32::NAN; (width * height) as usize],
        }
    }

    pub fn at(&self, u: u32, v: u32) -> f32 {
        self.data_m[(v * self.width + u) as usize]
    }

    /// Share of pixels without valid depth (NaN, infinite or non-positive).
    pub fn invalid_fraction(&self) -> f64 {
        if self.data_m.is_empty() {
            return 1.0;
        }
        let bad = self
            .data_m
            .iter()
            .filter(|d| !(d.is_finite() && **d > 0.0))
            .count();
        bad as f64 / self.data_m.len() as f64
    }
}
