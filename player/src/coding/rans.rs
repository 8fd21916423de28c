//! The entropy coder of position codings 3 and 4 (`format-spec.md`, section 4.2.1): residuals
//! as *tokens* of a 131-letter alphabet, each coded with a static frequency table by a range
//! asymmetric numeral system (rANS, Duda 2013; byte-wise layout after Giesen 2014), and the
//! low bits of large magnitudes as raw bits in a stream of their own.
//!
//! A token costs one table lookup, one multiply and at most one 16-bit read to decode, where
//! the adaptive binary coder of [`super::range`] spends one dependent decision a bit of the
//! residual's length.
//!
//! Tokens of a residual `r` (`u = |r|`, sign `s`, 1 when negative):
//!
//! ```text
//! r = 0         -> token 0
//! 1 <= u < 8    -> bucket b = u, no raw bits
//! u >= 8        -> e = floor(log2 u), h = bit e-1 of u, bucket b = 8 + 2 (e - 3) + h,
//!                  raw bits: the e - 1 bits of u below h
//! token = 2 b - 1 + s
//! ```
//!
//! The rANS state `x` lives in `[2^16, 2^32)`; a table's frequencies sum to `2^12`; decoding a
//! token with frequency `f` and cumulative frequency `c`: `slot = x mod 2^12`, the token whose
//! range holds `slot`, `x = f (x >> 12) + slot - c`, then one 16-bit little-endian word in when
//! `x < 2^16`.

/// Bits of a frequency table's total: frequencies sum to `2^PRECISION`.
pub const PRECISION: u32 = 12;

/// The sum of a table's frequencies.
pub const TOTAL: u32 = 1 << PRECISION;

/// The lower end of the rANS state's range (the encoder's initial and the decoder's final
/// state).
pub const STATE_LOW: u32 = 1 << 16;

/// Letters of the token alphabet: 0, and 2 signs x 65 buckets (1 ..= 65).
pub const TOKENS: usize = 131;

/// Buckets below this are magnitudes themselves; from it on, a bucket holds a length and one
/// more bit.
const DIRECT: u32 = 8;

/// The token of residual `r`, with its raw bits (value, count).
#[inline]
pub fn tokenize(r: i32) -> (u8, u32, u32) {
    if r == 0 {
        return (0, 0, 0);
    }
    let u = r.unsigned_abs();
    let s = (r < 0) as u32;
    if u < DIRECT {
        return ((2 * u - 1 + s) as u8, 0, 0);
    }
    let e = 31 - u.leading_zeros();
    let h = (u >> (e - 1)) & 1;
    let b = DIRECT + 2 * (e - 3) + h;
    ((2 * b - 1 + s) as u8, u & ((1 << (e - 1)) - 1), e - 1)
}

/// How many raw bits follow token `t`.
#[inline]
pub const fn raw_bits(t: u8) -> u32 {
    let b = (t as u32 + 1) >> 1;
    if b < DIRECT { 0 } else { 2 + (b - DIRECT) / 2 }
}

/// The residual of token `t` (`t < TOKENS`) with its raw bits `raw` (`raw_bits(t)` of them),
/// reduced modulo 2^32 into an i32. Without branches on the token (they would mispredict).
#[inline]
pub const fn detokenize(t: u8, raw: u32) -> i32 {
    let b = (t as u32 + 1) >> 1;
    let big = b.wrapping_sub(DIRECT);
    let e = (3 + (big >> 1)) & 31;
    let large = (1u32 << e) | ((big & 1) << (e.wrapping_sub(1) & 31)) | raw;
    let u = if b < DIRECT { b } else { large };
    // Even tokens but 0 are negative: negate as (u ^ m) - m with m all ones.
    let m = (((t & 1) ^ 1) as u32 & (t != 0) as u32).wrapping_neg();
    ((u ^ m).wrapping_sub(m)) as i32
}

/// Each token's residual without its raw bits (high 32 bits), whether it is negative (bit
/// 8) and how many raw bits follow (the low 8 bits), for [`TokenEntry`]; 0 for bytes that
/// are no token.
static TOKEN_ENTRIES: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut k = 0;
    while k < TOKENS {
        // Even tokens but 0 are negative.
        let negative = (k % 2 == 0 && k > 0) as u64;
        t[k] = ((detokenize(k as u8, 0) as u32 as u64) << 32)
            | negative << 8
            | raw_bits(k as u8) as u64;
        k += 1;
    }
    t
};

