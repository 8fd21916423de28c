//! The integers of the quantised codings (`format-spec.md`, section 4.1): unsigned LEB128
//! varints and the zigzag map of signed values.

/// Appends `v` as an unsigned LEB128 varint (7 bits a byte, least significant first, the high
/// bit set on every byte but the last): the shortest form, at most 5 bytes.
pub fn put_varint(out: &mut Vec<u8>, mut v: u32) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Zigzag map of a signed value, `(s << 1) ^ (s >> 31)` (arithmetic shift): 0, -1, 1, -2
/// -> 0, 1, 2, 3.
#[inline]
pub fn zigzag(v: i32) -> u32 {
    ((v << 1) ^ (v >> 31)) as u32
}

/// Inverse of [`zigzag`]: `(u >> 1) ^ -(u & 1)`.
#[inline]
pub fn unzigzag(u: u32) -> i32 {
    ((u >> 1) as i32) ^ -((u & 1) as i32)
}

/// Reads varints from a byte slice, refusing truncated, over-long (more than 5 bytes or not
/// the shortest form) and out-of-range (at least 2^32) ones.
pub struct VarintReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> VarintReader<'a> {
    /// Reads from the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        VarintReader { bytes, at: 0 }
    }

    /// The next unsigned varint.
    pub fn next_unsigned(&mut self) -> Result<u32, &'static str> {
        let mut v: u64 = 0;
        for k in 0..5 {
            let b = *self
                .bytes
                .get(self.at)
                .ok_or("the integer stream ends early")?;
            self.at += 1;
            v |= ((b & 0x7F) as u64) << (7 * k);
            if b & 0x80 == 0 {
                if k > 0 && b == 0 {
                    return Err("an integer is not in its shortest form");
                }
                return u32::try_from(v).map_err(|_| "an integer exceeds 32 bits");
            }
        }
        Err("an integer is longer than 5 bytes")
    }

    /// The next signed (zigzag) varint.
    pub fn next_signed(&mut self) -> Result<i32, &'static str> {
        self.next_unsigned().map(unzigzag)
    }

    /// True when every byte has been read.
    pub fn is_done(&self) -> bool {
        self.at == self.bytes.len()
    }

    /// Bytes read so far.
    pub fn position(&self) -> usize {
        self.at
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_and_zigzag_by_hand() {
        let mut out = Vec::new();
        for v in [0u32, 1, 127, 128, 300, u32::MAX] {
            put_varint(&mut out, v);
        }
        // 300 = 0b10_0101100: low seven bits first, with the continuation bit.
        assert_eq!(
            out,
            [0, 1, 127, 0x80, 1, 0xAC, 2, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F]
        );
        let mut r = VarintReader::new(&out);
        for v in [0u32, 1, 127, 128, 300, u32::MAX] {
            assert_eq!(r.next_unsigned(), Ok(v));
        }
        assert!(r.is_done());
        assert_eq!(
            [0, -1, 1, -2, i32::MAX, i32::MIN].map(zigzag),
            [0, 1, 2, 3, u32::MAX - 1, u32::MAX]
        );
        for v in [0, -1, 1, -2, 12345, -54321, i32::MAX, i32::MIN] {
            assert_eq!(unzigzag(zigzag(v)), v);
        }
    }

    #[test]
    fn malformed_varints_are_refused() {
        let err = |b: &[u8]| VarintReader::new(b).next_unsigned().unwrap_err();
        assert_eq!(
            err(&[0x80, 0x80, 0x80, 0x80, 0x80, 0x01]),
            "an integer is longer than 5 bytes"
        );
        assert_eq!(
            err(&[0xFF, 0xFF, 0xFF, 0xFF, 0x1F]),
            "an integer exceeds 32 bits"
        );
        assert_eq!(err(&[0x80]), "the integer stream ends early");
        // 0 written in two bytes, and 1 in three.
        assert_eq!(err(&[0x80, 0x00]), "an integer is not in its shortest form");
        assert_eq!(
            err(&[0x81, 0x80, 0x00]),
            "an integer is not in its shortest form"
        );
    }
}
