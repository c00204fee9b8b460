#!/usr/bin/env python3
"""Convert published GG-CNN weights to the safetensors layout vsgrasp's loader reads.

Layout (see docs/ggcnn.md): float32 tensors named `<layer>/<layer>/kernel` and
`<layer>/<layer>/bias`, Keras/TensorFlow order:
  conv2d_1..3, pos_out, cos_out, sin_out, width_out: kernel H,W,in,out
  conv2d_transpose_1..3:                             kernel H,W,out,in

Usage:
  python3 tools/ggcnn_to_safetensors.py epoch_29_model.hdf5 ggcnn.safetensors       # Keras (needs h5py, numpy)
  python3 tools/ggcnn_to_safetensors.py ggcnn_epoch_23_cornell_statedict.pt out.st  # PyTorch (needs torch)

The safetensors file is written by this script itself (the format is an 8-byte header
length, a JSON header and the raw little-endian data), so the `safetensors` package is not
needed.
"""
import json
import struct
import sys

import numpy as np

# (Keras name, PyTorch GG-CNN module name, kind, kernel shape in the output layout)
LAYERS = [
    ("conv2d_1", "conv1", "conv", (9, 9, 1, 32)),
    ("conv2d_2", "conv2", "conv", (5, 5, 32, 16)),
    ("conv2d_3", "conv3", "conv", (3, 3, 16, 8)),
    ("conv2d_transpose_1", "convt1", "convt", (3, 3, 8, 8)),
    ("conv2d_transpose_2", "convt2", "convt", (5, 5, 16, 8)),
    ("conv2d_transpose_3", "convt3", "convt", (9, 9, 32, 16)),
    ("pos_out", "pos_output", "conv", (2, 2, 32, 1)),
    ("cos_out", "cos_output", "conv", (2, 2, 32, 1)),
    ("sin_out", "sin_output", "conv", (2, 2, 32, 1)),
    ("width_out", "width_output", "conv", (2, 2, 32, 1)),
]


def write_safetensors(path, tensors, metadata):
    header = {"__metadata__": metadata}
    offset = 0
    blobs = []
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name], dtype="<f4")
        b = a.tobytes()
        header[name] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [offset, offset + len(b)]}
        offset += len(b)
        blobs.append(b)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)


def from_keras(path):
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        g = f["model_weights"] if "model_weights" in f else f
        for keras, _, _, shape in LAYERS:
            if keras not in g:
                sys.exit(f"{path}: no layer '{keras}' (found: {', '.join(g.keys())})")
            layer = g[keras]
            for wn in layer.attrs["weight_names"]:
                wn = wn.decode() if isinstance(wn, bytes) else wn
                name = f"{keras}/{wn[:-2] if wn.endswith(':0') else wn}"
                out[name] = np.array(layer[wn], dtype=np.float32)
            k = out.get(f"{keras}/{keras}/kernel")
            if k is None or k.shape != shape:
                sys.exit(f"{path}: {keras} kernel has shape {None if k is None else k.shape}, expected {shape}")
    return out


def from_torch(path):
    import torch

    obj = torch.load(path, map_location="cpu", weights_only=False)
    sd = obj.state_dict() if hasattr(obj, "state_dict") else obj
    out = {}
    for keras, pt, kind, shape in LAYERS:
        try:
            w = sd[f"{pt}.weight"].detach().cpu().numpy().astype(np.float32)
            b = sd[f"{pt}.bias"].detach().cpu().numpy().astype(np.float32)
        except KeyError as e:
            sys.exit(f"{path}: no tensor {e} (found: {', '.join(sd.keys())})")
        # PyTorch Conv2d weight is (out, in, H, W) -> (H, W, in, out);
        # ConvTranspose2d weight is (in, out, H, W) -> (H, W, out, in). Both: transpose (2, 3, 1, 0).
        k = w.transpose(2, 3, 1, 0)
        if k.shape != shape:
            sys.exit(f"{path}: {pt}.weight gives kernel shape {k.shape}, expected {shape}")
        out[f"{keras}/{keras}/kernel"] = k
        out[f"{keras}/{keras}/bias"] = b
    print(
        "warning: the PyTorch GG-CNN pads conv2, conv3, convt1 and convt2 symmetrically, not as\n"
        "TensorFlow 'same' (which vsgrasp runs); its outputs will differ by up to a pixel of\n"
        "alignment. Check with `vsgrasp grasp-maps --dump-raw` against PyTorch (docs/ggcnn.md).",
        file=sys.stderr,
    )
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    src, dst = sys.argv[1], sys.argv[2]
    if src.endswith((".h5", ".hdf5")):
        tensors, origin = from_keras(src), "keras"
    elif src.endswith((".pt", ".pth")):
        tensors, origin = from_torch(src), "pytorch"
    else:
        sys.exit(f"{src}: expected a Keras .hdf5/.h5 or PyTorch .pt/.pth file")
    write_safetensors(dst, tensors, {"source": src.rsplit("/", 1)[-1], "origin": origin})
    print(f"wrote {len(tensors)} tensors to {dst}")


if __name__ == "__main__":
    main()
