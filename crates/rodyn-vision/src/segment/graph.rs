//! The interpreter: an ONNX graph compiled once into a list of steps on feature maps.
//!
//! Loading checks everything that does not depend on the pixels: each op is one this runtime
//! supports (list in [`SUPPORTED_OPS`]), weights have the sizes the attributes imply, and the
//! shapes of every value follow from the graph input's fixed `[1, C, H, W]`, so running a frame
//! cannot fail. Constant subgraphs (`Cast` of an fp16 initializer, `Constant`, `Identity`) are
//! folded; an activation that is a convolution's only consumer is fused into it. Each value is
//! dropped after its last use.

use super::kernels::{
    binary, broadcast_shape, conv, conv_reference, conv_transpose, conv_transpose_reference, global_average_pool,
    resize, resize_reference, softmax_channels, Activation, BinaryOp, ConvGeometry, ConvTransposeGeometry,
    CoordinateMode, Isa, ResizeMode, Tensor,
};
use super::onnx::{dtype, Attribute, ModelProto, NodeProto, TensorData, TensorProto};
use crate::{Result, VisionError};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The ONNX operators the interpreter runs (default domain, 2D feature maps, batch 1).
pub const SUPPORTED_OPS: &[&str] = &[
    "Add",
    "Cast",
    "Clip",
    "Concat",
    "Constant",
    "Conv",
    "ConvTranspose",
    "Div",
    "Dropout",
    "GlobalAveragePool",
    "HardSigmoid",
    "HardSwish",
    "Identity",
    "LeakyRelu",
    "Mul",
    "Relu",
    "Resize",
    "Sigmoid",
    "Softmax",
    "Sub",
];

/// Which implementation of each kernel a network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// The fast kernels (the default), AVX2+FMA where the CPU has them.
    Fast,
    /// The fast kernels' portable instances (no run-time dispatch).
    Portable,
    /// The plain twins (tests compare them with the fast kernels on whole networks).
    Reference,
}

/// An operand of a step: a runtime value or a constant.
#[derive(Debug, Clone)]
enum Operand {
    Value(usize),
    Const(Tensor),
}

#[derive(Debug, Clone)]
enum Step {
    Conv { x: usize, w: Vec<f32>, b: Vec<f32>, g: ConvGeometry, act: Activation },
    ConvTranspose { x: usize, w: Vec<f32>, b: Vec<f32>, g: ConvTransposeGeometry },
    Unary { x: usize, act: Activation },
    Binary { a: Operand, b: Operand, op: BinaryOp },
    GlobalAveragePool { x: usize },
    Resize { x: usize, h: usize, w: usize, mode: ResizeMode, coord: CoordinateMode },
    Softmax { x: usize },
    Concat { xs: Vec<usize> },
}

/// A compiled network: one graph input `[1, C, H, W]` (f32), one output `[1, C', H', W']`.
#[derive(Debug, Clone)]
pub struct Network {
    steps: Vec<(Step, usize)>, // (step, output value)
    /// Value ids whose storage can be dropped after step i.
    drops: Vec<Vec<usize>>,
    n_values: usize,
    input: usize,
    output: usize,
    input_shape: (usize, usize, usize),
    output_shape: (usize, usize, usize),
    /// Name of the model (file or built-in) for messages.
    pub name: String,
}

/// A value known while compiling: produced at run time (with its shape) or constant.
#[derive(Debug, Clone)]
enum Known {
    Runtime { id: usize, shape: (usize, usize, usize) },
    Const(TensorProto),
}

struct Compiler<'a> {
    path: &'a Path,
    values: HashMap<String, Known>,
    steps: Vec<(Step, usize)>,
    shapes: Vec<(usize, usize, usize)>,
}

fn node_label(n: &NodeProto) -> String {
    if n.name.is_empty() {
        format!("{} node -> {}", n.op_type, n.outputs.first().map(String::as_str).unwrap_or("?"))
    } else {
        format!("{} node `{}`", n.op_type, n.name)
    }
}

fn attr_ints(n: &NodeProto, name: &str) -> Option<Vec<i64>> {
    match n.attr(name) {
        Some(Attribute::Ints(v)) => Some(v.clone()),
        _ => None,
    }
}

fn attr_int(n: &NodeProto, name: &str, default: i64) -> i64 {
    match n.attr(name) {
        Some(Attribute::Int(v)) => *v,
        _ => default,
    }
}

