//! The protobuf wire format, only as much as pgrl's writers need: the TensorBoard event
//! files (`tensorboard.rs`) and the ONNX export (`onnx.rs`). Writing is appending keys
//! and values to a `Vec<u8>`; reading is a [`Cursor`] over a message whose errors name
//! the byte offset, and which never panics on a truncated or hostile input.

/// The wire types a key carries.
pub const WIRE_VARINT: u8 = 0;
pub const WIRE_FIXED64: u8 = 1;
pub const WIRE_LEN: u8 = 2;
pub const WIRE_START_GROUP: u8 = 3;
pub const WIRE_END_GROUP: u8 = 4;
pub const WIRE_FIXED32: u8 = 5;

/// Appends an unsigned LEB128 varint.
pub fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Appends the key of field `field` with wire type `wire`.
pub fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire));
}

/// Appends a `double` field.
pub fn put_f64(out: &mut Vec<u8>, field: u32, v: f64) {
    put_key(out, field, WIRE_FIXED64);
    out.extend_from_slice(&v.to_bits().to_le_bytes());
}

/// Appends a length-delimited field (bytes, a string or a message).
pub fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, WIRE_LEN);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// A position in a message; `base` is the message's offset in the file, for errors.
pub struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    base: usize,
}

impl<'a> Cursor<'a> {
    pub fn new(buf: &'a [u8], base: usize) -> Self {
        Cursor { buf, pos: 0, base }
    }

    pub fn at_end(&self) -> bool {
        self.pos >= self.buf.len()
    }

    pub fn err(&self, what: &str) -> String {
        format!("{what} at byte {}", self.base + self.pos)
    }

    pub fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if self.buf.len() - self.pos < n {
            return Err(self.err(&format!("truncated {what}")));
        }
        let bytes = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    pub fn varint(&mut self) -> Result<u64, String> {
        let start = self.pos;
        let mut v = 0u64;
        for i in 0..10 {
            let Some(&b) = self.buf.get(self.pos) else {
                self.pos = start;
                return Err(self.err("truncated varint"));
            };
            self.pos += 1;
            // The tenth byte holds bit 63 only.
            if i == 9 && b > 1 {
                self.pos = start;
                return Err(self.err("varint overflows 64 bits"));
            }
            v |= u64::from(b & 0x7F) << (7 * i);
            if b < 0x80 {
                return Ok(v);
            }
        }
        self.pos = start;
        Err(self.err("varint longer than 10 bytes"))
    }

    /// (field number, wire type) of the next field.
    pub fn key(&mut self) -> Result<(u32, u8), String> {
        let start = self.pos;
        let key = self.varint()?;
        let field = key >> 3;
        if field == 0 || field > (1 << 29) - 1 {
            self.pos = start;
            return Err(self.err(&format!("invalid field number {field}")));
        }
        Ok((field as u32, (key & 7) as u8))
    }

    pub fn fixed64(&mut self) -> Result<u64, String> {
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8, "fixed64")?);
        Ok(u64::from_le_bytes(b))
    }

    pub fn fixed32(&mut self) -> Result<u32, String> {
        let mut b = [0u8; 4];
        b.copy_from_slice(self.take(4, "fixed32")?);
        Ok(u32::from_le_bytes(b))
    }

    /// A length-delimited field's bytes, as a cursor over them.
    pub fn len_delimited(&mut self) -> Result<Cursor<'a>, String> {
        let start = self.pos;
        let len = self.varint()?;
        let left = self.buf.len() - self.pos;
        match usize::try_from(len) {
            Ok(len) if len <= left => {
                let base = self.base + self.pos;
                let bytes = self.take(len, "length-delimited field")?;
                Ok(Cursor::new(bytes, base))
            }
            _ => {
                self.pos = start;
                Err(self.err(&format!(
                    "truncated length-delimited field ({len} bytes declared, {left} left)"
                )))
            }
        }
    }

    /// A length-delimited field's bytes.
    pub fn bytes(&mut self) -> Result<&'a [u8], String> {
        Ok(self.len_delimited()?.buf)
    }

    pub fn string(&mut self) -> Result<String, String> {
        let sub = self.len_delimited()?;
        String::from_utf8(sub.buf.to_vec()).map_err(|_| sub.err("invalid UTF-8 in string"))
    }

    /// Skips a field whose key was just read. Groups (wire types 3 and 4, deprecated but
    /// valid) nest, so they are skipped with an explicit stack, not recursion: a hostile
    /// file cannot overflow the call stack.
    pub fn skip(&mut self, field: u32, wire: u8) -> Result<(), String> {
        let mut groups = Vec::new();
        let (mut field, mut wire) = (field, wire);
        loop {
            match wire {
                WIRE_VARINT => {
                    self.varint()?;
                }
                WIRE_FIXED64 => {
                    self.take(8, "fixed64")?;
                }
                WIRE_LEN => {
                    self.len_delimited()?;
                }
                WIRE_START_GROUP => groups.push(field),
                WIRE_END_GROUP => match groups.pop() {
                    Some(open) if open == field => {}
                    Some(open) => {
                        return Err(self.err(&format!(
                            "group {open} closed by end-group of field {field}"
                        )));
                    }
                    None => return Err(self.err(&format!("unmatched end-group {field}"))),
                },
                WIRE_FIXED32 => {
                    self.take(4, "fixed32")?;
                }
                other => return Err(self.err(&format!("invalid wire type {other}"))),
            }
            if groups.is_empty() {
                return Ok(());
            }
            if self.at_end() {
                return Err(self.err("unterminated group"));
            }
            (field, wire) = self.key()?;
        }
    }
}
