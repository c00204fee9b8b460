//! The network: its layers, loading the Keras weights, and the forward pass.

use crate::heads::{Heads, HeadsScratch};
use crate::im2col::{
    conv2d_same, conv2d_transpose_same, conv_from_hwio, stack_phases, Conv, ConvT,
};
use crate::tensor::{Layout, Tensor};
use crate::winograd::{WinogradConvT, WinogradScratch};
use crate::winograd_conv::{WinogradConv, WinogradConvScratch};
use crate::GgCnnError;
use safetensors::{Dtype, SafeTensors};
use std::path::Path;

/// The network's input and output side length.
pub const INPUT_SIZE: usize = 300;

/// The four raw head outputs, 300×300 each, row-major, before any post-processing.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RawOutputs {
    pub pos: Vec<f32>,
    pub cos: Vec<f32>,
    pub sin: Vec<f32>,
    pub width: Vec<f32>,
}

/// GG-CNN with loaded weights and reusable scratch buffers.
#[derive(Debug, Clone)]
pub struct GgCnn {
    conv1: WinogradConv,
    conv2: WinogradConv,
    conv3: Conv,
    convt1: ConvT,
    convt2: WinogradConvT,
    convt3: WinogradConvT,
    heads: Heads,
    /// Polyphase planes of a strided convolution's padded input.
    phases: Vec<f32>,
    cols: Vec<f32>,
    stacked: Vec<f32>,
    acts: [Tensor; 6],
    /// One per Winograd layer (convt2, convt3; conv1, conv2), so that each keeps its zero
    /// padding between frames.
    winograd: [WinogradScratch; 2],
    winograd_conv: [WinogradConvScratch; 2],
    heads_scratch: HeadsScratch,
}

/// The 10 layers: (name, kind, filters, kernel, stride) from the published architecture.
pub(crate) const CONV_LAYERS: [(&str, usize, usize, usize, usize); 3] = [
    ("conv2d_1", 1, 32, 9, 3),
    ("conv2d_2", 32, 16, 5, 2),
    ("conv2d_3", 16, 8, 3, 2),
];
pub(crate) const CONVT_LAYERS: [(&str, usize, usize, usize, usize); 3] = [
    ("conv2d_transpose_1", 8, 8, 3, 2),
    ("conv2d_transpose_2", 8, 16, 5, 2),
    ("conv2d_transpose_3", 16, 32, 9, 3),
];
pub(crate) const HEADS: [&str; 4] = ["pos_out", "cos_out", "sin_out", "width_out"];
pub(crate) const HEAD_CIN: usize = 32;
pub(crate) const HEAD_K: usize = 2;