fn attr_float(n: &NodeProto, name: &str, default: f32) -> f32 {
    match n.attr(name) {
        Some(Attribute::Float(v)) => *v,
        _ => default,
    }
}

fn attr_str(n: &NodeProto, name: &str, default: &str) -> String {
    match n.attr(name) {
        Some(Attribute::String(s)) => s.clone(),
        _ => default.to_string(),
    }
}

/// Dims of rank <= 4 with a batch of 1 as `(c, h, w)` (missing leading dims are 1).
/// Largest side of any value's (C, H, W) and largest value size a model may have: a crafted
/// model must not make rodyn allocate without bound (MediaPipe's largest is 16x256x256).
const MAX_SIDE: usize = 16384;
const MAX_ELEMENTS: usize = 1 << 28;
/// Largest kernel, stride, dilation and pad an attribute may give.
const MAX_ATTR: i64 = 4096;

fn shape_fits((c, h, w): (usize, usize, usize)) -> bool {
    c.max(h).max(w) <= MAX_SIDE && c.checked_mul(h).and_then(|v| v.checked_mul(w)).is_some_and(|v| v <= MAX_ELEMENTS)
}

fn chw(dims: &[usize]) -> Option<(usize, usize, usize)> {
    if dims.len() > 4 || (dims.len() == 4 && dims[0] != 1) {
        return None;
    }
    let mut d = [1usize; 3];
    let tail = &dims[dims.len().saturating_sub(3)..];
    d[3 - tail.len()..].copy_from_slice(tail);
    Some((d[0], d[1], d[2]))
}