/// A token's entry: its residual without raw bits and its raw bit count (at most 30).
#[derive(Clone, Copy, Debug)]
pub struct TokenEntry(u64);

impl TokenEntry {
    /// Token `t`'s.
    #[inline]
    pub fn of(t: u8) -> TokenEntry {
        TokenEntry(TOKEN_ENTRIES[t as usize])
    }

    /// How many raw bits follow.
    #[inline]
    pub fn raw_bits(self) -> u32 {
        self.0 as u32 & 0xFF
    }

    /// The residual with raw bits `raw`: [`detokenize`], as the magnitude without them
    /// plus `raw`, given the sign (a negative residual's low bits subtract).
    #[inline]
    pub fn residual(self, raw: u32) -> i32 {
        let base = (self.0 >> 32) as i32;
        let sign = ((self.0 >> 8) as i32 & 1).wrapping_neg();
        base.wrapping_add((raw as i32 ^ sign).wrapping_sub(sign))
    }
}

/// Frequencies summing to [`TOTAL`] from token counts: every counted token gets at least 1,
/// the rest in proportion, the rounding left over given to (or taken from) the commonest.
/// `None` when nothing was counted.
pub fn normalise(counts: &[u64]) -> Option<Vec<u16>> {
    normalise_to(counts, PRECISION)
}

/// [`normalise`] to a total of `2^bits` (`bits <= PRECISION`).
pub fn normalise_to(counts: &[u64], bits: u32) -> Option<Vec<u16>> {
    const _: () = ();
    let target: u32 = 1 << bits;
    let total: u64 = counts.iter().sum();
    if total == 0 {
        return None;
    }
    let last = counts.iter().rposition(|&c| c > 0).expect("a count");
    let mut f: Vec<u32> = counts[..=last]
        .iter()
        .map(|&c| {
            if c == 0 {
                0
            } else {
                ((c as u128 * target as u128 / total as u128) as u32).max(1)
            }
        })
        .collect();
    let mut sum: i64 = f.iter().map(|&x| x as i64).sum();
    // Take or give the difference a unit at a time from the token it costs least: the
    // largest frequency first (its relative change is the smallest).
    while sum != target as i64 {
        let k = (0..f.len())
            .filter(|&k| sum < target as i64 || f[k] > 1)
            .max_by(|&a, &b| {
                let cost = |k: usize| counts[k] as f64 / f[k] as f64;
                if sum > target as i64 {
                    // Removing from k costs about counts/f bits per unit: take the cheapest.
                    cost(b).total_cmp(&cost(a))
                } else {
                    cost(a).total_cmp(&cost(b))
                }
            })
            .expect("a token to adjust");
        let step = if sum > target as i64 { -1 } else { 1 };
        f[k] = (f[k] as i64 + step) as u32;
        sum += step;
    }
    Some(f.into_iter().map(|x| x as u16).collect())
}

/// Interleaved rANS states of a stream: one an axis, so that the three coordinates of a
/// vertex decode side by side.
pub const LANES: usize = 3;

/// The most tables a [`Tables`] holds.
pub const MAX_TABLES: usize = 512;

/// A set of decoding tables, one a context: each present table's token for every slot
/// `0 .. 2^12`, and each token's frequency and cumulative frequency. Held in arrays of
/// fixed sizes (a power of two tables, 256 tokens) so that a lookup needs no bounds check.
#[derive(Clone, Debug)]
pub struct Tables {
    slots: Box<[[u8; TOTAL as usize]; MAX_TABLES]>,
    /// `freq | cum << 16` of token `t` of table `m` at `[m][t]`.
    entries: Box<[[u32; 256]; MAX_TABLES]>,
    present: [bool; MAX_TABLES],
}

