//! ONNX models, written and read with std only: the few messages of `onnx.proto` (IR
//! version 8, opset 17) that an exported policy needs — `ModelProto`, `GraphProto`,
//! `NodeProto`, `AttributeProto`, `TensorProto`, `ValueInfoProto` and its type and shape,
//! `OperatorSetIdProto`, `StringStringEntryProto` — on the wire format of `protobuf.rs`.
//!
//! Own code, as for the TensorBoard writer, rather than a crate: the crates that model
//! all of `onnx.proto` either run `protoc` at build time (prost-build) or bring a large
//! generated file and its runtime (protobuf, onnx-protobuf) to the build, for some 200
//! lines of encoding. [`Model::decode`] reads the same subset back (unknown fields are
//! skipped, as protobuf parsers do); the tests check the encoding against it, and
//! `tests/onnx_export.rs` against onnxruntime and onnx's own checker.

use crate::protobuf::{
    Cursor, WIRE_FIXED32, WIRE_LEN, WIRE_VARINT, put_bytes, put_key, put_varint,
};

/// The ONNX IR version the writer declares (the one of opset 17).
pub const IR_VERSION: i64 = 8;
/// The opset of the default domain the writer declares.
pub const OPSET: i64 = 17;

/// `TensorProto.DataType` values pgrl writes.
pub const FLOAT: i32 = 1;
pub const INT64: i32 = 7;
pub const DOUBLE: i32 = 11;

/// An initializer (a constant tensor of the graph), little-endian in `raw_data`.
#[derive(Debug, Clone, PartialEq)]
pub struct Initializer {
    pub name: String,
    pub dims: Vec<i64>,
    pub data: TensorValues,
}

/// The values of a constant tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum TensorValues {
    Float(Vec<f32>),
    Double(Vec<f64>),
    Int64(Vec<i64>),
}

impl TensorValues {
    pub fn data_type(&self) -> i32 {
        match self {
            TensorValues::Float(_) => FLOAT,
            TensorValues::Double(_) => DOUBLE,
            TensorValues::Int64(_) => INT64,
        }
    }