impl Compiler<'_> {
    fn bad(&self, n: &NodeProto, reason: impl Into<String>) -> VisionError {
        VisionError::BadModel { path: self.path.to_path_buf(), reason: format!("{}: {}", node_label(n), reason.into()) }
    }

    fn get(&self, n: &NodeProto, name: &str) -> Result<&Known> {
        self.values.get(name).ok_or_else(|| self.bad(n, format!("input `{name}` is not defined before the node")))
    }

    fn runtime(&self, n: &NodeProto, idx: usize) -> Result<(usize, (usize, usize, usize))> {
        let name = n.inputs.get(idx).map(String::as_str).unwrap_or("");
        match self.get(n, name)? {
            Known::Runtime { id, shape } => Ok((*id, *shape)),
            Known::Const(_) => Err(self.bad(n, format!("input `{name}` is a constant; a feature map was expected"))),
        }
    }

    fn constant(&self, n: &NodeProto, idx: usize) -> Result<Option<&TensorProto>> {
        let Some(name) = n.inputs.get(idx).filter(|s| !s.is_empty()) else { return Ok(None) };
        match self.get(n, name)? {
            Known::Const(t) => Ok(Some(t)),
            Known::Runtime { .. } => Err(self.bad(n, format!("input `{name}` must be a constant (initializer)"))),
        }
    }

    fn floats(&self, n: &NodeProto, idx: usize, what: &str) -> Result<Option<(Vec<usize>, Vec<f32>)>> {
        match self.constant(n, idx)? {
            None => Ok(None),
            Some(TensorProto { dims, data: TensorData::Float(v), .. }) => Ok(Some((dims.clone(), v.clone()))),
            Some(_) => Err(self.bad(n, format!("{what} must be floating point"))),
        }
    }

    fn push(&mut self, n: &NodeProto, step: Step, shape: (usize, usize, usize)) -> Result<()> {
        if !shape_fits(shape) {
            return Err(self.bad(n, format!("output of {shape:?} (C, H, W) is larger than rodyn runs ({MAX_SIDE} per side, {MAX_ELEMENTS} values)")));
        }
        let id = self.shapes.len();
        self.shapes.push(shape);
        self.steps.push((step, id));
        let out = n.outputs.first().ok_or_else(|| self.bad(n, "no output"))?;
        self.values.insert(out.clone(), Known::Runtime { id, shape });
        Ok(())
    }

    fn alias(&mut self, n: &NodeProto) -> Result<()> {
        let src = n.inputs.first().ok_or_else(|| self.bad(n, "no input"))?;
        let v = self.get(n, src)?.clone();
        let out = n.outputs.first().ok_or_else(|| self.bad(n, "no output"))?;
        self.values.insert(out.clone(), v);
        Ok(())
    }

    fn operand(&self, n: &NodeProto, idx: usize) -> Result<(Operand, (usize, usize, usize))> {
        let name = n.inputs.get(idx).map(String::as_str).unwrap_or("");
        match self.get(n, name)? {
            Known::Runtime { id, shape } => Ok((Operand::Value(*id), *shape)),
            Known::Const(t) => {
                let TensorData::Float(v) = &t.data else {
                    return Err(self.bad(n, format!("constant `{name}` must be floating point")));
                };
                let (c, h, w) = chw(&t.dims).ok_or_else(|| {
                    self.bad(n, format!("constant `{name}` of shape {:?} does not broadcast", t.dims))
                })?;
                Ok((Operand::Const(Tensor { c, h, w, data: v.clone() }), (c, h, w)))
            }
        }
    }

    fn spatial_attr(&self, n: &NodeProto, name: &str, default: [usize; 2]) -> Result<[usize; 2]> {
        match attr_ints(n, name) {
            None => Ok(default),
            Some(v) if v.len() == 2 && v.iter().all(|&x| (1..=MAX_ATTR).contains(&x)) => {
                Ok([v[0] as usize, v[1] as usize])
            }
            Some(v) => Err(self.bad(n, format!("{name} {v:?}: expected two values in 1..={MAX_ATTR} (2D)"))),
        }
    }

    fn pads_attr(&self, n: &NodeProto) -> Result<[usize; 4]> {
        match attr_ints(n, "pads") {
            None => Ok([0; 4]),
            Some(v) if v.len() == 4 && v.iter().all(|&x| (0..=MAX_ATTR).contains(&x)) => {
                Ok([v[0] as usize, v[1] as usize, v[2] as usize, v[3] as usize])
            }
            Some(v) => Err(self.bad(n, format!("pads {v:?}: expected four values in 0..={MAX_ATTR}"))),
        }
    }

    fn compile_conv(
        &mut self,
        n: &NodeProto,
        consumers: &HashMap<String, usize>,
        next: Option<&NodeProto>,
    ) -> Result<bool> {
        let (x, (c, h, w)) = self.runtime(n, 0)?;
        let (wd, wv) = self.floats(n, 1, "weight")?.ok_or_else(|| self.bad(n, "no weight"))?;
        if wd.len() != 4 {
            return Err(self.bad(n, format!("weight of shape {wd:?}: only 2D convolutions are supported")));
        }
        let group = attr_int(n, "group", 1);
        let group = usize::try_from(group)
            .ok()
            .filter(|&g| (1..=c.max(1)).contains(&g))
            .ok_or_else(|| self.bad(n, format!("group {group}: expected 1..={c} (the input's channels)")))?;
        if group.checked_mul(wd[1]) != Some(c) {
            return Err(self.bad(n, format!("weight {wd:?} with group {group} does not fit an input of {c} channels")));
        }
        let kernel = self.spatial_attr(n, "kernel_shape", [wd[2], wd[3]])?;
        if kernel != [wd[2], wd[3]] {
            return Err(self.bad(n, format!("kernel_shape {kernel:?} differs from the weight's {:?}", &wd[2..])));
        }
        let stride = self.spatial_attr(n, "strides", [1, 1])?;
        let dilation = self.spatial_attr(n, "dilations", [1, 1])?;
        let mut pads = self.pads_attr(n)?;
        match attr_str(n, "auto_pad", "NOTSET").as_str() {
            "NOTSET" | "VALID" => {}
            mode @ ("SAME_UPPER" | "SAME_LOWER") => {
                for (i, n_in) in [h, w].into_iter().enumerate() {
                    let out = n_in.div_ceil(stride[i]);
                    let total = ((out - 1) * stride[i] + dilation[i] * (kernel[i] - 1) + 1).saturating_sub(n_in);
                    let (small, big) = (total / 2, total - total / 2);
                    (pads[i], pads[i + 2]) = if mode == "SAME_UPPER" { (small, big) } else { (big, small) };
                }
            }
            other => return Err(self.bad(n, format!("auto_pad {other} is not supported"))),
        }
        let g = ConvGeometry { out_c: wd[0], in_per_group: wd[1], kernel, stride, pads, dilation, group };
        if g.in_c() != c || !g.out_c.is_multiple_of(group) || wv.len() != g.weight_len() {
            return Err(self.bad(n, format!("weight {wd:?} with group {group} does not fit an input of {c} channels")));
        }
        let b = match self.floats(n, 2, "bias")? {
            Some((_, b)) if b.len() == g.out_c => b,
            Some((d, _)) => return Err(self.bad(n, format!("bias of shape {d:?}, expected [{}]", g.out_c))),
            None => vec![0.0; g.out_c],
        };
        let (oh, ow) =
            g.output_size(h, w).ok_or_else(|| self.bad(n, format!("kernel does not fit the {h}x{w} input")))?;
        // Fuse a following activation that is this output's only consumer.
        let out = n.outputs.first().cloned().unwrap_or_default();
        let mut act = Activation::Identity;
        let mut fused = false;
        if let Some(nx) = next {
            if consumers.get(&out) == Some(&1) && nx.inputs.first() == Some(&out) {
                if let Some(a) = self.activation(nx)? {
                    act = a;
                    fused = true;
                }
            }
        }
        let step = Step::Conv { x, w: wv, b, g, act };
        if fused {
            let nx = next.ok_or_else(|| self.bad(n, "fused node vanished"))?;
            self.push(nx, step, (g.out_c, oh, ow))?;
        } else {
            self.push(n, step, (g.out_c, oh, ow))?;
        }
        Ok(fused)
    }

    /// The activation an elementwise node computes, `None` if it is not one.
    fn activation(&self, n: &NodeProto) -> Result<Option<Activation>> {
        Ok(Some(match n.op_type.as_str() {
            "Relu" => Activation::Relu,
            "Sigmoid" => Activation::Sigmoid,
            "HardSwish" => Activation::HardSwish,
            "HardSigmoid" => Activation::HardSigmoid(attr_float(n, "alpha", 0.2), attr_float(n, "beta", 0.5)),
            "LeakyRelu" => Activation::LeakyRelu(attr_float(n, "alpha", 0.01)),
            "Clip" => {
                let scalar = |idx: usize, attr: &str, default: f32| -> Result<f32> {
                    match self.floats(n, idx, "clip bound")? {
                        Some((_, v)) if v.len() == 1 => Ok(v[0]),
                        Some(_) => Err(self.bad(n, "clip bounds must be scalars")),
                        None => Ok(attr_float(n, attr, default)),
                    }
                };
                Activation::Clip(scalar(1, "min", f32::NEG_INFINITY)?, scalar(2, "max", f32::INFINITY)?)
            }
            _ => return Ok(None),
        }))
    }

    fn compile_conv_transpose(&mut self, n: &NodeProto) -> Result<()> {
        let (x, (c, h, w)) = self.runtime(n, 0)?;
        let (wd, wv) = self.floats(n, 1, "weight")?.ok_or_else(|| self.bad(n, "no weight"))?;
        if wd.len() != 4 || wd[0] != c {
            return Err(self.bad(n, format!("weight of shape {wd:?} does not fit an input of {c} channels (2D)")));
        }
        if attr_int(n, "group", 1) != 1 {
            return Err(self.bad(n, "grouped transposed convolution is not supported"));
        }
        if n.attr("output_shape").is_some() || !matches!(attr_str(n, "auto_pad", "NOTSET").as_str(), "NOTSET" | "VALID")
        {
            return Err(self.bad(n, "output_shape/auto_pad are not supported; give explicit pads"));
        }
        let g = ConvTransposeGeometry {
            in_c: c,
            out_c: wd[1],
            kernel: self.spatial_attr(n, "kernel_shape", [wd[2], wd[3]])?,
            stride: self.spatial_attr(n, "strides", [1, 1])?,
            pads: self.pads_attr(n)?,
            dilation: self.spatial_attr(n, "dilations", [1, 1])?,
            output_padding: match attr_ints(n, "output_padding") {
                None => [0, 0],
                Some(v) if v.len() == 2 && v.iter().all(|&p| (0..=MAX_ATTR).contains(&p)) => {
                    [v[0] as usize, v[1] as usize]
                }
                Some(v) => return Err(self.bad(n, format!("output_padding {v:?}"))),
            },
        };
        if g.kernel != [wd[2], wd[3]] {
            return Err(self.bad(n, "kernel_shape differs from the weight"));
        }
        let b = match self.floats(n, 2, "bias")? {
            Some((_, b)) if b.len() == g.out_c => b,
            Some((d, _)) => return Err(self.bad(n, format!("bias of shape {d:?}, expected [{}]", g.out_c))),
            None => vec![0.0; g.out_c],
        };
        let (oh, ow) = g.output_size(h, w).ok_or_else(|| self.bad(n, "pads crop the whole output"))?;
        self.push(n, Step::ConvTranspose { x, w: wv, b, g }, (g.out_c, oh, ow))
    }

    fn compile_resize(&mut self, n: &NodeProto) -> Result<()> {
        let (x, (c, h, w)) = self.runtime(n, 0)?;
        let coord = match attr_str(n, "coordinate_transformation_mode", "half_pixel").as_str() {
            "half_pixel" => CoordinateMode::HalfPixel,
            "pytorch_half_pixel" => CoordinateMode::PytorchHalfPixel,
            "align_corners" => CoordinateMode::AlignCorners,
            "asymmetric" => CoordinateMode::Asymmetric,
            other => return Err(self.bad(n, format!("coordinate_transformation_mode {other} is not supported"))),
        };
        let mode =
            match (attr_str(n, "mode", "nearest").as_str(), attr_str(n, "nearest_mode", "round_prefer_floor").as_str())
            {
                ("linear", _) => ResizeMode::Linear,
                ("nearest", "floor") => ResizeMode::NearestFloor,
                ("nearest", "round_prefer_floor") => ResizeMode::NearestRoundPreferFloor,
                (m, nm) => return Err(self.bad(n, format!("mode {m} (nearest_mode {nm}) is not supported"))),
            };
        // Inputs: X, roi, scales, sizes (opset >= 11).
        let (oh, ow) = if let Some(t) = self.constant(n, 3)? {
            match &t.data {
                TensorData::Int(s) if s.len() == 4 && s[0] == 1 && s[1] == c as i64 && s[2] > 0 && s[3] > 0 => {
                    (s[2] as usize, s[3] as usize)
                }
                _ => return Err(self.bad(n, format!("sizes must be [1, {c}, H, W]"))),
            }
        } else if let Some((_, s)) = self.floats(n, 2, "scales")? {
            if s.len() != 4 || s[0] != 1.0 || s[1] != 1.0 || !(s[2] > 0.0 && s[3] > 0.0) {
                return Err(self.bad(n, "scales must be [1, 1, sy, sx] with positive sy, sx"));
            }
            ((h as f32 * s[2]).floor() as usize, (w as f32 * s[3]).floor() as usize)
        } else {
            return Err(self.bad(n, "neither sizes nor scales given"));
        };
        if oh == 0 || ow == 0 {
            return Err(self.bad(n, "empty output"));
        }
        self.push(n, Step::Resize { x, h: oh, w: ow, mode, coord }, (c, oh, ow))
    }

    fn compile_node(
        &mut self,
        n: &NodeProto,
        consumers: &HashMap<String, usize>,
        next: Option<&NodeProto>,
    ) -> Result<bool> {
        if !(n.domain.is_empty() || n.domain == "ai.onnx") {
            return Err(self.bad(n, format!("operator domain `{}` is not supported", n.domain)));
        }
        match n.op_type.as_str() {
            "Conv" => return self.compile_conv(n, consumers, next),
            "ConvTranspose" => self.compile_conv_transpose(n)?,
            "Resize" => self.compile_resize(n)?,
            "Identity" | "Dropout" => self.alias(n)?,
            "Constant" => {
                let t = match n.attr("value") {
                    Some(Attribute::Tensor(t)) => t.clone(),
                    Some(Attribute::Float(f)) => TensorProto {
                        name: String::new(),
                        dims: vec![],
                        data_type: dtype::FLOAT,
                        data: TensorData::Float(vec![*f]),
                    },
                    Some(Attribute::Floats(f)) => TensorProto {
                        name: String::new(),
                        dims: vec![f.len()],
                        data_type: dtype::FLOAT,
                        data: TensorData::Float(f.clone()),
                    },
                    Some(Attribute::Ints(v)) => TensorProto {
                        name: String::new(),
                        dims: vec![v.len()],
                        data_type: dtype::INT64,
                        data: TensorData::Int(v.clone()),
                    },
                    _ => return Err(self.bad(n, "only value/value_float(s)/value_ints constants are supported")),
                };
                let out = n.outputs.first().ok_or_else(|| self.bad(n, "no output"))?;
                self.values.insert(out.clone(), Known::Const(t));
            }
            "Cast" => {
                let to = attr_int(n, "to", 0);
                let src = n.inputs.first().ok_or_else(|| self.bad(n, "no input"))?;
                let v = match self.get(n, src)?.clone() {
                    Known::Const(mut t) => {
                        t.data = match (to, t.data) {
                            (dtype::FLOAT | dtype::FLOAT16 | dtype::DOUBLE, TensorData::Float(v)) => {
                                TensorData::Float(v)
                            }
                            (dtype::FLOAT | dtype::FLOAT16 | dtype::DOUBLE, TensorData::Int(v)) => {
                                TensorData::Float(v.iter().map(|&i| i as f32).collect())
                            }
                            (dtype::INT64 | dtype::INT32, TensorData::Int(v)) => TensorData::Int(v),
                            _ => return Err(self.bad(n, format!("cast of a constant to type {to} is not supported"))),
                        };
                        t.data_type = to;
                        Known::Const(t)
                    }
                    rt @ Known::Runtime { .. } if to == dtype::FLOAT => rt,
                    Known::Runtime { .. } => {
                        return Err(self.bad(n, "feature maps are f32; casts to other types are not supported"))
                    }
                };
                let out = n.outputs.first().ok_or_else(|| self.bad(n, "no output"))?;
                self.values.insert(out.clone(), v);
            }
            "Add" | "Sub" | "Mul" | "Div" => {
                let op = match n.op_type.as_str() {
                    "Add" => BinaryOp::Add,
                    "Sub" => BinaryOp::Sub,
                    "Mul" => BinaryOp::Mul,
                    _ => BinaryOp::Div,
                };
                let (a, sa) = self.operand(n, 0)?;
                let (b, sb) = self.operand(n, 1)?;
                if matches!((&a, &b), (Operand::Const(_), Operand::Const(_))) {
                    return Err(self.bad(n, "arithmetic on two constants is not folded; simplify the model"));
                }
                let shape = broadcast_shape(sa, sb)
                    .ok_or_else(|| self.bad(n, format!("shapes {sa:?} and {sb:?} do not broadcast")))?;
                self.push(n, Step::Binary { a, b, op }, shape)?;
            }
            "GlobalAveragePool" => {
                let (x, (c, _, _)) = self.runtime(n, 0)?;
                self.push(n, Step::GlobalAveragePool { x }, (c, 1, 1))?;
            }
            "Softmax" => {
                let (x, shape) = self.runtime(n, 0)?;
                let axis = attr_int(n, "axis", -1);
                let ok = axis == 1 || axis == -3 || (shape.1 == 1 && shape.2 == 1 && axis == -1);
                if !ok {
                    return Err(
                        self.bad(n, format!("softmax over axis {axis}: only the channel axis (1) is supported"))
                    );
                }
                self.push(n, Step::Softmax { x }, shape)?;
            }
            "Concat" => {
                if attr_int(n, "axis", 0) != 1 && attr_int(n, "axis", 0) != -3 {
                    return Err(self.bad(n, "only concatenation along channels (axis 1) is supported"));
                }
                let mut xs = Vec::new();
                let (mut c, mut hw) = (0, None);
                for i in 0..n.inputs.len() {
                    let (x, (ci, h, w)) = self.runtime(n, i)?;
                    if *hw.get_or_insert((h, w)) != (h, w) {
                        return Err(self.bad(n, "inputs differ in height or width"));
                    }
                    xs.push(x);
                    c += ci;
                }
                let (h, w) = hw.ok_or_else(|| self.bad(n, "no inputs"))?;
                self.push(n, Step::Concat { xs }, (c, h, w))?;
            }
            _ => {
                if let Some(act) = self.activation(n)? {
                    let (x, shape) = self.runtime(n, 0)?;
                    self.push(n, Step::Unary { x, act }, shape)?;
                } else {
                    return Err(self.bad(
                        n,
                        format!("operator {} is not supported (supported: {})", n.op_type, SUPPORTED_OPS.join(", ")),
                    ));
                }
            }
        }
        Ok(false)
    }
}