impl Tables {
    /// `count` (<= [`MAX_TABLES`]) tables, all empty.
    pub fn new(count: usize) -> Tables {
        assert!(count <= MAX_TABLES, "{count} tables (at most {MAX_TABLES})");
        let slots: Box<[[u8; TOTAL as usize]]> = vec![[0; TOTAL as usize]; MAX_TABLES].into();
        let entries: Box<[[u32; 256]]> = vec![[0; 256]; MAX_TABLES].into();
        Tables {
            slots: slots.try_into().expect("MAX_TABLES"),
            entries: entries.try_into().expect("MAX_TABLES"),
            present: [false; MAX_TABLES],
        }
    }

    /// Makes table `m` the one of `freq` (at most [`TOKENS`] entries); `Err` unless they sum
    /// to [`TOTAL`].
    pub fn set(&mut self, m: usize, freq: &[u16]) -> Result<(), String> {
        if m >= MAX_TABLES {
            return Err(format!("table {m} (at most {MAX_TABLES})"));
        }
        if freq.len() > TOKENS {
            return Err(format!("{} tokens (at most {TOKENS})", freq.len()));
        }
        let sum: u32 = freq.iter().map(|&f| f as u32).sum();
        if sum != TOTAL {
            return Err(format!("frequencies sum to {sum}, not {TOTAL}"));
        }
        let slots = &mut self.slots[m];
        let entries = &mut self.entries[m];
        entries.fill(0);
        let mut c = 0usize;
        for (t, &f) in freq.iter().enumerate() {
            entries[t] = f as u32 | (c as u32) << 16;
            slots[c..c + f as usize].fill(t as u8);
            c += f as usize;
        }
        self.present[m] = true;
        Ok(())
    }

    /// Whether table `m` was set.
    #[inline]
    pub fn present(&self, m: usize) -> bool {
        self.present[m % MAX_TABLES]
    }

    /// Frequency and cumulative frequency of token `t` in table `m` (the encoder's view; `t`
    /// counted there).
    #[inline]
    pub fn range(&self, m: usize, t: u8) -> (u32, u32) {
        let e = self.entries[m][t as usize];
        (e & 0xFFFF, e >> 16)
    }
}

/// Writes tokens backwards on [`LANES`] interleaved states: [`RansEncoder::put`] them in the
/// reverse of their decoding order, then [`RansEncoder::finish`] gives the stream in
/// decoding order.
#[derive(Debug)]
pub struct RansEncoder {
    x: [u32; LANES],
    /// 16-bit words in the order written (the reverse of reading).
    words: Vec<u16>,
}

impl Default for RansEncoder {
    fn default() -> Self {
        RansEncoder::new()
    }
}

impl RansEncoder {
    /// An encoder with every state at [`STATE_LOW`].
    pub fn new() -> RansEncoder {
        RansEncoder {
            x: [STATE_LOW; LANES],
            words: Vec::new(),
        }
    }

    /// Codes a token of frequency `f > 0` and cumulative frequency `c` on state `lane`.
    #[inline]
    pub fn put(&mut self, lane: usize, f: u32, c: u32) {
        debug_assert!(f > 0 && c + f <= TOTAL);
        let x = &mut self.x[lane];
        // x stays below 2^32 after the step below when x < 2^(32 - 12) f (2^32 itself when
        // f = 2^12, hence u64).
        let max = (((STATE_LOW >> PRECISION) as u64) << 16) * f as u64;
        if *x as u64 >= max {
            self.words.push(*x as u16);
            *x >>= 16;
        }
        *x = ((*x / f) << PRECISION) + *x % f + c;
    }

    /// The stream: the final states (u32 each, little-endian, lane 0 first), then the words
    /// in reading order.
    pub fn finish(self) -> Vec<u8> {
        let mut out = Vec::with_capacity(4 * LANES + 2 * self.words.len());
        for x in self.x {
            out.extend(x.to_le_bytes());
        }
        for w in self.words.iter().rev() {
            out.extend(w.to_le_bytes());
        }
        out
    }
}

/// Reads a stream of [`RansEncoder`].
#[derive(Debug)]
pub struct RansDecoder<'a> {
    x: [u32; LANES],
    bytes: &'a [u8],
    at: usize,
}

