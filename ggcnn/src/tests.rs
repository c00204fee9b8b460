use crate::heads::*;
use crate::im2col::*;
use crate::network::*;
use crate::network::{CONVT_LAYERS, CONV_LAYERS, HEADS};
use crate::tensor::*;
use crate::winograd::*;
use crate::winograd_conv::*;
use crate::GgCnnError;
use safetensors::Dtype;
use std::path::Path;

#[test]
fn same_padding_matches_tensorflow_rule() {
    // The GG-CNN sizes: 300 -> 100 -> 50 -> 25, and the transposed layers' forward views.
    assert_eq!(tf_same_padding(300, 9, 3), (100, 3));
    assert_eq!(tf_same_padding(100, 5, 2), (50, 1)); // total 3: 1 before, 2 after
    assert_eq!(tf_same_padding(50, 3, 2), (25, 0)); // total 1: all after
    assert_eq!(tf_same_padding(300, 2, 1), (300, 0)); // total 1: all after
    assert_eq!(tf_same_padding(7, 3, 2), (4, 1));
    assert_eq!(tf_same_padding(5, 1, 3), (2, 0));
}

/// Direct (textbook) convolution on zero-padded input, for checking the im2col path.
fn direct_conv(x: &Tensor, hwio: &[f32], bias: &[f32], cout: usize, k: usize, s: usize) -> Tensor {
    let (ho, py) = tf_same_padding(x.h, k, s);
    let (wo, px) = tf_same_padding(x.w, k, s);
    let mut out = vec![0.0f32; cout * ho * wo];
    for co in 0..cout {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut acc = bias[co] as f64;
                for kh in 0..k {
                    for kw in 0..k {
                        let iy = (oy * s + kh) as isize - py as isize;
                        let ix = (ox * s + kw) as isize - px as isize;
                        if iy < 0 || ix < 0 || iy >= x.h as isize || ix >= x.w as isize {
                            continue;
                        }
                        for ci in 0..x.c {
                            acc += (x.data[(ci * x.h + iy as usize) * x.w + ix as usize]
                                * hwio[((kh * k + kw) * x.c + ci) * cout + co])
                                as f64;
                        }
                    }
                }
                out[(co * ho + oy) * wo + ox] = acc as f32;
            }
        }
    }
    Tensor {
        c: cout,
        h: ho,
        w: wo,
        data: out,
    }
}

/// Transposed convolution by scattering every input pixel through the whole kernel into a
/// zero-padded output, then cropping TensorFlow's leading padding — the definition, not
/// the phase decomposition.
fn scatter_convt(
    x: &Tensor,
    hwoi: &[f32],
    bias: &[f32],
    cout: usize,
    k: usize,
    s: usize,
) -> Tensor {
    let (ho, wo) = (x.h * s, x.w * s);
    let (_, py) = tf_same_padding(ho, k, s);
    let (_, px) = tf_same_padding(wo, k, s);
    let (fh, fw) = ((x.h - 1) * s + k, (x.w - 1) * s + k);
    let mut full = vec![0.0f64; cout * fh * fw];
    for ci in 0..x.c {
        for iy in 0..x.h {
            for ix in 0..x.w {
                let v = x.data[(ci * x.h + iy) * x.w + ix] as f64;
                for kh in 0..k {
                    for kw in 0..k {
                        for co in 0..cout {
                            full[(co * fh + iy * s + kh) * fw + ix * s + kw] +=
                                v * hwoi[((kh * k + kw) * cout + co) * x.c + ci] as f64;
                        }
                    }
                }
            }
        }
    }
    let mut out = vec![0.0f32; cout * ho * wo];
    for co in 0..cout {
        for oy in 0..ho {
            for ox in 0..wo {
                let y = full[(co * fh + oy + py) * fw + ox + px] + bias[co] as f64;
                out[(co * ho + oy) * wo + ox] = y.max(0.0) as f32;
            }
        }
    }
    Tensor {
        c: cout,
        h: ho,
        w: wo,
        data: out,
    }
}

