//! The codings a USD crate file is built from, each with its decoder beside its encoder, for
//! [`super::crate_file`] (the reader) and [`super::crate_writer`] (the writer).
//!
//! - **Value representations**: 8 bytes, the type in bits 48..56, flags (array, inlined,
//!   compressed) in bits 61..64 and a 48-bit payload (the value itself, or the offset of its
//!   bytes). The type numbers are USD's `crateDataTypes.h`.
//! - **LZ4 blocks** and TfFastCompression around them: a chunk count byte, 0 for one block.
//! - **Integer coding** (`Usd_IntegerCompression`): deltas from the previous integer, the most
//!   common delta stored once, a 2-bit code per integer (0: the common delta; 1, 2, 3: a delta
//!   of 8, 16 or 32 bits follows, or 16, 32, 64 bits for 64-bit integers), then LZ4.

/// A value representation's array flag.
pub(super) const ARRAY: u64 = 1 << 63;
/// The value is in the payload.
pub(super) const INLINED: u64 = 1 << 62;
/// The array is integer- or float-coded.
pub(super) const COMPRESSED: u64 = 1 << 61;
/// The payload bits.
pub(super) const PAYLOAD: u64 = (1 << 48) - 1;

/// Arrays shorter than this are stored raw even when flagged compressed (USD's
/// `MinCompressedArraySize`).
pub(super) const MIN_COMPRESSED_ARRAY: u64 = 16;

/// The value types flatskin writes, by their number in `crateDataTypes.h`.
pub(super) mod ty {
    pub const BOOL: u8 = 1;
    pub const INT: u8 = 3;
    pub const FLOAT: u8 = 8;
    pub const DOUBLE: u8 = 9;
    pub const STRING: u8 = 10;
    pub const TOKEN: u8 = 11;
    pub const ASSET_PATH: u8 = 12;
    pub const VEC2F: u8 = 20;
    pub const VEC3F: u8 = 24;
    pub const VEC4F: u8 = 28;
    pub const TOKEN_LIST_OP: u8 = 32;
    pub const PATH_LIST_OP: u8 = 34;
    pub const TOKEN_VECTOR: u8 = 41;
    pub const SPECIFIER: u8 = 42;
    pub const VARIABILITY: u8 = 44;
    pub const TIME_SAMPLES: u8 = 46;
    pub const DOUBLE_VECTOR: u8 = 48;
}

/// Spec types (SdfSpecType).
pub(super) const SPEC_ATTRIBUTE: u32 = 1;
pub(super) const SPEC_PRIM: u32 = 6;
pub(super) const SPEC_PSEUDO_ROOT: u32 = 7;
pub(super) const SPEC_RELATIONSHIP: u32 = 8;

/// List op header bits (`_ListOpHeader`): explicit, and which item lists follow, in the order
/// they are stored: explicit, added, prepended, appended, deleted, ordered.
pub(super) const LIST_OP_EXPLICIT: u8 = 1;
pub(super) const LIST_OP_EXPLICIT_ITEMS: u8 = 2;
pub(super) const LIST_OP_PREPENDED_ITEMS: u8 = 32;

/// A value representation: `ty` with `flags` and `payload`.
pub(super) fn rep(ty: u8, flags: u64, payload: u64) -> u64 {
    flags | ((ty as u64) << 48) | (payload & PAYLOAD)
}

/// Decodes one LZ4 block into at most `limit` bytes; `None` for a block that is not one.
pub(super) fn lz4_block(input: &[u8], limit: usize) -> Option<Vec<u8>> {
    let mut out: Vec<u8> = Vec::with_capacity(limit.min(input.len().saturating_mul(4)));
    let mut i = 0usize;
    let length = |i: &mut usize, mut n: usize| -> Option<usize> {
        if n == 15 {
            loop {
                let b = *input.get(*i)?;
                *i += 1;
                n = n.checked_add(b as usize)?;
                if b != 255 {
                    break;
                }
            }
        }
        Some(n)
    };
    while i < input.len() {
        let token = input[i];
        i += 1;
        let literals = length(&mut i, (token >> 4) as usize)?;
        let end = i.checked_add(literals)?;
        if end > input.len() || out.len() + literals > limit {
            return None;
        }
        out.extend_from_slice(&input[i..end]);
        i = end;
        if i == input.len() {
            break;
        }
        let offset = u16::from_le_bytes([*input.get(i)?, *input.get(i + 1)?]) as usize;
        i += 2;
        let matched = length(&mut i, (token & 15) as usize)?.checked_add(4)?;
        if offset == 0 || offset > out.len() || out.len() + matched > limit {
            return None;
        }
        let start = out.len() - offset;
        for k in 0..matched {
            let byte = out[start + k];
            out.push(byte);
        }
    }
    Some(out)
}