impl Network {
    /// Reads and compiles an ONNX file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let model = ModelProto::read(path)?;
        Self::compile(&model, path)
    }

    /// Decodes and compiles ONNX bytes; `path` names them in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let model = ModelProto::decode(bytes)
            .map_err(|e| VisionError::BadModel { path: path.to_path_buf(), reason: format!("not ONNX: {}", e.0) })?;
        Self::compile(&model, path)
    }

    /// Compiles a decoded model.
    pub(crate) fn compile(model: &ModelProto, path: &Path) -> Result<Self> {
        let bad = |reason: String| VisionError::BadModel { path: path.to_path_buf(), reason };
        let g = &model.graph;
        let init_names: std::collections::HashSet<&str> = g.initializers.iter().map(|t| t.name.as_str()).collect();
        let inputs: Vec<_> = g.inputs.iter().filter(|i| !init_names.contains(i.name.as_str())).collect();
        let [input] = inputs.as_slice() else {
            return Err(bad(format!("{} graph inputs; one image input [1, 3, H, W] was expected", inputs.len())));
        };
        if input.elem_type != dtype::FLOAT {
            return Err(bad(format!("input `{}` has element type {}, expected float", input.name, input.elem_type)));
        }
        let dims: Option<Vec<usize>> = input.dims.iter().copied().collect();
        let shape = dims
            .as_deref()
            .filter(|d| d.len() == 4 && d[0] == 1 && d[1..].iter().all(|&v| v > 0))
            .and_then(chw)
            .filter(|&s| shape_fits(s))
            .ok_or_else(|| {
                bad(format!(
                    "input `{}` has shape {:?}; a fixed [1, C, H, W] was expected (at most {MAX_SIDE} per side, {MAX_ELEMENTS} values)",
                    input.name, input.dims
                ))
            })?;
        let [output] = g.outputs.as_slice() else {
            return Err(bad(format!("{} graph outputs; one score map was expected", g.outputs.len())));
        };
        let mut c = Compiler { path, values: HashMap::new(), steps: Vec::new(), shapes: vec![shape] };
        c.values.insert(input.name.clone(), Known::Runtime { id: 0, shape });
        for t in &g.initializers {
            c.values.insert(t.name.clone(), Known::Const(t.clone()));
        }
        let mut consumers: HashMap<String, usize> = HashMap::new();
        for n in &g.nodes {
            for i in n.inputs.iter().filter(|s| !s.is_empty()) {
                *consumers.entry(i.clone()).or_default() += 1;
            }
        }
        *consumers.entry(output.name.clone()).or_default() += 1;
        let mut i = 0;
        while i < g.nodes.len() {
            let fused = c.compile_node(&g.nodes[i], &consumers, g.nodes.get(i + 1))?;
            i += if fused { 2 } else { 1 };
        }
        let (out_id, out_shape) = match c.values.get(&output.name) {
            Some(Known::Runtime { id, shape }) => (*id, *shape),
            Some(Known::Const(_)) => return Err(bad(format!("output `{}` is a constant", output.name))),
            None => return Err(bad(format!("output `{}` is not computed by any node", output.name))),
        };
        // Last use of each value; drop it after that step (never the output).
        let n_values = c.shapes.len();
        let mut last = vec![None; n_values];
        for (si, (step, _)) in c.steps.iter().enumerate() {
            for v in step_inputs(step) {
                last[v] = Some(si);
            }
        }
        let mut drops = vec![Vec::new(); c.steps.len()];
        for (v, l) in last.iter().enumerate() {
            if let Some(si) = l {
                if v != out_id {
                    drops[*si].push(v);
                }
            }
        }
        Ok(Network {
            steps: c.steps,
            drops,
            n_values,
            input: 0,
            output: out_id,
            input_shape: shape,
            output_shape: out_shape,
            name: path.display().to_string(),
        })
    }

    /// The input's `(channels, height, width)`.
    pub fn input_shape(&self) -> (usize, usize, usize) {
        self.input_shape
    }

    /// The output's `(channels, height, width)`.
    pub fn output_shape(&self) -> (usize, usize, usize) {
        self.output_shape
    }

    /// Number of compiled steps (after folding and fusion).
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether the network has no steps (output = input).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Runs the network on `input` (which must have [`Self::input_shape`]).
    pub fn run(&self, input: Tensor, kernels: Kernels) -> Result<Tensor> {
        self.run_timed(input, kernels, &mut |_, _| {})
    }

    /// As [`Self::run`], also returning the time per step kind (e.g. `conv 1x1`,
    /// `conv 3x3 depthwise`), in ms, for the benchmark's breakdown.
    pub fn run_profiled(&self, input: Tensor, kernels: Kernels) -> Result<(Tensor, Vec<(String, f64)>)> {
        let mut times: Vec<(String, f64)> = Vec::new();
        let out = self.run_timed(input, kernels, &mut |step, ms| {
            let kind = step_kind(step);
            match times.iter_mut().find(|(k, _)| *k == kind) {
                Some((_, t)) => *t += ms,
                None => times.push((kind, ms)),
            }
        })?;
        times.sort_by(|a, b| b.1.total_cmp(&a.1));
        Ok((out, times))
    }

    fn run_timed(&self, input: Tensor, kernels: Kernels, on_step: &mut dyn FnMut(&Step, f64)) -> Result<Tensor> {
        if input.shape() != self.input_shape || input.data.len() != input.c * input.h * input.w {
            let (c, h, w) = self.input_shape;
            return Err(VisionError::SizeMismatch {
                what: "network input (channels x height, width)",
                width: w,
                height: c * h,
                got_width: input.w,
                got_height: input.c * input.h,
            });
        }
        let mut values: Vec<Option<Tensor>> = vec![None; self.n_values];
        values[self.input] = Some(input);
        for (si, (step, out)) in self.steps.iter().enumerate() {
            let start = std::time::Instant::now();
            let y = eval(step, &values, kernels);
            on_step(step, start.elapsed().as_secs_f64() * 1e3);
            values[*out] = Some(y);
            for &v in &self.drops[si] {
                values[v] = None;
            }
        }
        values[self.output]
            .take()
            .ok_or(VisionError::BadModel { path: PathBuf::from(&self.name), reason: "output was not computed".into() })
    }
}

