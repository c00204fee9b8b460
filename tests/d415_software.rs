//! The D415 backend's frame path against librealsense's own software device: frames rendered by
//! `sim_hal` are injected as colour RGB8 and depth Z16 streams, read back through
//! librealsense, converted by the backend and compared exactly. Also the no-camera errors.
//! Needs librealsense2 (`eval "$(scripts/realsense_peer.sh env)"`); release builds only
//! (realsense-rust's debug-only size check rejects software-device frames).
#![cfg(feature = "d415")]

use hal::d415_backend::realsense_rust::frame::{ColorFrame, DepthFrame, FrameEx};
use hal::d415_backend::realsense_sys as sys;
use hal::d415_backend::{hal_frame, intrinsics_of, D415Camera};
use hal::{HalError, Intrinsics};
use sim_hal::{SimConfig, SimWorld};
use std::ffi::{c_char, c_int, c_void, CStr};
use std::ptr::{null_mut, NonNull};

// The software-device part of librealsense's C API (rs_internal.h), not in realsense-sys.
#[repr(C)]
struct Rs2VideoStream {
    kind: sys::rs2_stream,
    index: c_int,
    uid: c_int,
    width: c_int,
    height: c_int,
    fps: c_int,
    bpp: c_int,
    fmt: sys::rs2_format,
    intrinsics: sys::rs2_intrinsics,
}

#[repr(C)]
struct Rs2SoftwareVideoFrame {
    pixels: *mut c_void,
    deleter: Option<unsafe extern "C" fn(*mut c_void)>,
    stride: c_int,
    bpp: c_int,
    timestamp: sys::rs2_time_t,
    domain: sys::rs2_timestamp_domain,
    frame_number: c_int,
    profile: *const sys::rs2_stream_profile,
    depth_units: f32,
}

unsafe extern "C" {
    fn rs2_create_software_device(error: *mut *mut sys::rs2_error) -> *mut sys::rs2_device;
    fn rs2_software_device_add_sensor(
        dev: *mut sys::rs2_device,
        name: *const c_char,
        error: *mut *mut sys::rs2_error,
    ) -> *mut sys::rs2_sensor;
    fn rs2_software_sensor_add_video_stream(
        sensor: *mut sys::rs2_sensor,
        stream: Rs2VideoStream,
        error: *mut *mut sys::rs2_error,
    ) -> *mut sys::rs2_stream_profile;
    fn rs2_software_sensor_on_video_frame(
        sensor: *mut sys::rs2_sensor,
        frame: Rs2SoftwareVideoFrame,
        error: *mut *mut sys::rs2_error,
    ) -> c_int;
    fn rs2_software_sensor_add_read_only_option(
        sensor: *mut sys::rs2_sensor,
        option: sys::rs2_option,
        val: f32,
        error: *mut *mut sys::rs2_error,
    );
}

/// The pixels stay owned by the test, alive until the frames are dropped.
unsafe extern "C" fn keep(_: *mut c_void) {}

fn check(err: *mut sys::rs2_error, what: &str) {
    if !err.is_null() {
        let msg = unsafe { CStr::from_ptr(sys::rs2_get_error_message(err)) };
        panic!("{what}: {}", msg.to_string_lossy());
    }
}

fn rs_intrinsics(k: &Intrinsics) -> sys::rs2_intrinsics {
    sys::rs2_intrinsics {
        width: k.width_px as c_int,
        height: k.height_px as c_int,
        ppx: k.cx_px as f32,
        ppy: k.cy_px as f32,
        fx: k.fx_px as f32,
        fy: k.fy_px as f32,
        model: sys::rs2_distortion_RS2_DISTORTION_NONE,
        coeffs: [0.0; 5],
    }
}

/// One software sensor with one video stream, started into its own frame queue.
struct SoftStream {
    sensor: *mut sys::rs2_sensor,
    profile: *mut sys::rs2_stream_profile,
    queue: *mut sys::rs2_frame_queue,
}

fn soft_stream(
    dev: *mut sys::rs2_device,
    name: &CStr,
    kind: sys::rs2_stream,
    fmt: sys::rs2_format,
    k: &Intrinsics,
    depth_units: Option<f32>,
) -> SoftStream {
    let bpp = if fmt == sys::rs2_format_RS2_FORMAT_Z16 {
        2
    } else {
        3
    };
    let uid = kind as c_int;
    let mut err = null_mut();
    unsafe {
        let sensor = rs2_software_device_add_sensor(dev, name.as_ptr(), &mut err);
        check(err, "add sensor");
        if let Some(u) = depth_units {
            rs2_software_sensor_add_read_only_option(
                sensor,
                sys::rs2_option_RS2_OPTION_DEPTH_UNITS,
                u,
                &mut err,
            );
            check(err, "depth units option");
        }
        let profile = rs2_software_sensor_add_video_stream(
            sensor,
            Rs2VideoStream {
                kind,
                index: 0,
                uid,
                width: k.width_px as c_int,
                height: k.height_px as c_int,
                fps: 30,
                bpp,
                fmt,
                intrinsics: rs_intrinsics(k),
            },
            &mut err,
        );
        check(err, "add stream");
        sys::rs2_open(sensor, profile, &mut err);
        check(err, "open");
        let queue = sys::rs2_create_frame_queue(4, &mut err);
        check(err, "frame queue");
        sys::rs2_start_queue(sensor, queue, &mut err);
        check(err, "start");
        SoftStream {
            sensor,
            profile,
            queue,
        }
    }
}

