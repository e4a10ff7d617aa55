//! A reader for the part of the ONNX format an inference graph needs: the protobuf wire format
//! decoded by hand (no code generator, no dependency), into [`ModelProto`] with its graph, nodes,
//! attributes, initializers and input/output shapes.
//!
//! Field numbers are those of `onnx.proto` (ONNX IR version 3 onwards). Unknown fields are
//! skipped, as protobuf readers do; what the interpreter needs and cannot find becomes an error
//! naming the file and the missing piece. Tensors stored outside the file (`data_location =
//! EXTERNAL`) are rejected: the models this reads are small.

use std::path::Path;

/// Why bytes are not an ONNX model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError(pub String);

type Res<T> = std::result::Result<T, DecodeError>;

fn err<T>(msg: impl Into<String>) -> Res<T> {
    Err(DecodeError(msg.into()))
}

/// A protobuf field value as it appears on the wire.
#[derive(Debug, Clone, Copy)]
enum Wire<'a> {
    Varint(u64),
    Fixed64(u64),
    Bytes(&'a [u8]),
    Fixed32(u32),
}

/// Iterates the `(field number, value)` pairs of one protobuf message.
struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn varint(&mut self) -> Res<u64> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let Some(&b) = self.buf.get(self.pos) else { return err("truncated varint") };
            self.pos += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b < 0x80 {
                return Ok(v);
            }
        }
        err("varint longer than 10 bytes")
    }

    fn take(&mut self, n: usize) -> Res<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        let Some(end) = end else { return err(format!("field of {n} bytes runs past the end of its message")) };
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn next_field(&mut self) -> Res<Option<(u32, Wire<'a>)>> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = (key >> 3) as u32;
        let value = match key & 7 {
            0 => Wire::Varint(self.varint()?),
            1 => {
                Wire::Fixed64(u64::from_le_bytes(self.take(8)?.try_into().map_err(|_| DecodeError("fixed64".into()))?))
            }
            2 => {
                let n = self.varint()?;
                let n = usize::try_from(n).map_err(|_| DecodeError("length does not fit in memory".into()))?;
                Wire::Bytes(self.take(n)?)
            }
            5 => {
                Wire::Fixed32(u32::from_le_bytes(self.take(4)?.try_into().map_err(|_| DecodeError("fixed32".into()))?))
            }
            t => return err(format!("unsupported protobuf wire type {t} (field {field})")),
        };
        Ok(Some((field, value)))
    }
}

fn for_each<'a>(buf: &'a [u8], mut f: impl FnMut(u32, Wire<'a>) -> Res<()>) -> Res<()> {
    let mut it = Fields::new(buf);
    while let Some((field, v)) = it.next_field()? {
        f(field, v)?;
    }
    Ok(())
}

fn bytes<'a>(v: Wire<'a>, what: &str) -> Res<&'a [u8]> {
    match v {
        Wire::Bytes(b) => Ok(b),
        _ => err(format!("{what}: expected a length-delimited field")),
    }
}

fn string(v: Wire<'_>, what: &str) -> Res<String> {
    let b = bytes(v, what)?;
    String::from_utf8(b.to_vec()).map_err(|_| DecodeError(format!("{what}: not UTF-8")))
}

fn int(v: Wire<'_>, what: &str) -> Res<i64> {
    match v {
        Wire::Varint(x) => Ok(x as i64),
        _ => err(format!("{what}: expected a varint")),
    }
}

/// Appends a repeated varint field, packed or not.
fn push_ints(v: Wire<'_>, out: &mut Vec<i64>, what: &str) -> Res<()> {
    match v {
        Wire::Varint(x) => out.push(x as i64),
        Wire::Bytes(b) => {
            let mut it = Fields::new(b);
            while it.pos < b.len() {
                out.push(it.varint()? as i64);
            }
        }
        _ => return err(format!("{what}: expected varints")),
    }
    Ok(())
}