/// A short name of what a step computes, for profiles.
fn step_kind(step: &Step) -> String {
    match step {
        Step::Conv { g, .. } => {
            let kind = if g.group > 1 && g.in_per_group == 1 { " depthwise" } else { "" };
            format!("conv {}x{} s{}{kind}", g.kernel[0], g.kernel[1], g.stride[0])
        }
        Step::ConvTranspose { .. } => "conv transpose".into(),
        Step::Unary { .. } => "activation".into(),
        Step::Binary { op, .. } => format!("{op:?}").to_lowercase(),
        Step::GlobalAveragePool { .. } => "global average pool".into(),
        Step::Resize { .. } => "resize".into(),
        Step::Softmax { .. } => "softmax".into(),
        Step::Concat { .. } => "concat".into(),
    }
}

fn step_inputs(step: &Step) -> Vec<usize> {
    match step {
        Step::Conv { x, .. }
        | Step::ConvTranspose { x, .. }
        | Step::Unary { x, .. }
        | Step::GlobalAveragePool { x }
        | Step::Resize { x, .. }
        | Step::Softmax { x } => vec![*x],
        Step::Binary { a, b, .. } => [a, b]
            .iter()
            .filter_map(|o| match o {
                Operand::Value(v) => Some(*v),
                Operand::Const(_) => None,
            })
            .collect(),
        Step::Concat { xs } => xs.clone(),
    }
}

