//! TensorBoard event files with scalar summaries, written and read with std only.
//!
//! An event file is a TFRecord file whose records are serialized `tensorboard.Event`
//! protobufs (tensorboard/compat/proto/event.proto and summary.proto). Only the few
//! fields a scalar needs are written: `Event.wall_time = 1` (double), `Event.step = 2`
//! (int64), `Event.file_version = 3` (string), `Event.summary = 5` (message),
//! `Summary.value = 1` (repeated message), `Summary.Value.tag = 1` (string) and
//! `Summary.Value.simple_value = 2` (float).
//!
//! The wire format is `protobuf.rs` (shared with the ONNX writer). Own code rather than the `crc32c` and `prost` crates: the format is about a hundred
//! lines, and a dependency (with its build time and supply chain) is not worth it for the
//! roughly 1 KB/s a trainer logs. The table-driven CRC is far faster than that rate needs.
//!
//! TensorBoard only loads files whose name contains `tfevents` (pgrl's is `experiment::TENSORBOARD_FILE`) and
//! reads a directory's files in name order, so each run gets its own directory.

use crate::protobuf::{
    Cursor, WIRE_FIXED32, WIRE_FIXED64, WIRE_LEN, WIRE_VARINT, put_bytes, put_f64, put_key,
    put_varint,
};

/// One scalar point: what TensorBoard plots as (step, value) on the curve named `tag`.
///
/// `PartialEq` compares `value` as a float, so a NaN point is not equal to itself;
/// compare `value.to_bits()` when that matters.
#[derive(Debug, Clone, PartialEq)]
pub struct Scalar {
    /// Curve name; slashes group curves in the UI (`episode/return`).
    pub tag: String,
    /// X axis: the episode index for pgrl.
    pub step: i64,
    /// Stored as a protobuf `float`, like TensorBoard's own `simple_value`.
    pub value: f32,
    /// Seconds since the Unix epoch, for TensorBoard's "relative" and "wall" axes.
    pub wall_time: f64,
}

/// The version string TensorFlow 2 writers put in the first event; TensorBoard uses
/// version 2 or later to decide how to treat out-of-order steps.
const FILE_VERSION: &str = "brain.Event:2";

/// Bytes of a whole event file: a `file_version` event stamped `file_wall_time`, then one
/// event per scalar, in the given order.
pub fn encode_events(file_wall_time: f64, scalars: &[Scalar]) -> Vec<u8> {
    let mut event = Vec::new();
    put_f64(&mut event, 1, file_wall_time);
    put_bytes(&mut event, 3, FILE_VERSION.as_bytes());
    let mut out = Vec::new();
    put_record(&mut out, &event);
    out.extend_from_slice(&encode_scalar_records(scalars));
    out
}

/// Records for `scalars` without the leading `file_version` event, to append to a file
/// that [`encode_events`] started: a file is just its records concatenated, and
/// TensorBoard picks up whatever a live run has appended since its last poll.
pub fn encode_scalar_records(scalars: &[Scalar]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut event = Vec::new();
    let mut summary = Vec::new();
    let mut value = Vec::new();
    for s in scalars {
        value.clear();
        put_bytes(&mut value, 1, s.tag.as_bytes());
        // Written even when 0.0: `simple_value` sits in a oneof, and an absent member
        // would leave a value that TensorBoard does not treat as a scalar.
        put_key(&mut value, 2, WIRE_FIXED32);
        value.extend_from_slice(&s.value.to_bits().to_le_bytes());
        summary.clear();
        put_bytes(&mut summary, 1, &value);
        event.clear();
        put_f64(&mut event, 1, s.wall_time);
        put_key(&mut event, 2, WIRE_VARINT);
        // int64 is the two's complement bit pattern as a varint, so a negative step takes
        // ten bytes; the cast is that reinterpretation.
        put_varint(&mut event, s.step as u64);
        put_bytes(&mut event, 5, &summary);
        put_record(&mut out, &event);
    }
    out
}