impl<'a> RansDecoder<'a> {
    /// A decoder of `bytes`; `Err` unless they hold [`LANES`] states in `[2^16, 2^32)` and
    /// whole words.
    pub fn new(bytes: &'a [u8]) -> Result<RansDecoder<'a>, String> {
        if bytes.len() < 4 * LANES || !bytes.len().is_multiple_of(2) {
            return Err(format!(
                "a rANS stream of {} bytes (needs {}, then whole 16-bit words)",
                bytes.len(),
                4 * LANES
            ));
        }
        let mut x = [0u32; LANES];
        for (k, x) in x.iter_mut().enumerate() {
            *x = u32::from_le_bytes(bytes[4 * k..4 * k + 4].try_into().expect("4 bytes"));
            if *x < STATE_LOW {
                return Err(format!("a rANS state of {x}, below 2^16"));
            }
        }
        Ok(RansDecoder {
            x,
            bytes,
            at: 4 * LANES,
        })
    }

    /// Decodes one token with table `m` of `tables` on state `lane`. Past the end of the
    /// stream a word reads as 0 and [`RansDecoder::ended_early`] says so; a table not
    /// present decodes token 0 from a state below 2^16 (its frequencies are 0), which the
    /// caller must treat as an error.
    #[inline]
    pub fn get(&mut self, lane: usize, tables: &Tables, m: usize) -> u8 {
        let (t, x, at) = Self::step(self.x[lane], self.at, self.bytes, tables, m);
        (self.x[lane], self.at) = (x, at);
        t
    }

    /// Decodes a token on each lane, lane 0 first, with tables `m[0]`, `m[1]` and `m[2]`
    /// (as three [`RansDecoder::get`]s, with the states held in registers).
    #[inline(always)]
    pub fn get3(&mut self, tables: &Tables, m: [usize; LANES]) -> [u8; LANES] {
        let (t0, x0, at) = Self::step(self.x[0], self.at, self.bytes, tables, m[0]);
        let (t1, x1, at) = Self::step(self.x[1], at, self.bytes, tables, m[1]);
        let (t2, x2, at) = Self::step(self.x[2], at, self.bytes, tables, m[2]);
        (self.x, self.at) = ([x0, x1, x2], at);
        [t0, t1, t2]
    }

    /// One token from state `x` with the stream at `at`: the token, the next state and
    /// position.
    #[inline(always)]
    fn step(x: u32, at: usize, bytes: &[u8], tables: &Tables, m: usize) -> (u8, u32, usize) {
        let m = m % MAX_TABLES;
        let slot = x & (TOTAL - 1);
        let t = tables.slots[m][slot as usize];
        let e = tables.entries[m][t as usize];
        let x = (e & 0xFFFF) * (x >> PRECISION) + slot - (e >> 16);
        // Whether a word comes in depends on the data: select instead of branching (a
        // branch would mispredict often). Past the end the word reads as 0 and the position
        // runs on, which `ended_early` reports.
        let word = match bytes.get(at..at + 2) {
            Some(w) => u16::from_le_bytes([w[0], w[1]]) as u32,
            None => 0,
        };
        let take = x < STATE_LOW;
        let x = if take { (x << 16) | word } else { x };
        (t, x, at + 2 * take as usize)
    }

    /// Whether a token needed a word past the end of the stream.
    #[inline]
    pub fn ended_early(&self) -> bool {
        self.at > self.bytes.len()
    }

    /// Whether the stream ended where it should: every word read and every state back at
    /// 2^16.
    pub fn finished(&self) -> Result<(), String> {
        if self.ended_early() {
            return Err("its rANS stream ends early".into());
        }
        if self.at != self.bytes.len() {
            return Err(format!(
                "{} bytes of its rANS stream after the last token",
                self.bytes.len() - self.at
            ));
        }
        if let Some(x) = self.x.iter().find(|&&x| x != STATE_LOW) {
            return Err(format!("its rANS stream ends in state {x}, not 2^16"));
        }
        Ok(())
    }
}

/// Raw bits, least significant first, packed from each byte's lowest bit.
#[derive(Debug, Default)]
pub struct BitWriter {
    bytes: Vec<u8>,
    buffer: u64,
    held: u32,
}

impl BitWriter {
    /// Appends the `count` (<= 32) low bits of `value`.
    #[inline]
    pub fn put(&mut self, value: u32, count: u32) {
        debug_assert!(count <= 32 && (count == 32 || value >> count == 0));
        self.buffer |= (value as u64) << self.held;
        self.held += count;
        while self.held >= 8 {
            self.bytes.push(self.buffer as u8);
            self.buffer >>= 8;
            self.held -= 8;
        }
    }