/// One step on values whose shapes the compiler checked.
fn eval(step: &Step, values: &[Option<Tensor>], kernels: Kernels) -> Tensor {
    static EMPTY: Tensor = Tensor { c: 0, h: 0, w: 0, data: Vec::new() };
    let get = |id: usize| values[id].as_ref().unwrap_or(&EMPTY);
    let fast = kernels != Kernels::Reference;
    let isa = if kernels == Kernels::Fast { Isa::Best } else { Isa::Portable };
    match step {
        Step::Conv { x, w, b, g, act } => {
            if fast {
                conv(get(*x), w, b, g, *act, isa)
            } else {
                conv_reference(get(*x), w, b, g, *act)
            }
        }
        Step::ConvTranspose { x, w, b, g } => {
            if fast {
                conv_transpose(get(*x), w, b, g)
            } else {
                conv_transpose_reference(get(*x), w, b, g)
            }
        }
        Step::Unary { x, act } => {
            let mut y = get(*x).clone();
            act.apply_slice(&mut y.data);
            y
        }
        Step::Binary { a, b, op } => {
            fn pick<'a>(o: &'a Operand, values: &'a [Option<Tensor>], empty: &'a Tensor) -> &'a Tensor {
                match o {
                    Operand::Value(v) => values[*v].as_ref().unwrap_or(empty),
                    Operand::Const(t) => t,
                }
            }
            binary(*op, pick(a, values, &EMPTY), pick(b, values, &EMPTY)).unwrap_or_else(|| EMPTY.clone())
        }
        Step::GlobalAveragePool { x } => global_average_pool(get(*x)),
        Step::Resize { x, h, w, mode, coord } => {
            if fast {
                resize(get(*x), *h, *w, *mode, *coord)
            } else {
                resize_reference(get(*x), *h, *w, *mode, *coord)
            }
        }
        Step::Softmax { x } => softmax_channels(get(*x)),
        Step::Concat { xs } => {
            let parts: Vec<&Tensor> = xs.iter().map(|&v| get(v)).collect();
            let (h, w) = parts.first().map(|t| (t.h, t.w)).unwrap_or((0, 0));
            let data: Vec<f32> = parts.iter().flat_map(|t| t.data.iter().copied()).collect();
            Tensor { c: parts.iter().map(|t| t.c).sum(), h, w, data }
        }
    }
}