/// The scalars in an event file, in file order, checking both CRCs of every record.
///
/// For tests and tools: errors name the record index and byte offset; a truncated or
/// corrupt file is an error, never a panic. The `file_version` event, events without a
/// summary, values that are not `simple_value` and unknown fields are skipped. An empty
/// input is a file with no records.
pub fn read_scalars(bytes: &[u8]) -> Result<Vec<Scalar>, String> {
    let mut scalars = Vec::new();
    for (index, (offset, data)) in records(bytes)?.into_iter().enumerate() {
        let event = decode_event(data, offset + RECORD_HEADER)
            .map_err(|e| format!("record {index} at byte {offset}: {e}"))?;
        scalars.extend(event.values.into_iter().map(|(tag, value)| Scalar {
            tag,
            step: event.step,
            value,
            wall_time: event.wall_time,
        }));
    }
    Ok(scalars)
}

// ---------------------------------------------------------------------------------------
// CRC-32C (Castagnoli), as TFRecord uses it.

/// Reflected form of the Castagnoli polynomial 0x1EDC6F41.
const CRC32C_POLY: u32 = 0x82F6_3B78;

/// Byte-at-a-time lookup table, built at compile time so there is no runtime init.
const fn crc32c_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u32;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ CRC32C_POLY
            } else {
                crc >> 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

static CRC32C_TABLE: [u32; 256] = crc32c_table();

fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc = CRC32C_TABLE[((crc ^ u32::from(byte)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

/// TFRecord stores a rotated and offset CRC, `((crc >> 15) | (crc << 17)) + 0xa282ead8`,
/// so that a CRC over data that itself holds CRCs does not degenerate.
fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xA282_EAD8)
}

// ---------------------------------------------------------------------------------------
// TFRecord framing: u64 LE length, masked CRC of those 8 bytes, data, masked CRC of data.

/// Length plus its CRC.
const RECORD_HEADER: usize = 12;
const RECORD_FOOTER: usize = 4;

fn put_record(out: &mut Vec<u8>, data: &[u8]) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[at..at + 4]);
    u32::from_le_bytes(b)
}

/// (offset of the record, its data) for every record, after checking framing and CRCs.
fn records(bytes: &[u8]) -> Result<Vec<(usize, &[u8])>, String> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        let index = out.len();
        let left = bytes.len() - pos;
        if left < RECORD_HEADER {
            return Err(format!(
                "record {index} at byte {pos}: truncated header ({left} of {RECORD_HEADER} bytes)"
            ));
        }
        let len_bytes = &bytes[pos..pos + 8];
        let stored = read_u32(bytes, pos + 8);
        let computed = masked_crc32c(len_bytes);
        if stored != computed {
            return Err(format!(
                "record {index} at byte {pos}: length CRC mismatch \
                 (stored {stored:#010x}, computed {computed:#010x})"
            ));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(len_bytes);
        let len = u64::from_le_bytes(len);
        let start = pos + RECORD_HEADER;
        let available = (left - RECORD_HEADER).saturating_sub(RECORD_FOOTER);
        let len = match usize::try_from(len) {
            Ok(len) if len <= available => len,
            _ => {
                return Err(format!(
                    "record {index} at byte {pos}: truncated ({len} data bytes + \
                     {RECORD_FOOTER} CRC bytes declared, {} bytes left)",
                    left - RECORD_HEADER
                ));
            }
        };
        let data = &bytes[start..start + len];
        let stored = read_u32(bytes, start + len);
        let computed = masked_crc32c(data);
        if stored != computed {
            return Err(format!(
                "record {index} at byte {pos}: data CRC mismatch \
                 (stored {stored:#010x}, computed {computed:#010x})"
            ));
        }
        out.push((pos, data));
        pos = start + len + RECORD_FOOTER;
    }
    Ok(out)
}

/// What the reader keeps of one Event.
#[derive(Debug, Default)]
struct DecodedEvent {
    wall_time: f64,
    step: i64,
    file_version: Option<String>,
    /// (tag, simple_value) of every value that has a `simple_value`.
    values: Vec<(String, f32)>,
}