/// Appends a repeated float field, packed or not.
fn push_floats(v: Wire<'_>, out: &mut Vec<f32>, what: &str) -> Res<()> {
    match v {
        Wire::Fixed32(x) => out.push(f32::from_bits(x)),
        Wire::Bytes(b) if b.len() % 4 == 0 => {
            out.extend(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        }
        _ => return err(format!("{what}: expected 32-bit floats")),
    }
    Ok(())
}

/// ONNX `TensorProto.DataType` values this reader converts.
pub mod dtype {
    /// 32-bit float.
    pub const FLOAT: i64 = 1;
    /// Unsigned byte.
    pub const UINT8: i64 = 2;
    /// Signed byte.
    pub const INT8: i64 = 3;
    /// 32-bit integer.
    pub const INT32: i64 = 6;
    /// 64-bit integer.
    pub const INT64: i64 = 7;
    /// IEEE half precision.
    pub const FLOAT16: i64 = 10;
    /// 64-bit float.
    pub const DOUBLE: i64 = 11;
}

/// The values of a constant tensor, widened to one of two element types.
#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    /// Floating point (FLOAT, FLOAT16, DOUBLE), as f32.
    Float(Vec<f32>),
    /// Integers (INT64, INT32, INT8, UINT8), as i64.
    Int(Vec<i64>),
}

impl TensorData {
    /// The number of elements.
    pub fn len(&self) -> usize {
        match self {
            TensorData::Float(v) => v.len(),
            TensorData::Int(v) => v.len(),
        }
    }
}

/// A constant tensor (initializer or attribute value).
#[derive(Debug, Clone, PartialEq)]
pub struct TensorProto {
    /// Its name (graph-wide for initializers).
    pub name: String,
    /// Dimensions (empty for a scalar).
    pub dims: Vec<usize>,
    /// The ONNX element type it was stored as (see [`dtype`]).
    pub data_type: i64,
    /// Its values.
    pub data: TensorData,
}

/// IEEE half -> f32 (exact: every half is a float).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal half: normalise into a float.
            let shift = m.leading_zeros() - 21; // bring bit 10 up to the implicit position
            let m = (m << shift) & 0x3ff;
            sign | ((127 - 15 + 1 - shift) << 23) | (m << 13)
        }
        (31, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

fn decode_tensor(buf: &[u8]) -> Res<TensorProto> {
    let mut name = String::new();
    let mut dims = Vec::new();
    let mut data_type = 0;
    let mut floats = Vec::new();
    let mut int32 = Vec::new();
    let mut int64 = Vec::new();
    let mut doubles: Vec<f64> = Vec::new();
    let mut raw: Option<&[u8]> = None;
    let mut external = false;
    for_each(buf, |field, v| {
        match field {
            1 => push_ints(v, &mut dims, "tensor dims")?,
            2 => data_type = int(v, "tensor data_type")?,
            4 => push_floats(v, &mut floats, "tensor float_data")?,
            5 => push_ints(v, &mut int32, "tensor int32_data")?,
            7 => push_ints(v, &mut int64, "tensor int64_data")?,
            8 => name = string(v, "tensor name")?,
            9 => raw = Some(bytes(v, "tensor raw_data")?),
            10 => match v {
                Wire::Fixed64(x) => doubles.push(f64::from_bits(x)),
                Wire::Bytes(b) if b.len() % 8 == 0 => doubles.extend(
                    b.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])),
                ),
                _ => return err("tensor double_data: expected 64-bit floats"),
            },
            14 => external = int(v, "tensor data_location")? == 1,
            _ => {}
        }
        Ok(())
    })?;
    let what = if name.is_empty() { "unnamed tensor".to_string() } else { format!("tensor `{name}`") };
    if external {
        return err(format!("{what}: data stored outside the file is not supported"));
    }
    let dims: Vec<usize> = dims
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| DecodeError(format!("{what}: negative dimension {d}"))))
        .collect::<Res<_>>()?;
    let count = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    let Some(count) = count else { return err(format!("{what}: dimensions overflow")) };
    let data = match (data_type, raw) {
        (dtype::FLOAT, Some(r)) => {
            TensorData::Float(r.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        }
        (dtype::FLOAT, None) => TensorData::Float(floats),
        (dtype::FLOAT16, Some(r)) => {
            TensorData::Float(r.chunks_exact(2).map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]]))).collect())
        }
        (dtype::FLOAT16, None) => TensorData::Float(int32.iter().map(|&b| f16_to_f32(b as u16)).collect()),
        (dtype::DOUBLE, Some(r)) => TensorData::Float(
            r.chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
                .collect(),
        ),
        (dtype::DOUBLE, None) => TensorData::Float(doubles.iter().map(|&d| d as f32).collect()),
        (dtype::INT64, Some(r)) => TensorData::Int(
            r.chunks_exact(8).map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect(),
        ),
        (dtype::INT64, None) => TensorData::Int(int64),
        (dtype::INT32, Some(r)) => {
            TensorData::Int(r.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as i64).collect())
        }
        (dtype::INT32, None) => TensorData::Int(int32.iter().map(|&v| v as i32 as i64).collect()),
        (dtype::INT8, Some(r)) => TensorData::Int(r.iter().map(|&b| b as i8 as i64).collect()),
        (dtype::UINT8, Some(r)) => TensorData::Int(r.iter().map(|&b| b as i64).collect()),
        (dtype::INT8 | dtype::UINT8, None) => TensorData::Int(int32),
        (t, _) => return err(format!("{what}: element type {t} is not supported")),
    };
    if data.len() != count {
        return err(format!("{what}: {} values for dimensions {dims:?} ({count} expected)", data.len()));
    }
    Ok(TensorProto { name, dims, data_type, data })
}