fn pseudo_random(n: usize, seed: u32) -> Vec<f32> {
    let mut st = seed.wrapping_mul(2654435761).wrapping_add(1);
    (0..n)
        .map(|_| {
            st ^= st << 13;
            st ^= st >> 17;
            st ^= st << 5;
            (st as f32 / u32::MAX as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Largest |a − b|; infinite where either is NaN (an output never written), which
/// `f32::max` would skip.
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .map(|d| if d.is_nan() { f32::INFINITY } else { d })
        .fold(0.0, f32::max)
}

/// A random input, Keras kernel `[kh][kw][in][out]` and bias (seeds `seed`, `seed + 1`,
/// `seed + 2`).
fn random_conv(
    (cin, cout, k): (usize, usize, usize),
    (h, w): (usize, usize),
    seed: u32,
) -> (Tensor, Vec<f32>, Vec<f32>) {
    let x = Tensor {
        c: cin,
        h,
        w,
        data: pseudo_random(cin * h * w, seed),
    };
    let hwio = pseudo_random(k * k * cin * cout, seed + 1);
    (x, hwio, pseudo_random(cout, seed + 2))
}

#[test]
fn winograd_strided_conv_matches_direct_convolution() {
    // GG-CNN's conv1 and conv2 (conv1's 25 tile rows go 3 to a GEMM, the last group
    // short), and odd sizes with channel counts off the vector blocks.
    for &(cin, cout, k, s, h, w) in &[
        (1, 32, 9, 3, 300, 300),
        (32, 16, 5, 2, 100, 100),
        (3, 5, 5, 2, 11, 12),
        (2, 3, 9, 3, 7, 20),
    ] {
        let (x, hwio, bias) = random_conv((cin, cout, k), (h, w), 11);
        let layer = winograd_from_hwio(&hwio, (cin, cout, k, s), &bias);
        let out = run_strided(&layer, &x, &mut WinogradConvScratch::default());
        let want = direct_conv_relu(&x, &hwio, &bias, (cout, k, s));
        assert_eq!((out.c, out.h, out.w), (want.c, want.h, want.w));
        // Relative to the outputs' size, as for convt3's F(4, 3).
        let scale = want.data.iter().fold(1.0f32, |a, v| a.max(v.abs()));
        let err = max_abs_diff(&out.data, &want.data);
        assert!(err < 1e-5 * scale, "k{k} s{s} {h}x{w}: {err} of {scale}");
    }
}

/// A Winograd strided layer from an HWIO kernel.
fn winograd_from_hwio(
    hwio: &[f32],
    (cin, cout, k, s): (usize, usize, usize, usize),
    bias: &[f32],
) -> WinogradConv {
    WinogradConv::new(&conv_from_hwio(hwio, cin, cout, k), cin, cout, (k, s), bias)
}

/// [`direct_conv`] followed by ReLU, what the Winograd layers compute.
fn direct_conv_relu(
    x: &Tensor,
    hwio: &[f32],
    bias: &[f32],
    (cout, k, s): (usize, usize, usize),
) -> Tensor {
    let mut want = direct_conv(x, hwio, bias, cout, k, s);
    want.data.iter_mut().for_each(|v| *v = v.max(0.0));
    want
}

/// `layer` on planar `x` (converted to the channels-last input it reads), planar out.
fn run_strided(layer: &WinogradConv, x: &Tensor, scratch: &mut WinogradConvScratch) -> Tensor {
    let mut out = Tensor::default();
    layer.run(&channels_last(x), scratch, &mut out, Layout::Planar);
    out
}

/// The Winograd layers keep their zero padding between frames of one size and lay it out
/// again when the size changes: one scratch through frames of changing sizes and data.
#[test]
fn winograd_scratch_reuse_keeps_the_padding_zero() {
    let (cin, cout, k, s) = (3, 5, 5, 2);
    let (_, hwio, bias) = random_conv((cin, cout, k), (1, 1), 31);
    let layer = winograd_from_hwio(&hwio, (cin, cout, k, s), &bias);
    let mut scratch = WinogradConvScratch::default();
    for (frame, hw) in [(11, 12), (11, 12), (9, 13), (11, 12)]
        .into_iter()
        .enumerate()
    {
        let (x, _, _) = random_conv((cin, cout, k), hw, 40 + frame as u32);
        let out = run_strided(&layer, &x, &mut scratch);
        let want = direct_conv_relu(&x, &hwio, &bias, (cout, k, s));
        assert!(
            max_abs_diff(&out.data, &want.data) < 1e-4,
            "frame {frame} {hw:?}"
        );
    }
    let (_, hwoi, t) = random_convt(cin, cout, k, s, (1, 1), 50);
    let layer = WinogradConvT::from_stacked(&t.w, cin, cout, k, s, &t.b);
    let mut scratch = WinogradScratch::default();
    for (frame, hw) in [(5, 4), (5, 4), (3, 6), (5, 4)].into_iter().enumerate() {
        let (x, _, _) = random_convt(cin, cout, k, s, hw, 60 + frame as u32);
        let want = scatter_convt(&x, &hwoi, &t.b, cout, k, s);
        // Alternating input layouts: the padding is the same for both.
        let layout = [Layout::Planar, Layout::ChannelsLast][frame % 2];
        let got = run_transposed(&layer, (&x, layout), &mut scratch, cout, (want.h, want.w));
        assert!(
            max_abs_diff(&got, &want.data) < 1e-4,
            "frame {frame} {hw:?}"
        );
    }
}

#[test]
fn im2col_conv_matches_direct_convolution() {
    for &(cin, cout, k, s, h, w) in &[
        (1, 9, 9, 3, 20, 17),
        (3, 5, 5, 2, 11, 12),
        (2, 3, 2, 1, 6, 7),
    ] {
        let (x, hwio, bias) = random_conv((cin, cout, k), (h, w), 1);
        let conv = Conv {
            cin,
            cout,
            k,
            s,
            w: conv_from_hwio(&hwio, cin, cout, k),
            b: bias.clone(),
        };
        let (mut cols, mut out) = (Vec::new(), Tensor::default());
        conv2d_same(&x, &conv, false, &mut Vec::new(), &mut cols, &mut out);
        let want = direct_conv(&x, &hwio, &bias, cout, k, s);
        assert_eq!((out.h, out.w), (want.h, want.w));
        assert!(max_abs_diff(&out.data, &want.data) < 1e-5, "k{k} s{s}");
    }
}

#[test]
fn banded_heads_match_direct_convolution() {
    // GG-CNN's heads (32 → 4, 2×2, stride 1) on a small map, handed over in uneven bands.
    for &(cin, h, w, bands) in &[
        (32, 9, 11, &[2, 3, 4][..]),
        (3, 5, 4, &[5]),
        (1, 3, 1, &[1, 1, 1]),
    ] {
        let x = Tensor {
            c: cin,
            h,
            w,
            data: pseudo_random(cin * h * w, 7),
        };
        let hwio = pseudo_random(2 * 2 * cin * HEADS.len(), 8);
        let bias = pseudo_random(HEADS.len(), 9);
        let want = direct_conv(&x, &hwio, &bias, HEADS.len(), 2, 1);
        let w_oikk: Vec<f32> = (0..HEADS.len())
            .flat_map(|h| {
                let one: Vec<f32> = hwio.iter().skip(h).step_by(HEADS.len()).copied().collect();
                conv_from_hwio(&one, cin, 1, 2)
            })
            .collect();
        let heads = Heads::new(&w_oikk, cin, std::array::from_fn(|i| bias[i]));
        let mut planes: [Vec<f32>; 4] = Default::default();
        for p in &mut planes {
            p.resize(h * w, f32::NAN);
        }
        let [a, b, c, d] = &mut planes;
        let mut out = [a, b, c, d];
        let mut scratch = HeadsScratch::default();
        let mut y0 = 0;
        for &n in bands {
            let mut rows = Vec::new();
            for y in y0..y0 + n {
                for col in 0..w {
                    rows.extend((0..cin).map(|ci| x.data[(ci * h + y) * w + col]));
                }
            }
            heads.band(&rows, w, (y0, y0 + n == h), &mut scratch, &mut out);
            y0 += n;
        }
        let got: Vec<f32> = planes.concat();
        assert!(max_abs_diff(&got, &want.data) < 1e-5, "{cin}x{h}x{w}");
    }
}

/// A random input, Keras kernel `[kh][kw][out][in]` and the phase-stacked layer made from
/// it (seeds `seed`, `seed + 1`, `seed + 2` for input, kernel, bias).
fn random_convt(
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    (h, w): (usize, usize),
    seed: u32,
) -> (Tensor, Vec<f32>, ConvT) {
    let x = Tensor {
        c: cin,
        h,
        w,
        data: pseudo_random(cin * h * w, seed),
    };
    let hwoi = pseudo_random(k * k * cout * cin, seed + 1);
    let (j, stacked) = stack_phases(&hwoi, cin, cout, k, s);
    let layer = ConvT {
        cin,
        cout,
        k,
        s,
        j,
        w: stacked,
        b: pseudo_random(cout, seed + 2),
    };
    (x, hwoi, layer)
}

#[test]
fn phase_transposed_conv_matches_scatter_definition() {
    for &(cin, cout, k, s, h, w) in &[(2, 3, 3, 2, 5, 6), (3, 2, 5, 2, 4, 7), (2, 4, 9, 3, 6, 5)] {
        let (x, hwoi, layer) = random_convt(cin, cout, k, s, (h, w), 4);
        let bias = &layer.b;
        let (mut cols, mut ph, mut out) = (Vec::new(), Vec::new(), Tensor::default());
        conv2d_transpose_same(&x, &layer, &mut cols, &mut ph, &mut out);
        let want = scatter_convt(&x, &hwoi, bias, cout, k, s);
        assert_eq!((out.h, out.w), (want.h, want.w));
        assert!(max_abs_diff(&out.data, &want.data) < 1e-5, "k{k} s{s}");
    }
}

#[test]
fn winograd_transposed_conv_matches_scatter_definition() {
    // GG-CNN's convt3 and convt2 shapes on small inputs, and odd ones, each input layout.
    for &(cin, cout, k, s, h, w) in &[
        (16, 32, 9, 3, 7, 6),
        (8, 16, 5, 2, 9, 7),
        (3, 2, 5, 2, 5, 4),
        (2, 4, 9, 3, 1, 2),
    ] {
        let (x, hwoi, t) = random_convt(cin, cout, k, s, (h, w), 9);
        let layer = WinogradConvT::from_stacked(&t.w, cin, cout, k, s, &t.b);
        let want = scatter_convt(&x, &hwoi, &t.b, cout, k, s);
        // F(4, 3)'s transforms scale values by up to 10 each way: f32 rounding relative to
        // the outputs' size (here up to ~14; 2.6e-6 of it measured on the first case).
        let scale = want.data.iter().fold(1.0f32, |a, v| a.max(v.abs()));
        for layout in [Layout::Planar, Layout::ChannelsLast] {
            let mut scratch = WinogradScratch::default();
            let got = run_transposed(&layer, (&x, layout), &mut scratch, cout, (want.h, want.w));
            let err = max_abs_diff(&got, &want.data);
            assert!(
                err < 1e-5 * scale,
                "k{k} s{s} {h}x{w} {layout:?}: {err} of {scale}"
            );
        }
    }
}

/// `x` (planar) with its data channels-last.
fn channels_last(x: &Tensor) -> Tensor {
    let mut x_hwc = x.clone();
    for (i, v) in x_hwc.data.iter_mut().enumerate() {
        let (p, ci) = (i / x.c, i % x.c);
        *v = x.data[ci * x.h * x.w + p];
    }
    x_hwc
}

/// `layer` on planar `x`, given to it in `layout`, its channels-last bands gathered into a
/// planar `[cout][ho][wo]` output; checks that the bands come in order, each once, and the
/// last is marked.
fn run_transposed(
    layer: &WinogradConvT,
    (x, layout): (&Tensor, Layout),
    scratch: &mut WinogradScratch,
    cout: usize,
    (ho, wo): (usize, usize),
) -> Vec<f32> {
    let x = match layout {
        Layout::Planar => x.clone(),
        Layout::ChannelsLast => channels_last(x),
    };
    let mut got = vec![f32::NAN; cout * ho * wo];
    let (mut next, mut finished) = (0, false);
    layer.run(&x, layout, scratch, |rows, y0, last| {
        assert!(!finished && y0 == next, "bands in order, each once");
        let n = rows.len() / (wo * cout);
        for (i, v) in rows.iter().enumerate() {
            let (p, co) = (i / cout, i % cout);
            got[(co * ho + y0 + p / wo) * wo + p % wo] = *v;
        }
        next = y0 + n;
        finished = last;
    });
    assert!(
        finished && next == ho,
        "every row handed over, the last band marked"
    );
    got
}

/// Every tensor the loader needs, zero-filled, with `edit` applied to the (name, shape) list.
fn synthetic_weights(edit: impl Fn(&mut Vec<(String, Vec<usize>)>)) -> Vec<u8> {
    let mut specs: Vec<(String, Vec<usize>)> = Vec::new();
    for (n, cin, cout, k, _) in CONV_LAYERS {
        specs.push((format!("{n}/{n}/kernel"), vec![k, k, cin, cout]));
        specs.push((format!("{n}/{n}/bias"), vec![cout]));
    }
    for (n, cin, cout, k, _) in CONVT_LAYERS {
        specs.push((format!("{n}/{n}/kernel"), vec![k, k, cout, cin]));
        specs.push((format!("{n}/{n}/bias"), vec![cout]));
    }
    for n in HEADS {
        specs.push((format!("{n}/{n}/kernel"), vec![2, 2, 32, 1]));
        specs.push((format!("{n}/{n}/bias"), vec![1]));
    }
    edit(&mut specs);
    let bufs: Vec<(String, Vec<usize>, Vec<u8>)> = specs
        .into_iter()
        .map(|(n, s)| {
            let len = s.iter().product::<usize>() * 4;
            (n, s, vec![0u8; len])
        })
        .collect();
    let views = bufs.iter().map(|(n, s, b)| {
        (
            n.clone(),
            safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
        )
    });
    safetensors::serialize(views, &None).unwrap()
}

#[test]
fn loader_accepts_complete_weights_and_runs() {
    let mut net = GgCnn::from_safetensors(&synthetic_weights(|_| {})).unwrap();
    // Zero weights and biases: every output is exactly 0.
    let raw = net.forward(&vec![0.3; INPUT_SIZE * INPUT_SIZE]).unwrap();
    assert!(raw.pos.iter().chain(&raw.width).all(|&v| v == 0.0));
    assert_eq!(raw.cos.len(), INPUT_SIZE * INPUT_SIZE);
}

#[test]
fn loader_names_a_missing_tensor() {
    let bytes =
        synthetic_weights(|s| s.retain(|(n, _)| n != "conv2d_transpose_2/conv2d_transpose_2/bias"));
    match GgCnn::from_safetensors(&bytes) {
        Err(GgCnnError::MissingTensor { name }) => {
            assert_eq!(name, "conv2d_transpose_2/conv2d_transpose_2/bias")
        }
        other => panic!("expected MissingTensor, got {other:?}"),
    }
}

#[test]
fn loader_names_a_wrong_shape() {
    // A transposed kernel stored as H,W,in,out instead of H,W,out,in.
    let bytes = synthetic_weights(|s| {
        for (n, shape) in s.iter_mut() {
            if n == "conv2d_transpose_2/conv2d_transpose_2/kernel" {
                *shape = vec![5, 5, 8, 16];
            }
        }
    });
    let err = GgCnn::from_safetensors(&bytes).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, GgCnnError::WrongShape { .. }), "{msg}");
    assert!(
        msg.contains("conv2d_transpose_2/conv2d_transpose_2/kernel")
            && msg.contains("[5, 5, 16, 8]"),
        "{msg}"
    );
}

#[test]
fn loader_reports_missing_file_and_garbage() {
    let err = GgCnn::load(Path::new("/nonexistent/ggcnn.safetensors")).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent/ggcnn.safetensors"),
        "{err}"
    );
    assert!(matches!(
        GgCnn::from_safetensors(b"not a model"),
        Err(GgCnnError::WeightsFile { .. })
    ));
}

#[test]
fn forward_rejects_wrong_size_and_nan_input() {
    let mut net = GgCnn::from_safetensors(&synthetic_weights(|_| {})).unwrap();
    assert!(matches!(
        net.forward(&[0.0; 100]),
        Err(GgCnnError::InvalidInput(_))
    ));
    let mut x = vec![0.0; INPUT_SIZE * INPUT_SIZE];
    x[301] = f32::NAN;
    let msg = net.forward(&x).unwrap_err().to_string();
    assert!(msg.contains("row 1, column 1"), "{msg}");
}
