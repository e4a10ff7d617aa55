#!/usr/bin/env python3
"""Convert MediaPipe's selfie-segmentation TFLite models into the ONNX files rodyn ships.

A dev tool, not run in CI. The models come from the PyPI wheel `mediapipe==0.10.21` (later
wheels no longer ship them); the conversion needs `tflite` (the flatbuffer schema), `onnx`
(protobuf classes only, no runtime) and `numpy`:

    python3 -m venv /tmp/segenv
    /tmp/segenv/bin/pip install mediapipe==0.10.21 tflite onnx==1.17.0 numpy
    # write the ONNX files next to this script:
    /tmp/segenv/bin/python crates/rodyn-vision/models/tflite_to_onnx.py
    # or only check that the committed files are what the converter makes (byte for byte):
    /tmp/segenv/bin/python crates/rodyn-vision/models/tflite_to_onnx.py --check

(onnx 1.17 because mediapipe 0.10.21 pins protobuf < 5 and newer onnx needs protobuf 6.)

Why a converter of our own: tract cannot read these files (fp16 DEQUANTIZE and MediaPipe's
custom `Convolution2DTransposeBias` op) and PyPI's tflite2onnx stops at HARD_SWISH. The graphs
use a handful of ops (see `convert_op`), each mapped one to one, NHWC -> NCHW:

* CONV_2D / DEPTHWISE_CONV_2D -> Conv (group = channels for depthwise), kernels OHWI -> OIHW
  (depthwise 1HW(C*m) -> (C*m)1HW), TFLite SAME padding as explicit pads
  (total = max((out - 1) * stride + k - in, 0), the smaller half before), fused activation
  as its own node;
* Convolution2DTransposeBias (custom options: int32 padding (1 = SAME), stride_w, stride_h)
  -> ConvTranspose, kernel O HW I -> I O HW;
* HARD_SWISH -> HardSwish, RELU -> Relu, RELU6 -> Clip(0, 6), LOGISTIC -> Sigmoid,
  ADD -> Add, MUL -> Mul (NCHW broadcasting of [1, C, 1, 1] squeeze-excite scales);
* AVERAGE_POOL_2D over the whole map and MEAN over H, W (keep dims) -> GlobalAveragePool;
* RESIZE_BILINEAR (half_pixel_centers) -> Resize(linear, half_pixel) with explicit sizes.

Weights stay exactly as shipped: the fp16 constants become FLOAT16 initializers (transposed,
which is lossless) followed by Cast(to FLOAT), the ONNX spelling of TFLite's DEQUANTIZE. The
model input is `input` [1, 3, H, W], RGB in [0, 1] (MediaPipe's ImageToTensorCalculator range
for these models), the output `mask` [1, 1, H, W] is the person probability (the graph ends in
a sigmoid).
"""
import argparse
import hashlib
import os
import sys

import numpy as np
import onnx
import tflite
from onnx import TensorProto, helper, numpy_helper

HERE = os.path.dirname(os.path.abspath(__file__))
WHEEL = "mediapipe==0.10.21"
MODELS = {
    # output file: (path inside the mediapipe package, sha256 of that file)
    "selfie_segmentation.onnx": (
        "modules/selfie_segmentation/selfie_segmentation.tflite",
        "9ee168ec7c8f2a16c56fe8e1cfbc514974cbbb7e434051b455635f1bd1462f5c",
    ),
    "selfie_segmentation_landscape.onnx": (
        "modules/selfie_segmentation/selfie_segmentation_landscape.tflite",
        "a77d03f4659b9f6b6c1f5106947bf40e99d7655094b6527f214ea7d451106edd",
    ),
}
OPSET = 17

BUILTIN_NAMES = {v: k for k, v in tflite.BuiltinOperator.__dict__.items() if not k.startswith("_")}
ACTIVATIONS = {0: None, 1: "Relu", 3: "Relu6"}  # tflite.ActivationFunctionType


def op_name(model, op):
    code = model.OperatorCodes(op.OpcodeIndex())
    builtin = max(code.BuiltinCode(), code.DeprecatedBuiltinCode())
    name = BUILTIN_NAMES.get(builtin, str(builtin))
    if name == "CUSTOM":
        return "CUSTOM:" + code.CustomCode().decode()
    return name


def options(op, cls):
    table = op.BuiltinOptions()
    opts = cls()
    opts.Init(table.Bytes, table.Pos)
    return opts