/// A node attribute value.
#[derive(Debug, Clone, PartialEq)]
pub enum Attribute {
    /// FLOAT.
    Float(f32),
    /// INT.
    Int(i64),
    /// STRING.
    String(String),
    /// TENSOR.
    Tensor(TensorProto),
    /// FLOATS.
    Floats(Vec<f32>),
    /// INTS.
    Ints(Vec<i64>),
    /// Any other kind (graphs, sparse tensors, type protos): kept only by name.
    Other,
}

/// One operator application.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeProto {
    /// Input value names; an empty name is an omitted optional input.
    pub inputs: Vec<String>,
    /// Output value names.
    pub outputs: Vec<String>,
    /// The node's name (may be empty).
    pub name: String,
    /// The operator, e.g. `Conv`.
    pub op_type: String,
    /// The operator's domain (empty = the default ONNX domain).
    pub domain: String,
    /// Attributes by name, in file order.
    pub attributes: Vec<(String, Attribute)>,
}

impl NodeProto {
    /// The attribute called `name`.
    pub fn attr(&self, name: &str) -> Option<&Attribute> {
        self.attributes.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }
}

fn decode_attribute(buf: &[u8]) -> Res<(String, Attribute)> {
    let mut name = String::new();
    let mut kind = 0i64;
    let (mut f, mut i, mut s, mut t) = (None, None, None, None);
    let (mut floats, mut ints) = (Vec::new(), Vec::new());
    for_each(buf, |field, v| {
        match field {
            1 => name = string(v, "attribute name")?,
            2 => match v {
                Wire::Fixed32(x) => f = Some(f32::from_bits(x)),
                _ => return err("attribute f: expected a float"),
            },
            3 => i = Some(int(v, "attribute i")?),
            4 => s = Some(bytes(v, "attribute s")?.to_vec()),
            5 => t = Some(decode_tensor(bytes(v, "attribute t")?)?),
            7 => push_floats(v, &mut floats, "attribute floats")?,
            8 => push_ints(v, &mut ints, "attribute ints")?,
            20 => kind = int(v, "attribute type")?,
            _ => {}
        }
        Ok(())
    })?;
    // AttributeProto.AttributeType: FLOAT 1, INT 2, STRING 3, TENSOR 4, FLOATS 6, INTS 7.
    let value = match kind {
        1 => Attribute::Float(f.unwrap_or(0.0)),
        2 => Attribute::Int(i.unwrap_or(0)),
        3 => Attribute::String(String::from_utf8_lossy(&s.unwrap_or_default()).into_owned()),
        4 => match t {
            Some(t) => Attribute::Tensor(t),
            None => return err(format!("attribute `{name}`: TENSOR without a value")),
        },
        6 => Attribute::Floats(floats),
        7 => Attribute::Ints(ints),
        _ => Attribute::Other,
    };
    Ok((name, value))
}

