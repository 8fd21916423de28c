//! An adaptive binary range coder (the LZMA coder's arithmetic: 32-bit range, 11-bit
//! probabilities adapted by a shift of 5), and the binarisation of signed integers on top of
//! it, with contexts (`format-spec.md`, section 4.2). Integer arithmetic only: every decoder
//! decodes the same bits.
//!
//! A probability `p` (0 < p < 2048) is that of a 0 bit, in units of 2^-11.

/// Probabilities are 11-bit.
const PROB_BITS: u32 = 11;
/// The probability of one half.
pub const HALF: u16 = 1 << (PROB_BITS - 1);
/// Adaptation shift.
const MOVE_BITS: u32 = 5;
/// Renormalise below this range.
const TOP: u32 = 1 << 24;

/// Encodes bits into bytes.
#[derive(Debug)]
pub struct Encoder {
    low: u64,
    range: u32,
    cache: u8,
    cache_size: u64,
    out: Vec<u8>,
}

impl Default for Encoder {
    fn default() -> Self {
        Encoder::new()
    }
}

impl Encoder {
    /// An empty encoder.
    pub fn new() -> Encoder {
        Encoder {
            low: 0,
            range: u32::MAX,
            cache: 0,
            cache_size: 1,
            out: Vec::new(),
        }
    }

    fn shift_low(&mut self) {
        if self.low < 0xFF00_0000 || self.low > 0xFFFF_FFFF {
            let carry = (self.low >> 32) as u8;
            let mut temp = self.cache;
            loop {
                self.out.push(temp.wrapping_add(carry));
                temp = 0xFF;
                self.cache_size -= 1;
                if self.cache_size == 0 {
                    break;
                }
            }
            self.cache = ((self.low >> 24) & 0xFF) as u8;
        }
        self.cache_size += 1;
        self.low = (self.low & 0x00FF_FFFF) << 8;
    }

    /// Codes `bit` with the adaptive probability `p`, then adapts it.
    #[inline]
    pub fn bit(&mut self, p: &mut u16, bit: bool) {
        let bound = (self.range >> PROB_BITS) * *p as u32;
        if !bit {
            self.range = bound;
            *p += ((1 << PROB_BITS) - *p) >> MOVE_BITS;
        } else {
            self.low += bound as u64;
            self.range -= bound;
            *p -= *p >> MOVE_BITS;
        }
        while self.range < TOP {
            self.range <<= 8;
            self.shift_low();
        }
    }

    /// Codes the low `count` bits of `value`, most significant first, each with probability
    /// one half.
    pub fn direct(&mut self, value: u32, count: u32) {
        for k in (0..count).rev() {
            self.range >>= 1;
            if (value >> k) & 1 == 1 {
                self.low += self.range as u64;
            }
            while self.range < TOP {
                self.range <<= 8;
                self.shift_low();
            }
        }
    }

    /// The bytes, flushed.
    pub fn finish(mut self) -> Vec<u8> {
        for _ in 0..5 {
            self.shift_low();
        }
        self.out
    }
}

/// Decodes bits from bytes. Reading past the end reads zero bytes and is counted, so a
/// caller can refuse a stream that was too short ([`Decoder::overrun`]).
#[derive(Debug)]
pub struct Decoder<'a> {
    bytes: &'a [u8],
    at: usize,
    range: u32,
    code: u32,
    overrun: usize,
}

impl<'a> Decoder<'a> {
    /// A decoder over `bytes` (an encoder's output); `None` when its first byte is not 0, as
    /// every encoder writes it.
    pub fn new(bytes: &'a [u8]) -> Option<Decoder<'a>> {
        if bytes.first() != Some(&0) {
            return None;
        }
        let mut d = Decoder {
            bytes,
            at: 1,
            range: u32::MAX,
            code: 0,
            overrun: 0,
        };
        for _ in 0..4 {
            d.code = (d.code << 8) | d.next_byte() as u32;
        }
        Some(d)
    }

    #[inline]
    fn next_byte(&mut self) -> u8 {
        match self.bytes.get(self.at) {
            Some(&b) => {
                self.at += 1;
                b
            }
            None => {
                self.overrun += 1;
                0
            }
        }
    }

    /// Decodes a bit with the adaptive probability `p`, then adapts it (as [`Encoder::bit`]).
    #[inline]
    pub fn bit(&mut self, p: &mut u16) -> bool {
        let bound = (self.range >> PROB_BITS) * *p as u32;
        let bit = if self.code < bound {
            self.range = bound;
            *p += ((1 << PROB_BITS) - *p) >> MOVE_BITS;
            false
        } else {
            self.code -= bound;
            self.range -= bound;
            *p -= *p >> MOVE_BITS;
            true
        };
        while self.range < TOP {
            self.range <<= 8;
            self.code = (self.code << 8) | self.next_byte() as u32;
        }
        bit
    }

    /// Decodes `count` bits of probability one half, most significant first.
    pub fn direct(&mut self, count: u32) -> u32 {
        let mut value = 0u32;
        for _ in 0..count {
            self.range >>= 1;
            let bit = self.code >= self.range;
            if bit {
                self.code -= self.range;
            }
            value = (value << 1) | bit as u32;
            while self.range < TOP {
                self.range <<= 8;
                self.code = (self.code << 8) | self.next_byte() as u32;
            }
        }
        value
    }

    /// Bytes read past the end of the input (a complete stream reads none: the encoder's
    /// flush writes every byte the decoder needs).
    pub fn overrun(&self) -> usize {
        self.overrun
    }

    /// Bytes of the input not read.
    pub fn unread(&self) -> usize {
        self.bytes.len() - self.at.min(self.bytes.len())
    }
}

/// Largest magnitude class of [`Integers`]: values up to 2^31 in magnitude.
const CLASSES: usize = 32;

/// Adaptive models for signed integers in `contexts` magnitude contexts and `signs` sign
/// contexts: per magnitude context, a zero flag and the magnitude's bit length (unary,
/// adaptive per length), then its bits below the leading one (the first two adaptive per
/// length, the rest direct); the sign in its own context.
#[derive(Clone, Debug)]
pub struct Integers {
    zero: Vec<u16>,
    sign: Vec<u16>,
    length: Vec<[u16; CLASSES]>,
    high: Vec<[[u16; 4]; CLASSES]>,
}

impl Integers {
    /// Fresh models (every probability one half).
    pub fn new(contexts: usize, signs: usize) -> Integers {
        Integers {
            zero: vec![HALF; contexts],
            sign: vec![HALF; signs],
            length: vec![[HALF; CLASSES]; contexts],
            high: vec![[[HALF; 4]; CLASSES]; contexts],
        }
    }

