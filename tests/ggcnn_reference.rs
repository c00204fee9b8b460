//! The Rust GG-CNN against TensorFlow 2.15 on the three reference cases shipped with the
//! weights: raw head outputs must agree to max |Δ| ≤ 1e-4.
//!
//! The weights are not part of the repository: they are looked up in `$VSGRASP_GGCNN_DIR`, or
//! `<project root>/../shared/models/ggcnn/`. Without them the tests print why and pass.

use hal::DepthImage;
use safetensors::SafeTensors;
use std::path::PathBuf;
use vsgrasp::grasp::ggcnn::{GgCnn, INPUT_SIZE};
use vsgrasp::grasp::preprocess::{preprocess, PreprocessConfig};

fn model_dir() -> Option<PathBuf> {
    let dir = match std::env::var_os("VSGRASP_GGCNN_DIR") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/models/ggcnn"),
    };
    let ok = dir.join("ggcnn_epoch_29_weights.safetensors").is_file()
        && dir.join("ggcnn_reference_shared.safetensors").is_file();
    if !ok {
        println!(
            "SKIPPED: GG-CNN weights/reference not found in {} (set VSGRASP_GGCNN_DIR)",
            dir.display()
        );
    }
    ok.then_some(dir)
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

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn raw_outputs_match_tensorflow() {
    let Some(dir) = model_dir() else { return };
    let mut net = GgCnn::load(&dir.join("ggcnn_epoch_29_weights.safetensors")).unwrap();
    let bytes = std::fs::read(dir.join("ggcnn_reference_shared.safetensors")).unwrap();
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
    let Some(dir) = model_dir() else { return };
    let bytes = std::fs::read(dir.join("ggcnn_reference_shared.safetensors")).unwrap();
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
