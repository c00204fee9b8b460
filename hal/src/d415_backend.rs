//! The Intel RealSense D415 through librealsense (`realsense-rust`, feature `d415`): colour
//! 640×480 RGB8 and depth 640×480 Z16 at 30 fps, depth aligned to colour, delivered as HAL
//! frames (depth in metres, 0 → NaN) with the device's colour intrinsics and depth scale.

/// The wrapped library and its raw C API, for what this backend does not wrap (software
/// devices, recording).
pub use realsense_rust;
pub use realsense_sys;

use crate::{DepthImage, HalError, Intrinsics, RgbImage, RgbdCamera, RgbdFrame};
use realsense_rust::config::Config;
use realsense_rust::context::Context;
use realsense_rust::frame::{ColorFrame, CompositeFrame, DepthFrame, FrameEx};
use realsense_rust::kind::{Rs2CameraInfo, Rs2Format, Rs2Option, Rs2StreamKind};
use realsense_rust::pipeline::{ActivePipeline, InactivePipeline};
use realsense_rust::processing_blocks::align::Align;
use std::collections::HashSet;
use std::task::Poll;

const CAM: &str = "RealSense D415";
/// Stream mode the controller is tuned for.
pub const WIDTH_PX: usize = 640;
pub const HEIGHT_PX: usize = 480;
pub const FPS: usize = 30;

/// A running D415: pipeline, align-to-colour block and the device's calibration.
pub struct D415Camera {
    pipeline: ActivePipeline,
    align: Align,
    intrinsics: Intrinsics,
    depth_scale_m: f32,
    serial: String,
}

fn comm(detail: String) -> HalError {
    HalError::Communication {
        device: CAM,
        detail,
    }
}

/// Serial numbers of the RealSense devices librealsense sees.
pub fn list_serials() -> Result<Vec<String>, HalError> {
    let ctx = Context::new().map_err(|e| comm(format!("could not create a context: {e}")))?;
    Ok(serials(&ctx))
}

fn serials(ctx: &Context) -> Vec<String> {
    ctx.query_devices(HashSet::new())
        .iter()
        .filter_map(|d| d.info(Rs2CameraInfo::SerialNumber))
        .map(|s| s.to_string_lossy().into_owned())
        .collect()
}

/// The HAL intrinsics of a stream profile's pinhole model.
pub fn intrinsics_of(i: &realsense_rust::base::Rs2Intrinsics) -> Intrinsics {
    Intrinsics {
        width_px: i.width() as u32,
        height_px: i.height() as u32,
        fx_px: i.fx() as f64,
        fy_px: i.fy() as f64,
        cx_px: i.ppx() as f64,
        cy_px: i.ppy() as f64,
    }
}

impl D415Camera {
    /// Open the camera with `serial` (or the only one attached) and start streaming.
    pub fn open(serial: Option<&str>) -> Result<Self, HalError> {
        let ctx = Context::new().map_err(|e| comm(format!("could not create a context: {e}")))?;
        let found = serials(&ctx);
        let serial = match (serial, found.as_slice()) {
            (_, []) => {
                return Err(comm(
                    "no RealSense camera found: plug the D415 into a USB 3 port and install \
                     librealsense's udev rules (99-realsense-libusb.rules)"
                        .to_string(),
                ))
            }
            (Some(s), f) if !f.iter().any(|x| x == s) => {
                return Err(HalError::InvalidRequest {
                    device: CAM,
                    detail: format!("no camera with serial {s}; attached: {}", f.join(", ")),
                })
            }
            (Some(s), _) => s.to_string(),
            (None, [only]) => only.clone(),
            (None, f) => {
                return Err(HalError::InvalidRequest {
                    device: CAM,
                    detail: format!(
                        "{} cameras attached ({}); choose one with --camera SERIAL",
                        f.len(),
                        f.join(", ")
                    ),
                })
            }
        };
        let mut config = Config::new();
        let cfg_err = |e: realsense_rust::config::ConfigurationError| {
            comm(format!("configuring the streams: {e}"))
        };
        config
            .enable_device_from_serial(&std::ffi::CString::new(serial.clone()).map_err(|_| {
                HalError::InvalidRequest {
                    device: CAM,
                    detail: "the serial contains a NUL byte".to_string(),
                }
            })?)
            .map_err(cfg_err)?
            .disable_all_streams()
            .map_err(cfg_err)?
            .enable_stream(
                Rs2StreamKind::Color,
                None,
                WIDTH_PX,
                HEIGHT_PX,
                Rs2Format::Rgb8,
                FPS,
            )
            .map_err(cfg_err)?
            .enable_stream(
                Rs2StreamKind::Depth,
                None,
                WIDTH_PX,
                HEIGHT_PX,
                Rs2Format::Z16,
                FPS,
            )
            .map_err(cfg_err)?;
        let pipeline = InactivePipeline::try_from(&ctx)
            .map_err(|e| comm(format!("could not create a pipeline: {e}")))?;
        if !pipeline.can_resolve(&config) {
            return Err(HalError::InvalidRequest {
                device: CAM,
                detail: format!(
                    "camera {serial} cannot stream colour {WIDTH_PX}x{HEIGHT_PX} RGB8 and depth \
                     {WIDTH_PX}x{HEIGHT_PX} Z16 at {FPS} fps; is it a D415 on USB 3 (USB 2 \
                     cannot carry both)?"
                ),
            });
        }
        let pipeline = pipeline
            .start(Some(config))
            .map_err(|e| comm(format!("starting camera {serial}: {e}")))?;
        let streams = pipeline.profile().streams();
        let color = streams
            .iter()
            .find(|s| s.kind() == Rs2StreamKind::Color)
            .ok_or_else(|| comm("the started pipeline has no colour stream".to_string()))?;
        let intrinsics = intrinsics_of(
            &color
                .intrinsics()
                .map_err(|e| comm(format!("reading the colour intrinsics: {e}")))?,
        );
        let depth_scale_m = pipeline
            .profile()
            .device()
            .sensors()
            .iter()
            .find_map(|s| s.get_option(Rs2Option::DepthUnits))
            .ok_or_else(|| comm("the camera reports no depth scale (depth units)".to_string()))?;
        let align = Align::new(Rs2StreamKind::Color, 1)
            .map_err(|e| comm(format!("creating the align-to-colour block: {e}")))?;
        Ok(Self {
            pipeline,
            align,
            intrinsics,
            depth_scale_m,
            serial,
        })
    }