fn decode_node(buf: &[u8]) -> Res<NodeProto> {
    let mut node = NodeProto {
        inputs: Vec::new(),
        outputs: Vec::new(),
        name: String::new(),
        op_type: String::new(),
        domain: String::new(),
        attributes: Vec::new(),
    };
    for_each(buf, |field, v| {
        match field {
            1 => node.inputs.push(string(v, "node input")?),
            2 => node.outputs.push(string(v, "node output")?),
            3 => node.name = string(v, "node name")?,
            4 => node.op_type = string(v, "node op_type")?,
            5 => node.attributes.push(decode_attribute(bytes(v, "node attribute")?)?),
            7 => node.domain = string(v, "node domain")?,
            _ => {}
        }
        Ok(())
    })?;
    Ok(node)
}

/// A graph input or output: its name and, for tensors, the element type and dimensions
/// (`None` for a symbolic or missing dimension).
#[derive(Debug, Clone, PartialEq)]
pub struct ValueInfo {
    /// The value's name.
    pub name: String,
    /// Element type (see [`dtype`]); 0 if not a tensor.
    pub elem_type: i64,
    /// Dimensions, `None` where not a fixed number.
    pub dims: Vec<Option<usize>>,
}

fn decode_value_info(buf: &[u8]) -> Res<ValueInfo> {
    let mut info = ValueInfo { name: String::new(), elem_type: 0, dims: Vec::new() };
    for_each(buf, |field, v| {
        match field {
            1 => info.name = string(v, "value name")?,
            // TypeProto.tensor_type (1) -> Tensor { elem_type 1, shape 2 -> dim 1 -> dim_value 1 }
            2 => for_each(bytes(v, "value type")?, |f, v| {
                if f == 1 {
                    for_each(bytes(v, "tensor type")?, |f, v| {
                        match f {
                            1 => info.elem_type = int(v, "elem_type")?,
                            2 => for_each(bytes(v, "shape")?, |f, v| {
                                if f == 1 {
                                    let mut d = None;
                                    for_each(bytes(v, "dim")?, |f, v| {
                                        if f == 1 {
                                            d = usize::try_from(int(v, "dim_value")?).ok();
                                        }
                                        Ok(())
                                    })?;
                                    info.dims.push(d);
                                }
                                Ok(())
                            })?,
                            _ => {}
                        }
                        Ok(())
                    })?;
                }
                Ok(())
            })?,
            _ => {}
        }
        Ok(())
    })?;
    Ok(info)
}

/// The computation graph.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GraphProto {
    /// Its name.
    pub name: String,
    /// Nodes in file order (ONNX requires a topological order).
    pub nodes: Vec<NodeProto>,
    /// Constant tensors.
    pub initializers: Vec<TensorProto>,
    /// Graph inputs (may include initializers, in older files).
    pub inputs: Vec<ValueInfo>,
    /// Graph outputs.
    pub outputs: Vec<ValueInfo>,
}

fn decode_graph(buf: &[u8]) -> Res<GraphProto> {
    let mut g = GraphProto::default();
    for_each(buf, |field, v| {
        match field {
            1 => g.nodes.push(decode_node(bytes(v, "graph node")?)?),
            2 => g.name = string(v, "graph name")?,
            5 => g.initializers.push(decode_tensor(bytes(v, "graph initializer")?)?),
            11 => g.inputs.push(decode_value_info(bytes(v, "graph input")?)?),
            12 => g.outputs.push(decode_value_info(bytes(v, "graph output")?)?),
            _ => {}
        }
        Ok(())
    })?;
    Ok(g)
}

/// An ONNX model file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelProto {
    /// `ir_version`.
    pub ir_version: i64,
    /// Opset version of the default domain (0 if not declared).
    pub opset: i64,
    /// Who wrote the file.
    pub producer_name: String,
    /// The graph.
    pub graph: GraphProto,
}