/// Decodes an Event. Fields may come in any order and repeat (the last scalar wins, and
/// repeated `summary` messages merge, as protobuf parsers do); a known field number with
/// an unexpected wire type is treated as unknown, as protobuf parsers do.
fn decode_event(data: &[u8], base: usize) -> Result<DecodedEvent, String> {
    let mut c = Cursor::new(data, base);
    let mut event = DecodedEvent::default();
    while !c.at_end() {
        match c.key()? {
            (1, WIRE_FIXED64) => event.wall_time = f64::from_bits(c.fixed64()?),
            // Two's complement reinterpretation, the inverse of the writer's cast.
            (2, WIRE_VARINT) => event.step = c.varint()? as i64,
            (3, WIRE_LEN) => event.file_version = Some(c.string()?),
            (5, WIRE_LEN) => decode_summary(c.len_delimited()?, &mut event.values)?,
            (field, wire) => c.skip(field, wire)?,
        }
    }
    Ok(event)
}

fn decode_summary(mut c: Cursor<'_>, values: &mut Vec<(String, f32)>) -> Result<(), String> {
    while !c.at_end() {
        match c.key()? {
            (1, WIRE_LEN) => {
                if let Some(value) = decode_value(c.len_delimited()?)? {
                    values.push(value);
                }
            }
            (field, wire) => c.skip(field, wire)?,
        }
    }
    Ok(())
}