    pub fn serial(&self) -> &str {
        &self.serial
    }

    /// Metres per depth count, as the device reports it (0.001 on a D415 by default).
    pub fn depth_scale_m(&self) -> f32 {
        self.depth_scale_m
    }
}

/// Convert an aligned colour/depth pair to a HAL frame: RGB8 bytes copied row by row (the
/// stride may pad rows), Z16 counts × `depth_scale_m` with 0 → NaN. The capture time is the
/// colour frame's timestamp (ms in librealsense, on the host clock with global time on).
pub fn hal_frame(
    color: &ColorFrame,
    depth: &DepthFrame,
    intrinsics: Intrinsics,
    depth_scale_m: f32,
) -> Result<RgbdFrame, HalError> {
    let (w, h) = (color.width(), color.height());
    if (depth.width(), depth.height()) != (w, h)
        || (w, h) != (intrinsics.width_px as usize, intrinsics.height_px as usize)
    {
        return Err(comm(format!(
            "colour {w}x{h} and depth {}x{} frames disagree with the {}x{} intrinsics; \
             is depth aligned to colour?",
            depth.width(),
            depth.height(),
            intrinsics.width_px,
            intrinsics.height_px
        )));
    }
    if color.bits_per_pixel() != 24 || depth.bits_per_pixel() != 16 {
        return Err(comm(format!(
            "unexpected pixel sizes: colour {} bits, depth {} bits (want RGB8 and Z16)",
            color.bits_per_pixel(),
            depth.bits_per_pixel()
        )));
    }
    // SAFETY: librealsense keeps `stride * height` bytes alive while the frame exists, and the
    // checks above fix the pixel layout.
    let color_bytes = unsafe {
        std::slice::from_raw_parts(
            color.get_data() as *const _ as *const u8,
            color.stride() * h,
        )
    };
    let depth_bytes = unsafe {
        std::slice::from_raw_parts(
            depth.get_data() as *const _ as *const u8,
            depth.stride() * h,
        )
    };
    let mut rgb = RgbImage::new(w as u32, h as u32);
    for (row, out) in color_bytes
        .chunks_exact(color.stride())
        .zip(rgb.data.chunks_exact_mut(w * 3))
    {
        out.copy_from_slice(&row[..w * 3]);
    }
    let mut d = DepthImage::new(w as u32, h as u32);
    for (row, out) in depth_bytes
        .chunks_exact(depth.stride())
        .zip(d.data_m.chunks_exact_mut(w))
    {
        for (px, o) in row.chunks_exact(2).zip(out.iter_mut()) {
            let counts = u16::from_le_bytes([px[0], px[1]]);
            *o = if counts == 0 {
                f32::NAN
            } else {
                counts as f32 * depth_scale_m
            };
        }
    }
    Ok(RgbdFrame {
        color: rgb,
        depth: d,
        intrinsics,
        capture_time_s: color.timestamp() / 1000.0,
        frame_index: color.frame_number(),
    })
}

/// Split a composite frame into its colour and depth frames.
pub fn color_and_depth(frames: &CompositeFrame) -> Result<(ColorFrame, DepthFrame), HalError> {
    let mut color = frames.frames_of_type::<ColorFrame>();
    let mut depth = frames.frames_of_type::<DepthFrame>();
    match (color.pop(), depth.pop()) {
        (Some(c), Some(d)) => Ok((c, d)),
        _ => Err(comm(
            "a frame set lacked colour or depth; the streams are out of sync".to_string(),
        )),
    }
}

impl RgbdCamera for D415Camera {
    fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    fn poll_frame(&mut self) -> Result<Option<RgbdFrame>, HalError> {
        match self.pipeline.poll() {
            Ok(Poll::Ready(frames)) => self
                .align
                .queue(frames)
                .map_err(|e| comm(format!("aligning depth to colour: {e}")))?,
            Ok(Poll::Pending) => {}
            Err(e) => return Err(comm(format!("camera {}: {e}", self.serial))),
        }
        match self.align.poll() {
            Ok(Poll::Ready(aligned)) => {
                let (c, d) = color_and_depth(&aligned)?;
                hal_frame(&c, &d, self.intrinsics, self.depth_scale_m).map(Some)
            }
            Ok(Poll::Pending) => Ok(None),
            Err(e) => Err(comm(format!("aligning depth to colour: {e}"))),
        }
    }
}