    fn raw(&self) -> Vec<u8> {
        match self {
            TensorValues::Float(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorValues::Double(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorValues::Int64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    fn from_raw(data_type: i32, raw: &[u8]) -> Result<Self, String> {
        fn chunks<const N: usize>(raw: &[u8]) -> Result<Vec<[u8; N]>, String> {
            if !raw.len().is_multiple_of(N) {
                return Err(format!(
                    "raw_data of {} bytes is not whole {N}-byte values",
                    raw.len()
                ));
            }
            Ok(raw
                .chunks_exact(N)
                .map(|c| c.try_into().expect("chunks_exact"))
                .collect())
        }
        Ok(match data_type {
            FLOAT => TensorValues::Float(
                chunks::<4>(raw)?
                    .into_iter()
                    .map(f32::from_le_bytes)
                    .collect(),
            ),
            DOUBLE => TensorValues::Double(
                chunks::<8>(raw)?
                    .into_iter()
                    .map(f64::from_le_bytes)
                    .collect(),
            ),
            INT64 => TensorValues::Int64(
                chunks::<8>(raw)?
                    .into_iter()
                    .map(i64::from_le_bytes)
                    .collect(),
            ),
            other => return Err(format!("unsupported tensor data type {other}")),
        })
    }

    pub fn len(&self) -> usize {
        match self {
            TensorValues::Float(v) => v.len(),
            TensorValues::Double(v) => v.len(),
            TensorValues::Int64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A node's attribute value (the kinds pgrl writes).
#[derive(Debug, Clone, PartialEq)]
pub enum AttributeValue {
    Int(i64),
    Float(f32),
    Ints(Vec<i64>),
}

/// One operator of the graph.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Node {
    pub name: String,
    pub op_type: String,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub attributes: Vec<(String, AttributeValue)>,
}

/// One dimension of a graph input's or output's shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Dim {
    Fixed(i64),
    /// A named dimension the caller chooses (the batch).
    Param(String),
}

/// A graph input or output: a tensor of `elem_type` and `shape`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ValueInfo {
    pub name: String,
    pub elem_type: i32,
    pub shape: Vec<Dim>,
    pub doc: String,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Graph {
    pub name: String,
    pub doc: String,
    pub nodes: Vec<Node>,
    pub initializers: Vec<Initializer>,
    pub inputs: Vec<ValueInfo>,
    pub outputs: Vec<ValueInfo>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Model {
    pub ir_version: i64,
    /// (domain, version); "" is the default domain.
    pub opsets: Vec<(String, i64)>,
    pub producer_name: String,
    pub producer_version: String,
    pub doc: String,
    pub graph: Graph,
    /// `metadata_props`, in order.
    pub metadata: Vec<(String, String)>,
}

// Field numbers of onnx.proto.
mod field {
    pub const MODEL_IR_VERSION: u32 = 1;
    pub const MODEL_PRODUCER_NAME: u32 = 2;
    pub const MODEL_PRODUCER_VERSION: u32 = 3;
    pub const MODEL_DOC: u32 = 6;
    pub const MODEL_GRAPH: u32 = 7;
    pub const MODEL_OPSET_IMPORT: u32 = 8;
    pub const MODEL_METADATA_PROPS: u32 = 14;
    pub const GRAPH_NODE: u32 = 1;
    pub const GRAPH_NAME: u32 = 2;
    pub const GRAPH_INITIALIZER: u32 = 5;
    pub const GRAPH_DOC: u32 = 10;
    pub const GRAPH_INPUT: u32 = 11;
    pub const GRAPH_OUTPUT: u32 = 12;
    pub const NODE_INPUT: u32 = 1;
    pub const NODE_OUTPUT: u32 = 2;
    pub const NODE_NAME: u32 = 3;
    pub const NODE_OP_TYPE: u32 = 4;
    pub const NODE_ATTRIBUTE: u32 = 5;
    pub const ATTR_NAME: u32 = 1;
    pub const ATTR_F: u32 = 2;
    pub const ATTR_I: u32 = 3;
    pub const ATTR_INTS: u32 = 8;
    pub const ATTR_TYPE: u32 = 20;
    pub const TENSOR_DIMS: u32 = 1;
    pub const TENSOR_DATA_TYPE: u32 = 2;
    pub const TENSOR_NAME: u32 = 8;
    pub const TENSOR_RAW_DATA: u32 = 9;
    pub const VALUE_INFO_NAME: u32 = 1;
    pub const VALUE_INFO_TYPE: u32 = 2;
    pub const VALUE_INFO_DOC: u32 = 3;
    pub const TYPE_TENSOR: u32 = 1;
    pub const TYPE_TENSOR_ELEM_TYPE: u32 = 1;
    pub const TYPE_TENSOR_SHAPE: u32 = 2;
    pub const SHAPE_DIM: u32 = 1;
    pub const DIM_VALUE: u32 = 1;
    pub const DIM_PARAM: u32 = 2;
    pub const OPSET_DOMAIN: u32 = 1;
    pub const OPSET_VERSION: u32 = 2;
    pub const ENTRY_KEY: u32 = 1;
    pub const ENTRY_VALUE: u32 = 2;
}

/// `AttributeProto.AttributeType` values.
const ATTR_TYPE_FLOAT: u64 = 1;
const ATTR_TYPE_INT: u64 = 2;
const ATTR_TYPE_INTS: u64 = 7;

fn put_int(out: &mut Vec<u8>, field: u32, v: i64) {
    put_key(out, field, WIRE_VARINT);
    // int64 on the wire is the two's complement bit pattern as a varint.
    put_varint(out, v as u64);
}

fn put_str(out: &mut Vec<u8>, field: u32, s: &str) {
    put_bytes(out, field, s.as_bytes());
}

fn put_message(out: &mut Vec<u8>, field: u32, write: impl FnOnce(&mut Vec<u8>)) {
    let mut inner = Vec::new();
    write(&mut inner);
    put_bytes(out, field, &inner);
}

impl Model {
    /// The serialized `ModelProto`.
    pub fn encode(&self) -> Vec<u8> {
        use field::*;
        let mut out = Vec::new();
        put_int(&mut out, MODEL_IR_VERSION, self.ir_version);
        put_str(&mut out, MODEL_PRODUCER_NAME, &self.producer_name);
        put_str(&mut out, MODEL_PRODUCER_VERSION, &self.producer_version);
        if !self.doc.is_empty() {
            put_str(&mut out, MODEL_DOC, &self.doc);
        }
        put_message(&mut out, MODEL_GRAPH, |g| encode_graph(g, &self.graph));
        for (domain, version) in &self.opsets {
            put_message(&mut out, MODEL_OPSET_IMPORT, |o| {
                put_str(o, OPSET_DOMAIN, domain);
                put_int(o, OPSET_VERSION, *version);
            });
        }
        for (key, value) in &self.metadata {
            put_message(&mut out, MODEL_METADATA_PROPS, |e| {
                put_str(e, ENTRY_KEY, key);
                put_str(e, ENTRY_VALUE, value);
            });
        }
        out
    }

    /// Reads a `ModelProto` of the subset [`Model::encode`] writes; anything else is
    /// skipped, and a malformed or truncated input is an error naming the byte offset.
    pub fn decode(bytes: &[u8]) -> Result<Model, String> {
        use field::*;
        let mut c = Cursor::new(bytes, 0);
        let mut model = Model::default();
        while !c.at_end() {
            match c.key()? {
                (MODEL_IR_VERSION, WIRE_VARINT) => model.ir_version = c.varint()? as i64,
                (MODEL_PRODUCER_NAME, WIRE_LEN) => model.producer_name = c.string()?,
                (MODEL_PRODUCER_VERSION, WIRE_LEN) => model.producer_version = c.string()?,
                (MODEL_DOC, WIRE_LEN) => model.doc = c.string()?,
                (MODEL_GRAPH, WIRE_LEN) => model.graph = decode_graph(c.len_delimited()?)?,
                (MODEL_OPSET_IMPORT, WIRE_LEN) => {
                    let mut o = c.len_delimited()?;
                    let (mut domain, mut version) = (String::new(), 0);
                    while !o.at_end() {
                        match o.key()? {
                            (OPSET_DOMAIN, WIRE_LEN) => domain = o.string()?,
                            (OPSET_VERSION, WIRE_VARINT) => version = o.varint()? as i64,
                            (f, w) => o.skip(f, w)?,
                        }
                    }
                    model.opsets.push((domain, version));
                }
                (MODEL_METADATA_PROPS, WIRE_LEN) => {
                    let mut e = c.len_delimited()?;
                    let (mut key, mut value) = (String::new(), String::new());
                    while !e.at_end() {
                        match e.key()? {
                            (ENTRY_KEY, WIRE_LEN) => key = e.string()?,
                            (ENTRY_VALUE, WIRE_LEN) => value = e.string()?,
                            (f, w) => e.skip(f, w)?,
                        }
                    }
                    model.metadata.push((key, value));
                }
                (f, w) => c.skip(f, w)?,
            }
        }
        Ok(model)
    }

    /// The value of metadata key `key`, if the model has it.
    pub fn metadata_value(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

fn encode_graph(out: &mut Vec<u8>, graph: &Graph) {
    use field::*;
    for node in &graph.nodes {
        put_message(out, GRAPH_NODE, |n| encode_node(n, node));
    }
    put_str(out, GRAPH_NAME, &graph.name);
    for init in &graph.initializers {
        put_message(out, GRAPH_INITIALIZER, |t| {
            for &d in &init.dims {
                put_int(t, TENSOR_DIMS, d);
            }
            put_int(t, TENSOR_DATA_TYPE, i64::from(init.data.data_type()));
            put_str(t, TENSOR_NAME, &init.name);
            put_bytes(t, TENSOR_RAW_DATA, &init.data.raw());
        });
    }
    if !graph.doc.is_empty() {
        put_str(out, GRAPH_DOC, &graph.doc);
    }
    for (field, infos) in [(GRAPH_INPUT, &graph.inputs), (GRAPH_OUTPUT, &graph.outputs)] {
        for info in infos {
            put_message(out, field, |v| encode_value_info(v, info));
        }
    }
}

fn encode_node(out: &mut Vec<u8>, node: &Node) {
    use field::*;
    for input in &node.inputs {
        put_str(out, NODE_INPUT, input);
    }
    for output in &node.outputs {
        put_str(out, NODE_OUTPUT, output);
    }
    put_str(out, NODE_NAME, &node.name);
    put_str(out, NODE_OP_TYPE, &node.op_type);
    for (name, value) in &node.attributes {
        put_message(out, NODE_ATTRIBUTE, |a| {
            put_str(a, ATTR_NAME, name);
            match value {
                AttributeValue::Float(f) => {
                    put_key(a, ATTR_F, WIRE_FIXED32);
                    a.extend_from_slice(&f.to_bits().to_le_bytes());
                    put_int(a, ATTR_TYPE, ATTR_TYPE_FLOAT as i64);
                }
                AttributeValue::Int(i) => {
                    put_int(a, ATTR_I, *i);
                    put_int(a, ATTR_TYPE, ATTR_TYPE_INT as i64);
                }
                AttributeValue::Ints(v) => {
                    for &i in v {
                        put_int(a, ATTR_INTS, i);
                    }
                    put_int(a, ATTR_TYPE, ATTR_TYPE_INTS as i64);
                }
            }
        });
    }
}

fn encode_value_info(out: &mut Vec<u8>, info: &ValueInfo) {
    use field::*;
    put_str(out, VALUE_INFO_NAME, &info.name);
    put_message(out, VALUE_INFO_TYPE, |t| {
        put_message(t, TYPE_TENSOR, |tt| {
            put_int(tt, TYPE_TENSOR_ELEM_TYPE, i64::from(info.elem_type));
            put_message(tt, TYPE_TENSOR_SHAPE, |s| {
                for dim in &info.shape {
                    put_message(s, SHAPE_DIM, |d| match dim {
                        Dim::Fixed(v) => put_int(d, DIM_VALUE, *v),
                        Dim::Param(p) => put_str(d, DIM_PARAM, p),
                    });
                }
            });
        });
    });
    if !info.doc.is_empty() {
        put_str(out, VALUE_INFO_DOC, &info.doc);
    }
}

fn decode_graph(mut c: Cursor<'_>) -> Result<Graph, String> {
    use field::*;
    let mut graph = Graph::default();
    while !c.at_end() {
        match c.key()? {
            (GRAPH_NODE, WIRE_LEN) => graph.nodes.push(decode_node(c.len_delimited()?)?),
            (GRAPH_NAME, WIRE_LEN) => graph.name = c.string()?,
            (GRAPH_DOC, WIRE_LEN) => graph.doc = c.string()?,
            (GRAPH_INITIALIZER, WIRE_LEN) => {
                graph.initializers.push(decode_tensor(c.len_delimited()?)?)
            }
            (GRAPH_INPUT, WIRE_LEN) => graph.inputs.push(decode_value_info(c.len_delimited()?)?),
            (GRAPH_OUTPUT, WIRE_LEN) => graph.outputs.push(decode_value_info(c.len_delimited()?)?),
            (f, w) => c.skip(f, w)?,
        }
    }
    Ok(graph)
}

fn decode_node(mut c: Cursor<'_>) -> Result<Node, String> {
    use field::*;
    let mut node = Node::default();
    while !c.at_end() {
        match c.key()? {
            (NODE_INPUT, WIRE_LEN) => node.inputs.push(c.string()?),
            (NODE_OUTPUT, WIRE_LEN) => node.outputs.push(c.string()?),
            (NODE_NAME, WIRE_LEN) => node.name = c.string()?,
            (NODE_OP_TYPE, WIRE_LEN) => node.op_type = c.string()?,
            (NODE_ATTRIBUTE, WIRE_LEN) => {
                let mut a = c.len_delimited()?;
                let (mut name, mut kind) = (String::new(), 0u64);
                let (mut f, mut i, mut ints) = (0.0f32, 0i64, Vec::new());
                while !a.at_end() {
                    match a.key()? {
                        (ATTR_NAME, WIRE_LEN) => name = a.string()?,
                        (ATTR_F, WIRE_FIXED32) => f = f32::from_bits(a.fixed32()?),
                        (ATTR_I, WIRE_VARINT) => i = a.varint()? as i64,
                        (ATTR_INTS, WIRE_VARINT) => ints.push(a.varint()? as i64),
                        (ATTR_TYPE, WIRE_VARINT) => kind = a.varint()?,
                        (fld, w) => a.skip(fld, w)?,
                    }
                }
                let value = match kind {
                    ATTR_TYPE_FLOAT => AttributeValue::Float(f),
                    ATTR_TYPE_INT => AttributeValue::Int(i),
                    ATTR_TYPE_INTS => AttributeValue::Ints(ints),
                    other => {
                        return Err(a.err(&format!("attribute {name} of unsupported type {other}")));
                    }
                };
                node.attributes.push((name, value));
            }
            (f, w) => c.skip(f, w)?,
        }
    }
    Ok(node)
}

fn decode_tensor(mut c: Cursor<'_>) -> Result<Initializer, String> {
    use field::*;
    let (mut name, mut dims, mut data_type, mut raw) =
        (String::new(), Vec::new(), 0i32, Vec::new());
    while !c.at_end() {
        match c.key()? {
            (TENSOR_DIMS, WIRE_VARINT) => dims.push(c.varint()? as i64),
            (TENSOR_DATA_TYPE, WIRE_VARINT) => data_type = c.varint()? as i32,
            (TENSOR_NAME, WIRE_LEN) => name = c.string()?,
            (TENSOR_RAW_DATA, WIRE_LEN) => raw = c.bytes()?.to_vec(),
            (f, w) => c.skip(f, w)?,
        }
    }
    let data = TensorValues::from_raw(data_type, &raw)
        .map_err(|e| c.err(&format!("tensor {name}: {e}")))?;
    let count = dims
        .iter()
        .try_fold(1i64, |n, &d| if d < 0 { None } else { n.checked_mul(d) });
    if count != Some(data.len() as i64) {
        return Err(c.err(&format!(
            "tensor {name}: dims {dims:?} do not hold {} values",
            data.len()
        )));
    }
    Ok(Initializer { name, dims, data })
}

fn decode_value_info(mut c: Cursor<'_>) -> Result<ValueInfo, String> {
    use field::*;
    let mut info = ValueInfo::default();
    while !c.at_end() {
        match c.key()? {
            (VALUE_INFO_NAME, WIRE_LEN) => info.name = c.string()?,
            (VALUE_INFO_DOC, WIRE_LEN) => info.doc = c.string()?,
            (VALUE_INFO_TYPE, WIRE_LEN) => {
                let mut t = c.len_delimited()?;
                while !t.at_end() {
                    match t.key()? {
                        (TYPE_TENSOR, WIRE_LEN) => {
                            let mut tt = t.len_delimited()?;
                            while !tt.at_end() {
                                match tt.key()? {
                                    (TYPE_TENSOR_ELEM_TYPE, WIRE_VARINT) => {
                                        info.elem_type = tt.varint()? as i32
                                    }
                                    (TYPE_TENSOR_SHAPE, WIRE_LEN) => {
                                        info.shape = decode_shape(tt.len_delimited()?)?
                                    }
                                    (f, w) => tt.skip(f, w)?,
                                }
                            }
                        }
                        (f, w) => t.skip(f, w)?,
                    }
                }
            }
            (f, w) => c.skip(f, w)?,
        }
    }
    Ok(info)
}

fn decode_shape(mut c: Cursor<'_>) -> Result<Vec<Dim>, String> {
    use field::*;
    let mut shape = Vec::new();
    while !c.at_end() {
        match c.key()? {
            (SHAPE_DIM, WIRE_LEN) => {
                let mut d = c.len_delimited()?;
                let mut dim = Dim::Param(String::new());
                while !d.at_end() {
                    match d.key()? {
                        (DIM_VALUE, WIRE_VARINT) => dim = Dim::Fixed(d.varint()? as i64),
                        (DIM_PARAM, WIRE_LEN) => dim = Dim::Param(d.string()?),
                        (f, w) => d.skip(f, w)?,
                    }
                }
                shape.push(dim);
            }
            (f, w) => c.skip(f, w)?,
        }
    }
    Ok(shape)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Model {
        Model {
            ir_version: IR_VERSION,
            opsets: vec![(String::new(), OPSET)],
            producer_name: "pgrl".into(),
            producer_version: "0.1.0".into(),
            doc: "a test".into(),
            graph: Graph {
                name: "g".into(),
                doc: String::new(),
                nodes: vec![Node {
                    name: "n0".into(),
                    op_type: "ArgMax".into(),
                    inputs: vec!["x".into()],
                    outputs: vec!["y".into()],
                    attributes: vec![
                        ("axis".into(), AttributeValue::Int(-1)),
                        ("alpha".into(), AttributeValue::Float(-0.5)),
                        ("perm".into(), AttributeValue::Ints(vec![1, 0, -3])),
                    ],
                }],
                initializers: vec![
                    Initializer {
                        name: "w".into(),
                        dims: vec![2, 2],
                        data: TensorValues::Float(vec![1.0, -2.5, f32::MIN_POSITIVE, 0.0]),
                    },
                    Initializer {
                        name: "m".into(),
                        dims: vec![1],
                        data: TensorValues::Double(vec![std::f64::consts::PI]),
                    },
                    Initializer {
                        name: "s".into(),
                        dims: vec![],
                        data: TensorValues::Int64(vec![i64::MIN]),
                    },
                ],
                inputs: vec![ValueInfo {
                    name: "x".into(),
                    elem_type: FLOAT,
                    shape: vec![Dim::Param("batch".into()), Dim::Fixed(2)],
                    doc: "in".into(),
                }],
                outputs: vec![ValueInfo {
                    name: "y".into(),
                    elem_type: INT64,
                    shape: vec![Dim::Param("batch".into())],
                    doc: String::new(),
                }],
            },
            metadata: vec![("k".into(), "v".into()), ("ü".into(), String::new())],
        }
    }

    /// What the writer writes the reader reads back exactly, bit for bit in the tensors.
    #[test]
    fn a_model_round_trips() {
        let model = sample();
        let bytes = model.encode();
        assert_eq!(Model::decode(&bytes).unwrap(), model);
        assert_eq!(model.metadata_value("k"), Some("v"));
    }

    /// The first bytes are the ir_version field (key 0x08, varint 8), and the producer
    /// name's field (0x12, length 4, "pgrl"): the layout of onnx.proto.
    #[test]
    fn the_wire_layout_is_onnx_protos() {
        let bytes = sample().encode();
        assert_eq!(
            &bytes[..8],
            &[0x08, 0x08, 0x12, 0x04, b'p', b'g', b'r', b'l']
        );
    }

    /// Every truncation of a model is an error or a shorter model, never a panic.
    #[test]
    fn truncated_models_do_not_panic() {
        let bytes = sample().encode();
        for n in 0..bytes.len() {
            let _ = Model::decode(&bytes[..n]);
        }
        let mut flipped = bytes.clone();
        for i in 0..flipped.len() {
            flipped[i] ^= 0xFF;
            let _ = Model::decode(&flipped);
            flipped[i] ^= 0xFF;
        }
    }
}