def same_pads(in_hw, out_hw, k_hw, s_hw):
    """TFLite SAME padding as ONNX pads [top, left, bottom, right]."""
    before, after = [], []
    for n_in, n_out, k, s in zip(in_hw, out_hw, k_hw, s_hw):
        total = max((n_out - 1) * s + k - n_in, 0)
        before.append(total // 2)
        after.append(total - total // 2)
    return before + after


class Converter:
    def __init__(self, buf):
        self.model = tflite.Model.GetRootAsModel(buf, 0)
        if self.model.SubgraphsLength() != 1:
            raise ValueError("expected one subgraph")
        self.g = self.model.Subgraphs(0)
        self.nodes, self.inits = [], []
        self.consts = {}  # tensor index -> numpy array (fp16 weights after DEQUANTIZE, int sizes)
        self.f16 = set()  # tensor indices whose value is a dequantized fp16 constant
        self.counter = 0

    def tensor(self, i):
        return self.g.Tensors(i)

    def name(self, i):
        return self.tensor(i).Name().decode()

    def shape(self, i):
        return self.tensor(i).ShapeAsNumpy().tolist()

    def buffer(self, i):
        t = self.tensor(i)
        data = self.model.Buffers(t.Buffer()).DataAsNumpy()
        dtype = {0: np.float32, 1: np.float16, 2: np.int32}[t.Type()]
        return np.frombuffer(data.tobytes(), dtype=dtype).reshape(self.shape(i))

    def weight(self, tensor_index, array_f16, suffix):
        """A FLOAT16 initializer plus Cast(to FLOAT); returns the f32 tensor's name."""
        base = self.name(tensor_index).replace("_dequantize", "")
        init = numpy_helper.from_array(np.ascontiguousarray(array_f16.astype(np.float16)), base + suffix + "_f16")
        self.inits.append(init)
        out = base + suffix
        self.nodes.append(helper.make_node("Cast", [init.name], [out], to=TensorProto.FLOAT, name=out + "/cast"))
        return out

    def activation(self, out_name, code):
        """Emits a fused activation after a node whose raw output is `out_name + '/pre'`."""
        act = ACTIVATIONS.get(code, "unsupported")
        pre = out_name + "/pre"
        if act is None:
            return out_name
        if act == "Relu":
            self.nodes.append(helper.make_node("Relu", [pre], [out_name], name=out_name + "/relu"))
        elif act == "Relu6":
            lo, hi = out_name + "/lo", out_name + "/hi"
            self.inits += [numpy_helper.from_array(np.array(0, np.float32), lo),
                           numpy_helper.from_array(np.array(6, np.float32), hi)]
            self.nodes.append(helper.make_node("Clip", [pre, lo, hi], [out_name], name=out_name + "/relu6"))
        else:
            raise ValueError(f"fused activation {code} not supported")
        return pre

    def conv(self, op, depthwise):
        x, w, b = op.Inputs(0), op.Inputs(1), op.Inputs(2)
        y = op.Outputs(0)
        o = options(op, tflite.DepthwiseConv2DOptions if depthwise else tflite.Conv2DOptions)
        if o.DilationHFactor() != 1 or o.DilationWFactor() != 1:
            raise ValueError("dilated convolution not supported")
        kernel = self.consts[w]
        if depthwise:
            _, kh, kw, cm = kernel.shape
            onnx_w = kernel.transpose(3, 0, 1, 2)  # (C*m) 1 kh kw
            group = self.shape(x)[3]
        else:
            _, kh, kw, _ = kernel.shape
            onnx_w = kernel.transpose(0, 3, 1, 2)  # O I kh kw
            group = 1
        strides = [o.StrideH(), o.StrideW()]
        in_hw, out_hw = self.shape(x)[1:3], self.shape(y)[1:3]
        pads = same_pads(in_hw, out_hw, [kh, kw], strides) if o.Padding() == tflite.Padding.SAME else [0, 0, 0, 0]
        wn = self.weight(w, onnx_w, "/W")
        bn = self.weight(b, self.consts[b], "/B")
        out = self.name(y)
        target = self.activation(out, o.FusedActivationFunction())
        self.nodes.append(helper.make_node("Conv", [self.name(x), wn, bn], [target], name=out,
                                           kernel_shape=[kh, kw], strides=strides, pads=pads, group=group))

    def transpose_conv_bias(self, op):
        x, w, b = op.Inputs(0), op.Inputs(1), op.Inputs(2)
        y = op.Outputs(0)
        padding, stride_w, stride_h = np.frombuffer(op.CustomOptionsAsNumpy().tobytes(), dtype="<i4")[:3]
        kernel = self.consts[w]  # O kh kw I
        _, kh, kw, _ = kernel.shape
        in_hw, out_hw = self.shape(x)[1:3], self.shape(y)[1:3]
        strides = [int(stride_h), int(stride_w)]
        if padding == 1:  # SAME: out = in * stride, the overhang trimmed like SAME conv padding
            pads = same_pads(out_hw, in_hw, [kh, kw], strides)
        else:
            raise ValueError(f"transpose conv padding {padding} not supported")
        wn = self.weight(w, kernel.transpose(3, 0, 1, 2), "/W")  # I O kh kw
        bn = self.weight(b, self.consts[b], "/B")
        out = self.name(y)
        self.nodes.append(helper.make_node("ConvTranspose", [self.name(x), wn, bn], [out], name=out,
                                           kernel_shape=[kh, kw], strides=strides, pads=pads))

    def convert_op(self, op):
        kind = op_name(self.model, op)
        ins = [op.Inputs(j) for j in range(op.InputsLength())]
        outs = [op.Outputs(j) for j in range(op.OutputsLength())]
        if kind == "DEQUANTIZE":
            self.consts[outs[0]] = self.buffer(ins[0])
            return
        if kind in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            return self.conv(op, kind == "DEPTHWISE_CONV_2D")
        if kind == "CUSTOM:Convolution2DTransposeBias":
            return self.transpose_conv_bias(op)
        out = self.name(outs[0])
        simple = {"HARD_SWISH": "HardSwish", "RELU": "Relu", "LOGISTIC": "Sigmoid"}
        if kind in simple:
            self.nodes.append(helper.make_node(simple[kind], [self.name(ins[0])], [out], name=out))
        elif kind in ("ADD", "MUL"):
            o = options(op, tflite.AddOptions if kind == "ADD" else tflite.MulOptions)
            target = self.activation(out, o.FusedActivationFunction())
            self.nodes.append(helper.make_node(kind.capitalize(), [self.name(i) for i in ins], [target], name=out))
        elif kind == "AVERAGE_POOL_2D":
            o = options(op, tflite.Pool2DOptions)
            if [o.FilterHeight(), o.FilterWidth()] != self.shape(ins[0])[1:3] or self.shape(outs[0])[1:3] != [1, 1]:
                raise ValueError(f"{out}: only global average pooling is supported")
            self.nodes.append(helper.make_node("GlobalAveragePool", [self.name(ins[0])], [out], name=out))
        elif kind == "MEAN":
            axes = sorted(self.buffer(ins[1]).reshape(-1).tolist())
            if axes != [1, 2] or self.shape(outs[0])[1:3] != [1, 1]:
                raise ValueError(f"{out}: only a mean over H and W with kept dims is supported")
            self.nodes.append(helper.make_node("GlobalAveragePool", [self.name(ins[0])], [out], name=out))
        elif kind == "RESIZE_BILINEAR":
            o = options(op, tflite.ResizeBilinearOptions)
            mode = "half_pixel" if o.HalfPixelCenters() else ("align_corners" if o.AlignCorners() else "asymmetric")
            n, h, w, c = self.shape(outs[0])
            sizes = out + "/sizes"
            self.inits.append(numpy_helper.from_array(np.array([n, c, h, w], np.int64), sizes))
            self.nodes.append(helper.make_node("Resize", [self.name(ins[0]), "", "", sizes], [out], name=out,
                                               mode="linear", coordinate_transformation_mode=mode))
        else:
            raise ValueError(f"TFLite op {kind} not supported by this converter")

    def convert(self, graph_name, doc):
        for i in range(self.g.OperatorsLength()):
            self.convert_op(self.g.Operators(i))
        (inp,), (outp,) = [self.g.Inputs(0)], [self.g.Outputs(0)]
        n, h, w, c = self.shape(inp)
        _, oh, ow, oc = self.shape(outp)
        # Rename the graph's input and output to the names rodyn documents.
        rename = {self.name(inp): "input", self.name(outp): "mask"}
        for node in self.nodes:
            node.input[:] = [rename.get(s, s) for s in node.input]
            node.output[:] = [rename.get(s, s) for s in node.output]
        graph = helper.make_graph(
            self.nodes, graph_name,
            [helper.make_tensor_value_info("input", TensorProto.FLOAT, [n, c, h, w])],
            [helper.make_tensor_value_info("mask", TensorProto.FLOAT, [n, oc, oh, ow])],
            initializer=self.inits, doc_string=doc)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="rodyn tflite_to_onnx.py", producer_version="1")
        model.ir_version = 8
        onnx.checker.check_model(model)
        return model


def mediapipe_dir():
    import importlib.util
    spec = importlib.util.find_spec("mediapipe")
    if spec is None or spec.origin is None:
        sys.exit(f"mediapipe is not installed: pip install {WHEEL}")
    return os.path.dirname(spec.origin)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="compare with the committed files instead of writing")
    ap.add_argument("--out-dir", default=HERE)
    args = ap.parse_args()
    mp = mediapipe_dir()
    failed = False
    for out_name, (rel, sha) in MODELS.items():
        src = os.path.join(mp, rel)
        buf = open(src, "rb").read()
        got = hashlib.sha256(buf).hexdigest()
        if got != sha:
            sys.exit(f"{src}: sha256 {got}, expected {sha} (install {WHEEL})")
        doc = (f"MediaPipe {os.path.basename(rel)} ({WHEEL} wheel, mediapipe/{rel}, sha256 {sha}), "
               "Apache License 2.0, converted by rodyn's tflite_to_onnx.py")
        model = Converter(buf).convert(out_name[:-5], doc)
        data = model.SerializeToString()
        dst = os.path.join(args.out_dir, out_name)
        if args.check:
            same = os.path.exists(dst) and open(dst, "rb").read() == data
            print(f"{dst}: {'identical' if same else 'DIFFERS'} ({len(data)} bytes, "
                  f"sha256 {hashlib.sha256(data).hexdigest()})")
            failed |= not same
        else:
            with open(dst, "wb") as f:
                f.write(data)
            print(f"wrote {dst}: {len(model.graph.node)} nodes, {len(data)} bytes, "
                  f"sha256 {hashlib.sha256(data).hexdigest()}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