/// Reads tensor `name` as f32, checking dtype and shape.
fn read_tensor(st: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>, GgCnnError> {
    let view = st.tensor(name).map_err(|_| GgCnnError::MissingTensor {
        name: name.to_string(),
    })?;
    if view.dtype() != Dtype::F32 || view.shape() != shape {
        return Err(GgCnnError::WrongShape {
            name: name.to_string(),
            expected: shape.to_vec(),
            got: view.shape().to_vec(),
            dtype: format!("{:?}", view.dtype()),
        });
    }
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// The original GG-CNN weights shipped with the project (`models/ggcnn/`; Morrison, Corke,
/// Leitner 2018, the epoch-29 network the authors' lab ran on a Panda with a wrist RealSense;
/// Copyright (c) 2018 Douglas Morrison, ACRV, QUT, BSD-3-Clause: `models/ggcnn/LICENSE`).
/// Compiled in, so the CLI finds them wherever it runs.
pub const SHIPPED_WEIGHTS: &[u8] =
    include_bytes!("../../models/ggcnn/ggcnn_epoch_29_weights.safetensors");

/// The licence of [`SHIPPED_WEIGHTS`], reproduced with every binary that carries them.
pub const SHIPPED_WEIGHTS_LICENSE: &str = include_str!("../../models/ggcnn/LICENSE");

impl GgCnn {
    /// The network with the weights shipped in `models/ggcnn/` ([`SHIPPED_WEIGHTS`]).
    pub fn shipped() -> Result<Self, GgCnnError> {
        Self::from_safetensors(SHIPPED_WEIGHTS)
    }

    /// Loads the weights from a safetensors file (see the module doc for the layout).
    pub fn load(path: &Path) -> Result<Self, GgCnnError> {
        let bytes = std::fs::read(path).map_err(|e| GgCnnError::WeightsFile {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::from_safetensors(&bytes).map_err(|e| match e {
            GgCnnError::WeightsFile { detail, .. } => GgCnnError::WeightsFile {
                path: path.display().to_string(),
                detail,
            },
            other => other,
        })
    }

    /// Builds the network from the bytes of a safetensors file.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, GgCnnError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| GgCnnError::WeightsFile {
            path: "<bytes>".into(),
            detail: format!("not a safetensors file: {e}"),
        })?;
        let kernel = |n: &str| format!("{n}/{n}/kernel");
        let bias = |n: &str| format!("{n}/{n}/bias");
        let conv = |(name, cin, cout, k, s): (&str, usize, usize, usize, usize)| {
            let hwio = read_tensor(&st, &kernel(name), &[k, k, cin, cout])?;
            Ok::<_, GgCnnError>(Conv {
                cin,
                cout,
                k,
                s,
                w: conv_from_hwio(&hwio, cin, cout, k),
                b: read_tensor(&st, &bias(name), &[cout])?,
            })
        };
        let winograd_conv = |layer| {
            let c: Conv = conv(layer)?;
            Ok::<_, GgCnnError>(WinogradConv::new(&c.w, c.cin, c.cout, (c.k, c.s), &c.b))
        };
        let convt = |(name, cin, cout, k, s): (&str, usize, usize, usize, usize)| {
            let hwoi = read_tensor(&st, &kernel(name), &[k, k, cout, cin])?;
            let (j, w) = stack_phases(&hwoi, cin, cout, k, s);
            Ok::<_, GgCnnError>(ConvT {
                cin,
                cout,
                k,
                s,
                j,
                w,
                b: read_tensor(&st, &bias(name), &[cout])?,
            })
        };
        let winograd_convt = |layer| {
            let t: ConvT = convt(layer)?;
            Ok::<_, GgCnnError>(WinogradConvT::from_stacked(
                &t.w, t.cin, t.cout, t.k, t.s, &t.b,
            ))
        };
        let mut head_w = Vec::with_capacity(4 * HEAD_CIN * HEAD_K * HEAD_K);
        let mut head_b = [0.0; HEADS.len()];
        for (name, b) in HEADS.into_iter().zip(&mut head_b) {
            let hwio = read_tensor(&st, &kernel(name), &[HEAD_K, HEAD_K, HEAD_CIN, 1])?;
            head_w.extend(conv_from_hwio(&hwio, HEAD_CIN, 1, HEAD_K));
            *b = read_tensor(&st, &bias(name), &[1])?[0];
        }
        Ok(Self {
            conv1: winograd_conv(CONV_LAYERS[0])?,
            conv2: winograd_conv(CONV_LAYERS[1])?,
            conv3: conv(CONV_LAYERS[2])?,
            convt1: convt(CONVT_LAYERS[0])?,
            convt2: winograd_convt(CONVT_LAYERS[1])?,
            convt3: winograd_convt(CONVT_LAYERS[2])?,
            heads: Heads::new(&head_w, HEAD_CIN, head_b),
            phases: Vec::new(),
            cols: Vec::new(),
            stacked: Vec::new(),
            acts: Default::default(),
            winograd: Default::default(),
            winograd_conv: Default::default(),
            heads_scratch: HeadsScratch::default(),
        })
    }

    /// Runs the network on one pre-processed 300×300 input (row-major) and returns the raw
    /// head outputs.
    pub fn forward(&mut self, input: &[f32]) -> Result<RawOutputs, GgCnnError> {
        let mut raw = RawOutputs::default();
        self.forward_into(input, &mut raw)?;
        Ok(raw)
    }

    /// [`GgCnn::forward`] writing into `raw`, reusing its buffers.
    pub fn forward_into(&mut self, input: &[f32], raw: &mut RawOutputs) -> Result<(), GgCnnError> {
        if input.len() != INPUT_SIZE * INPUT_SIZE {
            return Err(GgCnnError::InvalidInput(format!(
                "GG-CNN input must be {INPUT_SIZE}x{INPUT_SIZE} = {} values, got {}",
                INPUT_SIZE * INPUT_SIZE,
                input.len()
            )));
        }
        if let Some(i) = input.iter().position(|v| !v.is_finite()) {
            return Err(GgCnnError::InvalidInput(format!(
                "GG-CNN input has a non-finite value at row {}, column {} (pre-process first)",
                i / INPUT_SIZE,
                i % INPUT_SIZE
            )));
        }
        let [a0, a1, a2, a3, a4, a5] = &mut self.acts;
        a0.c = 1;
        a0.h = INPUT_SIZE;
        a0.w = INPUT_SIZE;
        a0.data.clear();
        a0.data.extend_from_slice(input);
        let (cols, ph) = (&mut self.cols, &mut self.stacked);
        let phases = &mut self.phases;
        // conv1's output stays channels-last, what conv2 reads.
        let [conv1_scratch, conv2_scratch] = &mut self.winograd_conv;
        self.conv1.run(a0, conv1_scratch, a1, Layout::ChannelsLast);
        self.conv2.run(a1, conv2_scratch, a2, Layout::Planar);
        conv2d_same(a2, &self.conv3, true, phases, cols, a3);
        conv2d_transpose_same(a3, &self.convt1, cols, ph, a4);
        // convt2's bands go channels-last into a5, what convt3 reads.
        let [convt2_scratch, convt3_scratch] = &mut self.winograd;
        (a5.c, a5.h, a5.w) = (
            self.convt2.cout(),
            a4.h * self.convt2.s(),
            a4.w * self.convt2.s(),
        );
        a5.data.resize(a5.c * a5.h * a5.w, 0.0);
        let row_len = a5.w * a5.c;
        self.convt2
            .run(a4, Layout::Planar, convt2_scratch, |rows, y0, _| {
                a5.data[y0 * row_len..][..rows.len()].copy_from_slice(rows);
            });
        // The heads run on each band of convt3's output while it is in cache.
        let mut raw = [&mut raw.pos, &mut raw.cos, &mut raw.sin, &mut raw.width];
        for dst in raw.iter_mut() {
            // The heads rewrite every value each frame; a new buffer starts as NaN, so that a
            // value left unwritten would show in the tests.
            if dst.len() != INPUT_SIZE * INPUT_SIZE {
                dst.clear();
                dst.resize(INPUT_SIZE * INPUT_SIZE, f32::NAN);
            }
        }
        let (heads, hs) = (&self.heads, &mut self.heads_scratch);
        self.convt3.run(
            a5,
            Layout::ChannelsLast,
            convt3_scratch,
            |rows, y0, last| {
                heads.band(rows, INPUT_SIZE, (y0, last), hs, &mut raw);
            },
        );
        Ok(())
    }
}
