//! The Rust GG-CNN against TensorFlow 2.15 on the three reference cases shipped with the
//! weights: raw head outputs must agree to max |Δ| ≤ 1e-4; pre-processing must reproduce the
//! reference inputs; and end to end, a thin bar must be grasped across (angle convention).
//!
//! The weights are the ones shipped in `models/ggcnn/` (compiled in); the TensorFlow outputs are
//! read from `$VSGRASP_GGCNN_DIR`, or `<project root>/../shared/models/ggcnn/`. A missing
//! reference file fails the tests: they check the network, and cannot pass without it.

use ggcnn::{GgCnn, INPUT_SIZE};
use hal::DepthImage;
use perception::grasp::preprocess::{preprocess, PreprocessConfig};
use safetensors::SafeTensors;
use std::path::PathBuf;

/// The bytes of the TensorFlow reference file.
fn reference_bytes() -> Vec<u8> {
    let dir = match std::env::var_os("VSGRASP_GGCNN_DIR") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/models/ggcnn"),
    };
    let path = dir.join("ggcnn_reference_shared.safetensors");
    std::fs::read(&path).unwrap_or_else(|e| {
        panic!(
            "the TensorFlow reference outputs {} are needed ({e}); set VSGRASP_GGCNN_DIR to the \
             folder that holds ggcnn_reference_shared.safetensors",
            path.display()
        )
    })
}

fn tensor(st: &SafeTensors, name: &str) -> Vec<f32> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|_| panic!("reference file lacks {name}"));
    assert_eq!(t.shape(), [INPUT_SIZE, INPUT_SIZE], "{name}");
    t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// Largest |a − b|; infinite where either is NaN (`f32::max` alone would skip it) or where
/// the lengths differ.
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .map(|d| if d.is_nan() { f32::INFINITY } else { d })
        .fold(0.0, f32::max)
}

#[test]
fn raw_outputs_match_tensorflow() {
    let mut net = GgCnn::shipped().unwrap();
    let bytes = reference_bytes();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for case in 0..3 {
        let input = tensor(&st, &format!("case{case}_input"));
        let raw = net.forward(&input).unwrap();
        for (head, got) in [
            ("pos", &raw.pos),
            ("cos", &raw.cos),
            ("sin", &raw.sin),
            ("width", &raw.width),
        ] {
            let want = tensor(&st, &format!("case{case}_{head}"));
            let d = max_abs_diff(got, &want);
            println!("case{case} {head}: max |Δ| = {d:.3e}");
            assert!(d <= 1e-4, "case{case} {head}: max |Δ| = {d:e} > 1e-4");
        }
    }
}

#[test]
fn preprocessing_reproduces_the_reference_input() {
    let bytes = reference_bytes();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for case in 0..3 {
        let depth = DepthImage {
            width: INPUT_SIZE as u32,
            height: INPUT_SIZE as u32,
            data_m: tensor(&st, &format!("case{case}_depth_m")),
        };
        let want = tensor(&st, &format!("case{case}_input"));
        let pre = preprocess(&depth, &PreprocessConfig::default()).unwrap();
        let d = max_abs_diff(&pre.input, &want);
        println!("case{case} input: max |Δ| = {d:.3e}");
        assert!(d <= 1e-5, "case{case} input: max |Δ| = {d:e}");
    }
}

/// End to end through pre-processing, network and post-processing: a 140 × 24 mm bar on a
/// table seen from 0.5 m at six orientations. GG-CNN must grasp the bar across it, which also
/// pins down the angle convention of `Grasp::theta_rad`: a bar along camera direction
/// (cos β, sin β) needs the jaw along (−sin β, cos β), i.e. θ = atan2(−cos β, −sin β) (mod π).
#[test]
fn thin_bar_is_grasped_across_at_every_orientation() {
    use hal::Intrinsics;
    use perception::grasp::{GgCnnSynthesizer, GraspSynthesizer};
    let k = Intrinsics::d415_640x480();
    let mut syn = GgCnnSynthesizer::new(GgCnn::shipped().unwrap());
    let (table_m, top_m, y0_m) = (0.5, 0.46, 0.06);
    for deg in [0.0f64, 30.0, 60.0, 90.0, 120.0, 150.0] {
        let b = deg.to_radians();
        let frame = |x: f64, y: f64| (x * b.cos() + y * b.sin(), -x * b.sin() + y * b.cos());
        let mut depth = DepthImage::new(k.width_px, k.height_px);
        for v in 0..k.height_px {
            for u in 0..k.width_px {
                let r = k.pixel_ray(u as f64, v as f64);
                let (along, across) = frame(r.x * top_m, r.y * top_m - y0_m);
                let on = along.abs() < 0.07 && across.abs() < 0.012;
                depth.data_m[(v * k.width_px + u) as usize] =
                    if on { top_m } else { table_m } as f32;
            }
        }
        let (_, g) = syn.synthesize(&depth, &k).unwrap();
        let want = (-b.cos()).atan2(-b.sin());
        let d = (g.theta_rad - want).rem_euclid(std::f64::consts::PI);
        let err_deg = d.min(std::f64::consts::PI - d).to_degrees();
        let (along, across) = frame(g.cam_P_s.x, g.cam_P_s.y - y0_m);
        println!("bar at {deg:5.1}°: θ {:+6.1}°, error {err_deg:4.1}°, centre ({along:+.3}, {across:+.3}) m", g.theta_rad.to_degrees());
        assert!(
            err_deg <= 25.0,
            "bar at {deg}°: jaw {err_deg:.1}° off the bar's normal"
        );
        assert!(
            along.abs() < 0.07 && across.abs() < 0.012,
            "bar at {deg}°: grasp centre off the bar"
        );
    }
}
