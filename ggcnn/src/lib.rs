//! GG-CNN (Morrison, Corke, Leitner, RSS 2018) run exactly as TensorFlow runs the published
//! Keras model: 3 strided convolutions, 3 transposed convolutions, 4 linear 2×2 heads, every
//! layer with TensorFlow's `padding='same'`.
//!
//! Implementation: planar (channel, row, column) f32 tensors, single-threaded SGEMMs. A
//! convolution is an im2col copy (from the polyphase planes of its padded input, so every row
//! segment is one contiguous copy) and one GEMM; each transposed convolution is split into its
//! stride² sub-pixel phases, each an ordinary stride-1 correlation with a sub-kernel over the
//! same input windows, so all phases run as one GEMM with the phases stacked as rows (no
//! multiply by inserted zeros, one im2col per layer). The layers whose phases or polyphase
//! planes have 3×3 taps run as Winograd F(4×4, 3×3) correlations instead: conv1 and conv2
//! ([`winograd_conv`]) and the last two transposed convolutions ([`winograd`]; the last is
//! 0.83 of the network's 1.05 GFLOP), which hand their output over band by band,
//! channels-last: convt2's bands make convt3's channels-last input, and the 2×2 heads
//! ([`heads`]) take each of convt3's bands while it is in cache.
//!
//! Weights come from a safetensors file in the layout of the Keras HDF5 file (names
//! `<layer>/<layer>/kernel` and `.../bias`, kernels H,W,in,out for convolutions and H,W,out,in
//! for transposed convolutions); `README.md` of this crate describes it and `tools/ggcnn_to_safetensors.py`
//! writes it from the published Keras or PyTorch files.
//!
//! This crate is the network alone (no OpenCV): a 300×300 depth crop in, the four raw head
//! maps out. Pre- and post-processing and the grasp synthesiser live in `perception::grasp`.

mod error;
mod heads;
mod im2col;
mod network;
mod tensor;
mod winograd;
mod winograd_conv;

#[cfg(test)]
mod tests;

pub use error::GgCnnError;
pub use network::{GgCnn, RawOutputs, INPUT_SIZE, SHIPPED_WEIGHTS, SHIPPED_WEIGHTS_LICENSE};
pub use tensor::tf_same_padding;