impl SoftStream {
    /// Inject `pixels` and read the frame back through librealsense.
    fn roundtrip(
        &self,
        pixels: &mut [u8],
        stride: usize,
        bpp: c_int,
        t_ms: f64,
        n: c_int,
        units: f32,
    ) -> NonNull<sys::rs2_frame> {
        let mut err = null_mut();
        unsafe {
            rs2_software_sensor_on_video_frame(
                self.sensor,
                Rs2SoftwareVideoFrame {
                    pixels: pixels.as_mut_ptr().cast(),
                    deleter: Some(keep),
                    stride: stride as c_int,
                    bpp,
                    timestamp: t_ms,
                    domain: sys::rs2_timestamp_domain_RS2_TIMESTAMP_DOMAIN_SYSTEM_TIME,
                    frame_number: n,
                    profile: self.profile,
                    depth_units: units,
                },
                &mut err,
            );
            check(err, "inject frame");
            let f = sys::rs2_wait_for_frame(self.queue, 5000, &mut err);
            check(err, "read frame back");
            NonNull::new(f).expect("a frame")
        }
    }
}

#[test]
fn sim_frames_pass_through_librealsense_and_the_backend_exactly() {
    let world = SimWorld::new(SimConfig::default()).unwrap();
    let k = SimConfig::default().intrinsics;
    let mut view = world.render_view(&world.camera_above_object(0.40));
    // The noise-free render has depth everywhere; blank the left band as a D415 does (no
    // stereo overlap there), so the 0 → NaN path is exercised.
    for row in view.depth.data_m.chunks_exact_mut(k.width_px as usize) {
        row[..40].fill(f32::NAN);
    }
    let w = k.width_px as usize;
    let units = 0.001f32;
    // What the D415 would send: RGB8 bytes and depth counts (0 where there is no depth).
    let mut rgb = view.color.data.clone();
    let counts: Vec<u16> = view
        .depth
        .data_m
        .iter()
        .map(|d| {
            if d.is_finite() && *d > 0.0 {
                (d / units).round() as u16
            } else {
                0
            }
        })
        .collect();
    let mut z16: Vec<u8> = counts.iter().flat_map(|c| c.to_le_bytes()).collect();
    assert!(counts.contains(&0) && counts.iter().any(|&c| c > 0));

    let mut err = null_mut();
    let dev = unsafe { rs2_create_software_device(&mut err) };
    check(err, "software device");
    let color = soft_stream(
        dev,
        c"Color",
        sys::rs2_stream_RS2_STREAM_COLOR,
        sys::rs2_format_RS2_FORMAT_RGB8,
        &k,
        None,
    );
    let depth = soft_stream(
        dev,
        c"Stereo Module",
        sys::rs2_stream_RS2_STREAM_DEPTH,
        sys::rs2_format_RS2_FORMAT_Z16,
        &k,
        Some(units),
    );
    let c_raw = color.roundtrip(&mut rgb, w * 3, 3, 1234.5, 7, 0.0);
    let d_raw = depth.roundtrip(&mut z16, w * 2, 2, 1234.5, 7, units);
    let c_frame = ColorFrame::try_from(c_raw).expect("colour frame");
    let d_frame = DepthFrame::try_from(d_raw).expect("depth frame");
    let scale = d_frame.depth_units().expect("depth units");
    assert_eq!(scale, units);
    let got_k = intrinsics_of(&c_frame.stream_profile().intrinsics().unwrap());
    let frame = hal_frame(&c_frame, &d_frame, got_k, scale).unwrap();
    frame.validate().unwrap();
    // Intrinsics as the device reports them (f32 on the wire).
    assert_eq!(got_k.width_px, k.width_px);
    assert!((got_k.fx_px - k.fx_px).abs() < 1e-4 && (got_k.cy_px - k.cy_px).abs() < 1e-4);
    assert_eq!(
        frame.color, view.color,
        "colour must come back byte for byte"
    );
    for (i, (&c, &d)) in counts.iter().zip(frame.depth.data_m.iter()).enumerate() {
        if c == 0 {
            assert!(d.is_nan(), "pixel {i}: 0 must become NaN, got {d}");
        } else {
            assert_eq!(d, c as f32 * units, "pixel {i}");
            let truth = view.depth.data_m[i];
            assert!(
                (d - truth).abs() <= 0.0005 + 1e-6,
                "pixel {i}: {d} vs {truth}"
            );
        }
    }
    assert_eq!(frame.frame_index, 7);
    assert!((frame.capture_time_s - 1.2345).abs() < 1e-9);
    drop((c_frame, d_frame));
    unsafe {
        for s in [&color, &depth] {
            sys::rs2_stop(s.sensor, &mut err);
            sys::rs2_close(s.sensor, &mut err);
            sys::rs2_delete_frame_queue(s.queue);
        }
        sys::rs2_delete_device(dev);
    }
}

#[test]
fn without_a_camera_open_says_so_and_how_to_fix_it() {
    for serial in [None, Some("012345678901")] {
        match D415Camera::open(serial) {
            Err(HalError::Communication { detail, .. }) => {
                assert!(detail.contains("no RealSense camera found"), "{detail}");
                assert!(detail.contains("USB 3"), "{detail}");
            }
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("a camera is attached; this test expects none"),
        }
    }
}