/// (tag, simple_value), or `None` for a value of another kind (image, tensor, ...).
fn decode_value(mut c: Cursor<'_>) -> Result<Option<(String, f32)>, String> {
    let mut tag = String::new();
    let mut simple = None;
    while !c.at_end() {
        match c.key()? {
            (1, WIRE_LEN) => tag = c.string()?,
            (2, WIRE_FIXED32) => simple = Some(f32::from_bits(c.fixed32()?)),
            (field, wire) => c.skip(field, wire)?,
        }
    }
    Ok(simple.map(|v| (tag, v)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protobuf::{WIRE_END_GROUP, WIRE_START_GROUP};

    fn scalar(tag: &str, step: i64, value: f32, wall_time: f64) -> Scalar {
        Scalar {
            tag: tag.to_string(),
            step,
            value,
            wall_time,
        }
    }

    fn assert_same(a: &[Scalar], b: &[Scalar]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert_eq!(x.tag, y.tag);
            assert_eq!(x.step, y.step);
            assert_eq!(
                x.value.to_bits(),
                y.value.to_bits(),
                "{} step {}",
                x.tag,
                x.step
            );
            assert_eq!(x.wall_time.to_bits(), y.wall_time.to_bits());
        }
    }

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    /// A small deterministic generator, so the tests need no `rand`.
    struct XorShift(u64);
    impl XorShift {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }

    fn sample_file() -> Vec<u8> {
        encode_events(
            1_700_000_000.0,
            &[
                scalar("episode/return", 0, 12.5, 1_700_000_001.0),
                scalar("episode/length", 0, 13.0, 1_700_000_001.0),
                scalar("train/entropy", 1, 0.69, 1_700_000_002.5),
            ],
        )
    }

    #[test]
    fn crc32c_known_vectors() {
        assert_eq!(crc32c(b""), 0);
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        // RFC 3720 (iSCSI), appendix B.4.
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xFFu8; 32]), 0x62A8_AB43);
        let ascending: Vec<u8> = (0..32).collect();
        assert_eq!(crc32c(&ascending), 0x46DD_794E);
        let descending: Vec<u8> = (0..32).rev().collect();
        assert_eq!(crc32c(&descending), 0x113F_DB5C);
    }

    #[test]
    fn crc32c_table_matches_published_entries() {
        assert_eq!(CRC32C_TABLE[0], 0);
        assert_eq!(CRC32C_TABLE[1], 0xF26B_8303);
        assert_eq!(CRC32C_TABLE[128], CRC32C_POLY);
        assert_eq!(CRC32C_TABLE[255], 0xAD7D_5351);
    }

    /// Values from TensorBoard's `masked_crc32c` (tensorflow_stub/pywrap_tensorflow.py).
    #[test]
    fn masked_crc_known_vectors() {
        assert_eq!(masked_crc32c(&24u64.to_le_bytes()), 0x224B_7FA3);
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    /// Bytes from TensorBoard's own protobuf classes (`event_pb2.Event.SerializeToString`)
    /// framed with its `masked_crc32c`: the writer must produce the same file.
    #[test]
    fn matches_bytes_from_tensorboard_protobuf() {
        let expected = hex(concat!(
            "1800000000000000a37f4b220900001040fc54d9411a0d627261696e2e4576656e743a32338d2f",
            "e92400000000000000422b804d0900006040fc54d94110072a170a150a0e657069736f64652f72",
            "657475726e15000080beb9c18325",
        ));
        let got = encode_events(
            1_700_000_000.25,
            &[scalar("episode/return", 7, -0.25, 1_700_000_001.5)],
        );
        assert_eq!(got, expected);
        assert_same(
            &read_scalars(&expected).unwrap(),
            &[scalar("episode/return", 7, -0.25, 1_700_000_001.5)],
        );
    }

    #[test]
    fn first_event_is_file_version() {
        let bytes = sample_file();
        let records = records(&bytes).unwrap();
        assert_eq!(records.len(), 4);
        let first = decode_event(records[0].1, RECORD_HEADER).unwrap();
        assert_eq!(first.file_version.as_deref(), Some("brain.Event:2"));
        assert_eq!(first.wall_time, 1_700_000_000.0);
        assert!(first.values.is_empty());
    }

    #[test]
    fn round_trip_many_scalars() {
        let specials = [
            f32::NAN,
            -f32::NAN,
            f32::from_bits(0x7FC0_1234), // NaN with a payload
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            f32::MIN_POSITIVE / 2.0, // subnormal
            f32::MAX,
            f32::MIN,
            f32::EPSILON,
        ];
        let steps = [
            0,
            1,
            127,
            128,
            16_383,
            16_384,
            1 << 40,
            i64::MAX,
            -1,
            i64::MIN,
        ];
        let mut scalars = Vec::new();
        for (i, v) in specials.iter().enumerate() {
            scalars.push(scalar("special", steps[i % steps.len()], *v, i as f64));
        }
        for &step in &steps {
            scalars.push(scalar("steps", step, step as f32, 0.0));
        }
        let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
        for step in 0..3000 {
            let tag = ["episode/return", "episode/length", "train/entropy"][step % 3];
            let value = f32::from_bits(rng.next() as u32);
            let wall_time = f64::from_bits(rng.next() >> 2);
            scalars.push(scalar(tag, step as i64, value, wall_time));
        }
        scalars.push(scalar("", 5, 1.0, 1.0));
        scalars.push(scalar("ünïcode/ταγ", 6, 2.0, 2.0));
        scalars.push(scalar(&"x".repeat(300), 7, 3.0, 3.0)); // two-byte length varint
        let bytes = encode_events(1.0, &scalars);
        assert_same(&read_scalars(&bytes).unwrap(), &scalars);
    }

    #[test]
    fn appended_records_read_as_one_file() {
        let a = [scalar("a", 1, 1.0, 1.0)];
        let b = [scalar("b", 2, 2.0, 2.0), scalar("c", 3, 3.0, 3.0)];
        let mut bytes = encode_events(0.0, &a);
        bytes.extend_from_slice(&encode_scalar_records(&b));
        let all: Vec<Scalar> = a.iter().chain(&b).cloned().collect();
        assert_same(&read_scalars(&bytes).unwrap(), &all);
    }

    #[test]
    fn empty_input_has_no_scalars() {
        assert!(read_scalars(&[]).unwrap().is_empty());
        assert!(read_scalars(&encode_events(0.0, &[])).unwrap().is_empty());
    }

    #[test]
    fn every_flipped_bit_is_detected() {
        let bytes = sample_file();
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut bad = bytes.clone();
                bad[i] ^= 1 << bit;
                assert!(read_scalars(&bad).is_err(), "flip of byte {i} bit {bit}");
            }
        }
    }

    #[test]
    fn flipped_bit_error_names_record_and_offset() {
        let bytes = sample_file();
        let records = records(&bytes).unwrap();
        let (offset, data) = records[2];
        let mut bad = bytes.clone();
        bad[offset + RECORD_HEADER + data.len() / 2] ^= 0x10;
        let err = read_scalars(&bad).unwrap_err();
        assert!(err.contains(&format!("record 2 at byte {offset}")), "{err}");
        assert!(err.contains("data CRC mismatch"), "{err}");

        let mut bad = bytes.clone();
        bad[offset] ^= 0x01;
        let err = read_scalars(&bad).unwrap_err();
        assert!(err.contains(&format!("record 2 at byte {offset}")), "{err}");
        assert!(err.contains("length CRC mismatch"), "{err}");
    }

    #[test]
    fn every_truncation_is_detected() {
        let bytes = sample_file();
        let ends: Vec<usize> = records(&bytes)
            .unwrap()
            .iter()
            .map(|(offset, data)| offset + RECORD_HEADER + data.len() + RECORD_FOOTER)
            .collect();
        for len in 0..bytes.len() {
            let result = read_scalars(&bytes[..len]);
            if len == 0 || ends.contains(&len) {
                let whole = ends.iter().position(|&e| e == len).map_or(0, |i| i + 1);
                // Record 0 is the file_version event.
                assert_eq!(
                    result.unwrap().len(),
                    whole.saturating_sub(1),
                    "prefix {len}"
                );
            } else {
                let err = result.unwrap_err();
                assert!(err.contains("truncated"), "prefix {len}: {err}");
            }
        }
    }

    #[test]
    fn huge_declared_length_is_an_error() {
        let mut bytes = Vec::new();
        let len = u64::MAX.to_le_bytes();
        bytes.extend_from_slice(&len);
        bytes.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        bytes.extend_from_slice(&[0; 16]);
        let err = read_scalars(&bytes).unwrap_err();
        assert!(err.starts_with("record 0 at byte 0: truncated"), "{err}");
    }

    /// An Event as a newer writer might send it: fields of every wire type that the
    /// reader does not know, at each level, in an unusual order.
    #[test]
    fn unknown_fields_are_skipped() {
        let mut value = Vec::new();
        put_key(&mut value, 7, WIRE_LEN); // node_name
        put_varint(&mut value, 3);
        value.extend_from_slice(b"abc");
        put_key(&mut value, 2, WIRE_VARINT); // simple_value's number, other wire type
        put_varint(&mut value, 5);
        put_key(&mut value, 2, WIRE_FIXED32);
        value.extend_from_slice(&1.5f32.to_bits().to_le_bytes());
        put_bytes(&mut value, 9, &[0x0A, 0x00]); // metadata
        put_bytes(&mut value, 1, b"loss");
        put_key(&mut value, 100, WIRE_FIXED64);
        value.extend_from_slice(&[0xFF; 8]);

        let mut tensor_value = Vec::new(); // a non-scalar value: skipped
        put_bytes(&mut tensor_value, 1, b"histogram");
        put_bytes(&mut tensor_value, 8, &[0x08, 0x01]);

        let mut summary = Vec::new();
        put_key(&mut summary, 50, WIRE_VARINT);
        put_varint(&mut summary, u64::MAX);
        put_bytes(&mut summary, 1, &tensor_value);
        put_bytes(&mut summary, 1, &value);
        put_key(&mut summary, 51, WIRE_FIXED32);
        summary.extend_from_slice(&[1, 2, 3, 4]);

        let mut event = Vec::new();
        put_bytes(&mut event, 5, &summary); // summary before wall_time and step
        // Nested groups with contents of every other wire type.
        put_key(&mut event, 20, WIRE_START_GROUP);
        put_key(&mut event, 21, WIRE_VARINT);
        put_varint(&mut event, 300);
        put_key(&mut event, 22, WIRE_START_GROUP);
        put_bytes(&mut event, 23, b"inside");
        put_key(&mut event, 24, WIRE_FIXED32);
        event.extend_from_slice(&[0; 4]);
        put_key(&mut event, 22, WIRE_END_GROUP);
        put_key(&mut event, 25, WIRE_FIXED64);
        event.extend_from_slice(&[0; 8]);
        put_key(&mut event, 20, WIRE_END_GROUP);
        put_f64(&mut event, 1, 42.5);
        put_bytes(&mut event, 10, b"\x0a\x04pgrl"); // source_metadata
        put_key(&mut event, 2, WIRE_VARINT);
        put_varint(&mut event, 99);
        put_key(&mut event, 1 << 20, WIRE_VARINT); // a multi-byte key
        put_varint(&mut event, 1);
        put_key(&mut event, 2, WIRE_FIXED32); // known number, other wire type: unknown
        event.extend_from_slice(&[9; 4]);

        let mut bytes = encode_events(1.0, &[]);
        put_record(&mut bytes, &event);
        assert_same(
            &read_scalars(&bytes).unwrap(),
            &[scalar("loss", 99, 1.5, 42.5)],
        );
    }

    #[test]
    fn malformed_events_are_errors() {
        let mut unterminated_group = Vec::new();
        put_key(&mut unterminated_group, 20, WIRE_START_GROUP);
        put_key(&mut unterminated_group, 21, WIRE_VARINT);
        put_varint(&mut unterminated_group, 1);
        let mut mismatched_group = Vec::new();
        put_key(&mut mismatched_group, 20, WIRE_START_GROUP);
        put_key(&mut mismatched_group, 21, WIRE_END_GROUP);
        let mut lone_end_group = Vec::new();
        put_key(&mut lone_end_group, 20, WIRE_END_GROUP);
        let mut bad_utf8 = Vec::new();
        put_bytes(&mut bad_utf8, 1, &[0xFF, 0xFE]);
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, &bad_utf8);
        let mut bad_tag = Vec::new();
        put_bytes(&mut bad_tag, 5, &summary);

        let cases: [(&str, Vec<u8>, &str); 9] = [
            ("wire type 6", vec![(9 << 3) | 6], "invalid wire type 6"),
            ("wire type 7", vec![(9 << 3) | 7], "invalid wire type 7"),
            ("field 0", vec![0x00, 0x00], "invalid field number 0"),
            (
                "long varint",
                vec![
                    0x10, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x02,
                ],
                "overflows",
            ),
            ("cut varint", vec![0x10, 0xFF], "truncated varint"),
            ("cut fixed64", vec![0x09, 0, 0, 0], "truncated fixed64"),
            (
                "long length",
                vec![0x2A, 0x05, 0x0A],
                "truncated length-delimited",
            ),
            (
                "unterminated group",
                unterminated_group,
                "unterminated group",
            ),
            ("invalid UTF-8", bad_tag, "invalid UTF-8"),
        ];
        let groups = [
            ("mismatched group", mismatched_group, "closed by end-group"),
            ("lone end group", lone_end_group, "unmatched end-group"),
        ];
        for (name, event, expected) in cases.into_iter().chain(groups) {
            let mut bytes = encode_events(1.0, &[]);
            let offset = bytes.len();
            put_record(&mut bytes, &event);
            let err = read_scalars(&bytes).unwrap_err();
            assert!(
                err.starts_with(&format!("record 1 at byte {offset}: ")),
                "{name}: {err}"
            );
            assert!(err.contains(expected), "{name}: {err}");
        }
    }

    /// Garbage with valid CRCs reaches the protobuf decoder: it must answer, not panic.
    #[test]
    fn random_payloads_never_panic() {
        let mut rng = XorShift(0x2545_F491_4F6C_DD1D);
        for _ in 0..5000 {
            let len = (rng.next() % 64) as usize;
            let data: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            let mut bytes = Vec::new();
            put_record(&mut bytes, &data);
            let _ = read_scalars(&bytes);
        }
        // Mutations of a valid event are closer to real corruption than uniform noise.
        let bytes = sample_file();
        let recs = records(&bytes).unwrap();
        let event = recs[1].1.to_vec();
        for _ in 0..5000 {
            let mut data = event.clone();
            let i = (rng.next() as usize) % data.len();
            data[i] = rng.next() as u8;
            data.truncate(data.len() - (rng.next() % 3) as usize);
            let mut bytes = Vec::new();
            put_record(&mut bytes, &data);
            let _ = read_scalars(&bytes);
        }
    }
}