/// Appends an LZ4 length's continuation bytes (after the 15 in its token nibble).
fn push_length(out: &mut Vec<u8>, n: usize) {
    if n >= 15 {
        let mut rest = n - 15;
        while rest >= 255 {
            out.push(255);
            rest -= 255;
        }
        out.push(rest as u8);
    }
}

/// One LZ4 sequence: `literals`, then a match of `matched` bytes `offset` back (none at the
/// end of a block).
fn push_sequence(out: &mut Vec<u8>, literals: &[u8], matched: Option<(usize, usize)>) {
    let lit = literals.len();
    let m = matched.map_or(0, |(_, len)| len - 4);
    out.push(((lit.min(15) as u8) << 4) | m.min(15) as u8);
    push_length(out, lit);
    out.extend_from_slice(literals);
    if let Some((offset, _)) = matched {
        out.extend_from_slice(&(offset as u16).to_le_bytes());
        push_length(out, m);
    }
}

/// Encodes `input` as one LZ4 block (greedy matching on a hash of 4 bytes), keeping LZ4's end
/// rules: the last 5 bytes are literals and no match starts in the last 12.
pub(super) fn lz4_compress(input: &[u8]) -> Vec<u8> {
    const HASH_BITS: u32 = 14;
    let n = input.len();
    let mut out = Vec::with_capacity(n + n / 255 + 16);
    let mut table = vec![0u32; 1 << HASH_BITS];
    let word = |i: usize| u32::from_le_bytes(input[i..i + 4].try_into().expect("4"));
    let (mut anchor, mut i) = (0usize, 0usize);
    while n >= 13 && i <= n - 13 {
        let w = word(i);
        let h = (w.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize;
        let candidate = table[h] as usize;
        table[h] = (i + 1) as u32;
        if candidate > 0 && i - (candidate - 1) <= 65_535 && word(candidate - 1) == w {
            let from = candidate - 1;
            let mut len = 4;
            while i + len < n - 5 && input[from + len] == input[i + len] {
                len += 1;
            }
            push_sequence(&mut out, &input[anchor..i], Some((i - from, len)));
            i += len;
            anchor = i;
        } else {
            i += 1;
        }
    }
    push_sequence(&mut out, &input[anchor..], None);
    out
}

/// TfFastCompression of `input`: chunk count 0 and one LZ4 block (inputs up to LZ4's 2 GB).
pub(super) fn fast_compress(input: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    out.extend(lz4_compress(input));
    out
}

/// Decodes the integer coding of `count` integers (after LZ4), or `None` when `buf` is too
/// short for them. `wide`: 64-bit integers.
pub(super) fn decode_ints(buf: &[u8], count: usize, wide: bool) -> Option<Vec<i64>> {
    let w = if wide { 8 } else { 4 };
    let codes = count.div_ceil(4);
    // The codes alone take count / 4 bytes: a count the data cannot hold is refused here,
    // before the output is allocated.
    if buf.len() < w + codes {
        return None;
    }
    let read = |pos: usize, n: usize| -> Option<i64> {
        let s = buf.get(pos..pos + n)?;
        Some(match n {
            1 => s[0] as i8 as i64,
            2 => i16::from_le_bytes([s[0], s[1]]) as i64,
            4 => i32::from_le_bytes(s.try_into().ok()?) as i64,
            _ => i64::from_le_bytes(s.try_into().ok()?),
        })
    };
    let common = read(0, w)?;
    let mut pos = w + codes;
    let mut out = Vec::with_capacity(count);
    let mut previous = 0i64;
    for k in 0..count {
        let code = (buf[w + k / 4] >> (2 * (k % 4))) & 3;
        let n = match (code, wide) {
            (0, _) => 0,
            (1, false) => 1,
            (2, false) | (1, true) => 2,
            (3, false) | (2, true) => 4,
            _ => 8,
        };
        let delta = if n == 0 { common } else { read(pos, n)? };
        pos += n;
        // Sums wrap in the integers' own width, as the encoder's differences do.
        previous = if wide {
            previous.wrapping_add(delta)
        } else {
            (previous as i32).wrapping_add(delta as i32) as i64
        };
        out.push(previous);
    }
    Some(out)
}

/// The integer coding of 32-bit `values`, before LZ4: the most common delta (the smallest of
/// equally common ones), the 2-bit codes, then each other delta in the fewest of 8, 16 or 32
/// bits.
pub(super) fn encode_ints(values: &[i32]) -> Vec<u8> {
    let deltas: Vec<i32> = values
        .iter()
        .scan(0i32, |previous, &v| {
            let d = v.wrapping_sub(*previous);
            *previous = v;
            Some(d)
        })
        .collect();
    let mut sorted = deltas.clone();
    sorted.sort_unstable();
    let (mut common, mut best) = (0i32, 0usize);
    for run in sorted.chunk_by(|a, b| a == b) {
        if run.len() > best {
            (common, best) = (run[0], run.len());
        }
    }
    let codes = deltas.len().div_ceil(4);
    let mut out = common.to_le_bytes().to_vec();
    out.resize(4 + codes, 0);
    for (k, &d) in deltas.iter().enumerate() {
        let code: u8 = if d == common {
            0
        } else if i8::try_from(d).is_ok() {
            out.push(d as i8 as u8);
            1
        } else if let Ok(d) = i16::try_from(d) {
            out.extend_from_slice(&d.to_le_bytes());
            2
        } else {
            out.extend_from_slice(&d.to_le_bytes());
            3
        };
        out[4 + k / 4] |= code << (2 * (k % 4));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lz4_blocks_decode_literals_and_overlapping_matches() {
        // "abc" as literals, then a match of 6 at offset 3: "abcabcabc".
        let block = [0x32, b'a', b'b', b'c', 3, 0, 0x10, b'!'];
        assert_eq!(lz4_block(&block, 64).unwrap(), b"abcabcabc!");
        // An offset before the start, or output past the limit, is refused.
        assert!(lz4_block(&[0x12, b'a', 5, 0], 64).is_none());
        assert!(lz4_block(&block, 5).is_none());
    }

    #[test]
    fn lz4_compression_decodes_to_its_input_and_keeps_the_end_rules() {
        let mut inputs: Vec<Vec<u8>> = vec![
            Vec::new(),
            b"a".to_vec(),
            b"abcabcabcabcabcabc".to_vec(),
            vec![7u8; 100_000],
        ];
        // Text-like bytes with long repeats and lengths past 15 and 255.
        let mut state = 12345u32;
        let mut mixed = Vec::new();
        for k in 0..20_000 {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            mixed.push(if k % 300 < 280 {
                b'x'
            } else {
                (state >> 24) as u8
            });
        }
        inputs.push(mixed);
        for input in inputs {
            let block = lz4_compress(&input);
            assert_eq!(lz4_block(&block, input.len()).unwrap(), input);
            if input.len() > 1000 {
                assert!(block.len() < input.len() / 4, "{} bytes", block.len());
            }
            // The last sequence is literals only: its token's match nibble is 0 and the
            // block ends with at least min(5, n) literal bytes.
            let tail = input.len().min(5);
            assert_eq!(block[block.len() - tail..], input[input.len() - tail..]);
        }
    }

    #[test]
    fn integer_coding_round_trips_with_every_width() {
        let values: Vec<i32> = vec![
            0,
            1,
            2,
            3,
            4,
            5,
            100,
            -100,
            40_000,
            -40_000,
            i32::MAX,
            i32::MIN,
            7,
            8,
            9,
        ];
        let buf = encode_ints(&values);
        // Common delta 1 (five times); widths 8 (e.g. 1 -> 2 is common), 16, 32.
        assert_eq!(&buf[..4], &1i32.to_le_bytes());
        let back = decode_ints(&buf, values.len(), false).unwrap();
        assert_eq!(back, values.iter().map(|&v| v as i64).collect::<Vec<_>>());
        assert!(decode_ints(&buf[..5], values.len(), false).is_none());
    }
}