    /// Codes `v` (any i32; -2^31 as the magnitude 2^31) in magnitude context `c` and sign
    /// context `s`.
    pub fn encode(&mut self, e: &mut Encoder, c: usize, s: usize, v: i32) {
        e.bit(&mut self.zero[c], v != 0);
        if v == 0 {
            return;
        }
        e.bit(&mut self.sign[s], v < 0);
        let m = v.unsigned_abs(); // >= 1
        let bits = 32 - m.leading_zeros(); // 1 ..= 32
        let class = (bits - 1) as usize;
        for k in 0..class {
            e.bit(&mut self.length[c][k], true);
        }
        if class + 1 < CLASSES {
            e.bit(&mut self.length[c][class], false);
        }
        self.below(e, c, class, m);
    }

    fn below(&mut self, e: &mut Encoder, c: usize, class: usize, m: u32) {
        // The bits below the leading one: the first two with models (the tree of their
        // values), the rest direct.
        let rest = class as u32;
        let modelled = rest.min(2);
        let mut node = 1usize;
        for k in 0..modelled {
            let bit = (m >> (rest - 1 - k)) & 1 == 1;
            e.bit(&mut self.high[c][class][node], bit);
            node = 2 * node + bit as usize;
        }
        let direct = rest - modelled;
        if direct > 0 {
            e.direct(m & ((1u32 << direct) - 1), direct);
        }
    }

    /// Decodes a value coded by [`Integers::encode`] in contexts `c` and `s`.
    pub fn decode(&mut self, d: &mut Decoder, c: usize, s: usize) -> i32 {
        if !d.bit(&mut self.zero[c]) {
            return 0;
        }
        let negative = d.bit(&mut self.sign[s]);
        let mut class = 0usize;
        while class + 1 < CLASSES && d.bit(&mut self.length[c][class]) {
            class += 1;
        }
        let rest = class as u32;
        let modelled = rest.min(2);
        let mut m = 1u32;
        let mut node = 1usize;
        for _ in 0..modelled {
            let bit = d.bit(&mut self.high[c][class][node]);
            node = 2 * node + bit as usize;
            m = (m << 1) | bit as u32;
        }
        let direct = rest - modelled;
        if direct > 0 {
            m = (m << direct) | d.direct(direct);
        }
        // Modulo 2^32: -2^31 is the magnitude 2^31 with its sign; larger ones wrap.
        let m = m as i32;
        if negative { m.wrapping_neg() } else { m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_round_trip_in_their_contexts() {
        let mut state = 5u32;
        let mut next = || {
            state = state.wrapping_mul(1664525).wrapping_add(1013904223);
            state
        };
        let values: Vec<(usize, i32)> = (0..20000)
            .map(|k| {
                let r = next();
                let v = match k % 7 {
                    0 => 0,
                    1 => (r % 5) as i32 - 2,
                    2 => (r >> 1) as i32 * if r & 1 == 1 { -1 } else { 1 },
                    3 => i32::MAX,
                    4 => -i32::MAX,
                    _ => (r % 300) as i32 - 150,
                };
                ((r >> 28) as usize % 3, v)
            })
            .collect();
        let mut e = Encoder::new();
        let mut m = Integers::new(3, 2);
        for &(c, v) in &values {
            m.encode(&mut e, c, c % 2, v);
        }
        e.direct(0b1011, 4);
        let bytes = e.finish();
        let mut d = Decoder::new(&bytes).unwrap();
        let mut m = Integers::new(3, 2);
        for &(c, v) in &values {
            assert_eq!(m.decode(&mut d, c, c % 2), v);
        }
        assert_eq!(d.direct(4), 0b1011);
        assert_eq!(d.overrun(), 0);
    }

    #[test]
    fn skewed_bits_cost_little() {
        // 10,000 bits, one in a hundred set: about 0.08 bits each (entropy 0.081).
        let mut e = Encoder::new();
        let mut p = HALF;
        for k in 0..10000 {
            e.bit(&mut p, k % 100 == 0);
        }
        let bytes = e.finish();
        assert!(bytes.len() < 140, "{} bytes", bytes.len());
    }

    #[test]
    fn garbage_decodes_without_panicking() {
        let mut state = 1u32;
        for len in [1usize, 2, 7, 100] {
            let mut bytes: Vec<u8> = (0..len)
                .map(|_| {
                    state = state.wrapping_mul(22695477).wrapping_add(1);
                    (state >> 24) as u8
                })
                .collect();
            bytes[0] = 0;
            let mut d = Decoder::new(&bytes).unwrap();
            let mut m = Integers::new(2, 1);
            for k in 0..1000 {
                m.decode(&mut d, k % 2, 0);
            }
            assert!(d.overrun() > 0 || len >= 100);
        }
        assert!(Decoder::new(&[1, 2, 3]).is_none());
    }
}