    /// The bytes, the last padded with zero bits.
    pub fn finish(mut self) -> Vec<u8> {
        if self.held > 0 {
            self.bytes.push(self.buffer as u8);
        }
        self.bytes
    }
}

/// Reads a [`BitWriter`]'s bits: eight bytes at the read position at a time (from a copy
/// padded with 8 zero bytes), so that a read has no branch on how many bits are held.
#[derive(Debug)]
pub struct BitReader {
    padded: Vec<u8>,
    /// The stream's length in bits.
    bits: u64,
    /// Bits read.
    bit: u64,
}

impl BitReader {
    /// A reader of `bytes`.
    pub fn new(bytes: &[u8]) -> BitReader {
        let mut padded = Vec::with_capacity(bytes.len() + 8);
        padded.extend_from_slice(bytes);
        padded.extend_from_slice(&[0; 8]);
        BitReader {
            padded,
            bits: 8 * bytes.len() as u64,
            bit: 0,
        }
    }

    /// The next `count` (<= 32) bits; past the end they read as 0 and
    /// [`BitReader::ended_early`] says so.
    #[inline]
    pub fn get(&mut self, count: u32) -> u32 {
        let byte = (self.bit >> 3) as usize;
        let word = match self.padded.get(byte..byte + 8) {
            Some(b) => u64::from_le_bytes(b.try_into().expect("8 bytes")),
            None => 0,
        };
        let v = (word >> (self.bit & 7)) & ((1u64 << count) - 1);
        self.bit += count as u64;
        v as u32
    }

    /// The next `counts[0]`, `counts[1]` and `counts[2]` bits (each <= 32), as three
    /// [`BitReader::get`]s: from one load when they come to 56 bits at most.
    #[inline(always)]
    pub fn get3(&mut self, counts: [u32; 3]) -> [u32; 3] {
        let total = counts[0] + counts[1] + counts[2];
        if total > 56 {
            return counts.map(|c| self.get(c));
        }
        let byte = (self.bit >> 3) as usize;
        let word = match self.padded.get(byte..byte + 8) {
            Some(b) => u64::from_le_bytes(b.try_into().expect("8 bytes")),
            None => 0,
        } >> (self.bit & 7);
        self.bit += total as u64;
        let mask = |c: u32| (1u64 << c) - 1;
        [
            (word & mask(counts[0])) as u32,
            ((word >> counts[0]) & mask(counts[1])) as u32,
            ((word >> (counts[0] + counts[1])) & mask(counts[2])) as u32,
        ]
    }

    /// Whether more bits were read than the stream holds.
    #[inline]
    pub fn ended_early(&self) -> bool {
        self.bit > self.bits
    }