impl ModelProto {
    /// Decodes a model from its bytes.
    pub fn decode(buf: &[u8]) -> Result<Self, DecodeError> {
        let mut m = ModelProto::default();
        let mut has_graph = false;
        for_each(buf, |field, v| {
            match field {
                1 => m.ir_version = int(v, "ir_version")?,
                2 => m.producer_name = string(v, "producer_name")?,
                7 => {
                    m.graph = decode_graph(bytes(v, "graph")?)?;
                    has_graph = true;
                }
                8 => {
                    let (mut domain, mut version) = (String::new(), 0);
                    for_each(bytes(v, "opset_import")?, |f, v| {
                        match f {
                            1 => domain = string(v, "opset domain")?,
                            2 => version = int(v, "opset version")?,
                            _ => {}
                        }
                        Ok(())
                    })?;
                    if domain.is_empty() || domain == "ai.onnx" {
                        m.opset = version;
                    }
                }
                _ => {}
            }
            Ok(())
        })?;
        if !has_graph || m.ir_version == 0 {
            return err("no ir_version or graph: not an ONNX model");
        }
        Ok(m)
    }

    /// Reads and decodes a model file.
    pub fn read(path: &Path) -> crate::Result<Self> {
        let buf = std::fs::read(path).map_err(|source| crate::VisionError::Io { path: path.to_path_buf(), source })?;
        Self::decode(&buf).map_err(|e| crate::VisionError::BadModel {
            path: path.to_path_buf(),
            reason: format!("not ONNX: {}", e.0),
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A minimal protobuf writer, for building test models.
    #[derive(Default)]
    pub struct Writer(pub Vec<u8>);

    impl Writer {
        fn varint(&mut self, mut v: u64) {
            loop {
                let b = (v & 0x7f) as u8;
                v >>= 7;
                if v == 0 {
                    self.0.push(b);
                    return;
                }
                self.0.push(b | 0x80);
            }
        }
        pub fn int(&mut self, field: u32, v: i64) -> &mut Self {
            self.varint((field as u64) << 3);
            self.varint(v as u64);
            self
        }
        pub fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
            self.varint(((field as u64) << 3) | 2);
            self.varint(b.len() as u64);
            self.0.extend_from_slice(b);
            self
        }
        pub fn str(&mut self, field: u32, s: &str) -> &mut Self {
            self.bytes(field, s.as_bytes())
        }
        pub fn msg(&mut self, field: u32, m: &Writer) -> &mut Self {
            self.bytes(field, &m.0)
        }
    }

    /// An f32 TensorProto (raw data).
    pub fn tensor_f32(name: &str, dims: &[usize], v: &[f32]) -> Writer {
        let mut t = Writer::default();
        for &d in dims {
            t.int(1, d as i64);
        }
        t.int(2, dtype::FLOAT).str(8, name);
        let raw: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        t.bytes(9, &raw);
        t
    }

    /// An int64 TensorProto (packed int64_data).
    pub fn tensor_i64(name: &str, v: &[i64]) -> Writer {
        let mut packed = Writer::default();
        for &x in v {
            packed.varint(x as u64);
        }
        let mut t = Writer::default();
        t.int(1, v.len() as i64).int(2, dtype::INT64).bytes(7, &packed.0).str(8, name);
        t
    }

    /// A ValueInfoProto for a float tensor of fixed dims.
    pub fn value_info(name: &str, dims: &[usize]) -> Writer {
        let mut shape = Writer::default();
        for &d in dims {
            let mut dim = Writer::default();
            dim.int(1, d as i64);
            shape.msg(1, &dim);
        }
        let mut tt = Writer::default();
        tt.int(1, dtype::FLOAT).msg(2, &shape);
        let mut ty = Writer::default();
        ty.msg(1, &tt);
        let mut vi = Writer::default();
        vi.str(1, name).msg(2, &ty);
        vi
    }

    /// A node; `ints` attributes as (name, values), `int` attributes as (name, value).
    pub fn node(op: &str, inputs: &[&str], outputs: &[&str], ints: &[(&str, &[i64])], int: &[(&str, i64)]) -> Writer {
        let mut n = Writer::default();
        for i in inputs {
            n.str(1, i);
        }
        for o in outputs {
            n.str(2, o);
        }
        n.str(3, outputs.first().copied().unwrap_or("")).str(4, op);
        for (name, vals) in ints {
            let mut a = Writer::default();
            a.str(1, name);
            for &v in vals.iter() {
                a.int(8, v);
            }
            a.int(20, 7);
            n.msg(5, &a);
        }
        for (name, v) in int {
            let mut a = Writer::default();
            a.str(1, name).int(3, *v).int(20, 2);
            n.msg(5, &a);
        }
        n
    }

    /// A model from nodes, initializers and one input/output.
    pub fn model(nodes: &[Writer], inits: &[Writer], input: Writer, output: Writer) -> Vec<u8> {
        let mut g = Writer::default();
        for n in nodes {
            g.msg(1, n);
        }
        g.str(2, "test");
        for t in inits {
            g.msg(5, t);
        }
        g.msg(11, &input).msg(12, &output);
        let mut opset = Writer::default();
        opset.str(1, "").int(2, 17);
        let mut m = Writer::default();
        m.int(1, 8).str(2, "rodyn test").msg(7, &g).msg(8, &opset);
        m.0
    }

    #[test]
    fn half_floats_convert_exactly() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x7bff), 65504.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24)); // smallest subnormal
        assert_eq!(f16_to_f32(0x03ff), 1023.0 * 2f32.powi(-24)); // largest subnormal
        assert_eq!(f16_to_f32(0x8000).to_bits(), 0x8000_0000);
        assert!(f16_to_f32(0x7c00).is_infinite() && f16_to_f32(0x7e00).is_nan());
        // Every half round-trips through its f32 value to the nearest-even half conversion's
        // inverse: spot-check monotonicity over all finite positive halves.
        let mut prev = -1.0f32;
        for h in 0u16..0x7c00 {
            let f = f16_to_f32(h);
            assert!(f > prev, "{h:#x}");
            prev = f;
        }
    }

    #[test]
    fn decodes_a_written_model() {
        let w = tensor_f32("w", &[2, 1, 1, 1], &[0.5, -1.5]);
        let n = node("Conv", &["x", "w"], &["y"], &[("kernel_shape", &[1, 1])], &[("group", 1)]);
        let bytes = model(&[n], &[w], value_info("x", &[1, 1, 4, 4]), value_info("y", &[1, 2, 4, 4]));
        let m = ModelProto::decode(&bytes).unwrap();
        assert_eq!((m.ir_version, m.opset), (8, 17));
        assert_eq!(m.graph.nodes.len(), 1);
        let node = &m.graph.nodes[0];
        assert_eq!(node.op_type, "Conv");
        assert_eq!(node.inputs, ["x", "w"]);
        assert_eq!(node.attr("kernel_shape"), Some(&Attribute::Ints(vec![1, 1])));
        assert_eq!(node.attr("group"), Some(&Attribute::Int(1)));
        assert_eq!(m.graph.initializers[0].data, TensorData::Float(vec![0.5, -1.5]));
        assert_eq!(m.graph.inputs[0].dims, vec![Some(1), Some(1), Some(4), Some(4)]);
    }

    #[test]
    fn truncated_or_random_bytes_are_errors_not_panics() {
        let w = tensor_f32("w", &[2, 1, 1, 1], &[0.5, -1.5]);
        let n = node("Conv", &["x", "w"], &["y"], &[], &[]);
        let bytes = model(&[n], &[w], value_info("x", &[1, 1, 4, 4]), value_info("y", &[1, 2, 4, 4]));
        for cut in 0..bytes.len() {
            let _ = ModelProto::decode(&bytes[..cut]); // must not panic
        }
        assert!(ModelProto::decode(&bytes[..bytes.len() - 3]).is_err());
        assert!(ModelProto::decode(b"\x89PNG\r\n\x1a\n not a model").is_err());
        assert!(ModelProto::decode(&[]).is_err());
        let mut state = 12345u64;
        for _ in 0..200 {
            let junk: Vec<u8> = (0..64)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (state >> 56) as u8
                })
                .collect();
            let _ = ModelProto::decode(&junk);
        }
    }

    #[test]
    fn a_tensor_whose_data_does_not_fit_its_dims_is_an_error() {
        let w = tensor_f32("w", &[3], &[0.5, -1.5]);
        let bytes = model(&[], &[w], value_info("x", &[1]), value_info("x", &[1]));
        let e = ModelProto::decode(&bytes).unwrap_err();
        assert!(e.0.contains("tensor `w`") && e.0.contains("2 values"), "{}", e.0);
    }
}