    /// Whether the stream ended where it should: fewer than 8 bits left, all of them 0.
    pub fn finished(&mut self) -> Result<(), String> {
        if self.ended_early() {
            return Err("its raw bits end early".into());
        }
        let left = self.bits - self.bit;
        if left >= 8 {
            return Err(format!("{left} raw bits after the last token"));
        }
        let last = self.padded[(self.bits / 8) as usize - usize::from(left > 0)];
        if left > 0 && last >> (self.bit & 7) != 0 {
            return Err("raw bits after the last token are not zero".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_round_trip_every_width() {
        let mut values = vec![0, 1, -1, 7, -7, 8, -8, 11, 12, 15, 16, i32::MAX, i32::MIN];
        for e in 0..31 {
            values.extend([1 << e, (1 << e) + 1, -(1 << e), ((2i64 << e) - 1) as i32]);
        }
        for r in values {
            let (t, raw, bits) = tokenize(r);
            assert!((t as usize) < TOKENS, "{r}");
            assert_eq!(bits, raw_bits(t), "{r}");
            assert!(bits == 32 || raw >> bits == 0);
            assert_eq!(detokenize(t, raw), r, "{r}");
        }
        // The table's view of every token agrees.
        for t in 0..TOKENS as u8 {
            let e = TokenEntry::of(t);
            assert_eq!(e.raw_bits(), raw_bits(t));
            let top = if raw_bits(t) == 0 {
                0
            } else {
                (1u32 << raw_bits(t)) - 1
            };
            for raw in [0, 1, top / 3, top] {
                let raw = raw & top;
                assert_eq!(e.residual(raw), detokenize(t, raw), "{t} {raw}");
            }
        }
        // By hand: 5 -> bucket 5, token 9; -12 = 0b1100: e = 3, h = 1, bucket 9, token 18,
        // raw bits 0b00 (2 of them).
        assert_eq!(tokenize(5), (9, 0, 0));
        assert_eq!(tokenize(-12), (18, 0, 2));
        assert_eq!(tokenize(i32::MIN), (2 * (8 + 2 * 28) as u8, 0, 30));
    }

    #[test]
    fn normalised_frequencies_sum_and_keep_every_token() {
        let counts = [1000u64, 0, 1, 1, 3, 0, 0, 5000, 0];
        let f = normalise(&counts).unwrap();
        assert_eq!(f.len(), 8);
        assert_eq!(f.iter().map(|&x| x as u32).sum::<u32>(), TOTAL);
        for (k, &c) in counts.iter().enumerate().take(8) {
            assert_eq!(c > 0, f[k] > 0, "{k}");
        }
        assert!(normalise(&[0, 0]).is_none());
        assert_eq!(normalise(&[7]).unwrap(), vec![TOTAL as u16]);
    }

    #[test]
    fn tokens_and_bits_round_trip_and_cost_their_entropy() {
        let counts = [9000u64, 500, 400, 50, 40, 5, 5];
        let mut tables = Tables::new(2);
        tables.set(1, &normalise(&counts).unwrap()).unwrap();
        let mut seq = Vec::new();
        let mut s = 12345u32;
        for _ in 0..20000 {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            let mut r = (s >> 8) % 10000;
            let mut t = 0;
            while r >= counts[t] as u32 {
                r -= counts[t] as u32;
                t += 1;
            }
            seq.push(t as u8);
        }
        let mut e = RansEncoder::new();
        let mut bits = BitWriter::default();
        for (k, &t) in seq.iter().enumerate().rev() {
            let (f, c) = tables.range(1, t);
            e.put(k % LANES, f, c);
        }
        for (k, _) in seq.iter().enumerate() {
            bits.put((k % 8) as u32, 3);
        }
        let stream = e.finish();
        let raw = bits.finish();
        let entropy: f64 = counts
            .iter()
            .map(|&c| {
                let p = c as f64 / 10000.0;
                -p * p.log2() * seq.len() as f64
            })
            .sum();
        assert!((stream.len() * 8) as f64 <= entropy * 1.02 + 128.0);
        let mut d = RansDecoder::new(&stream).unwrap();
        let mut r = BitReader::new(&raw);
        for (k, &t) in seq.iter().enumerate() {
            assert_eq!(d.get(k % LANES, &tables, 1), t);
            assert_eq!(r.get(3), (k % 8) as u32);
        }
        d.finished().unwrap();
        r.finished().unwrap();
        // One word short: the decoder says so instead of reading on.
        let mut d = RansDecoder::new(&stream[..stream.len() - 2]).unwrap();
        for k in 0..seq.len() {
            d.get(k % LANES, &tables, 1);
        }
        assert!(d.ended_early() || d.finished().is_err());
    }

    #[test]
    fn garbage_decodes_without_panicking() {
        let mut tables = Tables::new(2);
        tables
            .set(0, &normalise(&[5, 1, 1, 0, 3]).unwrap())
            .unwrap();
        let mut s = 7u32;
        let bytes: Vec<u8> = (0..4000)
            .map(|_| {
                s = s.wrapping_mul(1103515245).wrapping_add(12345);
                (s >> 16) as u8
            })
            .collect();
        if let Ok(mut d) = RansDecoder::new(&bytes) {
            let mut k = 0;
            while !d.ended_early() {
                d.get(k % LANES, &tables, k % 2);
                k += 1;
            }
        }
        let mut r = BitReader::new(&bytes[..37]);
        while !r.ended_early() {
            r.get(13);
        }
        assert!(r.finished().is_err());
        assert!(tables.set(0, &[4095]).is_err());
    }
}
