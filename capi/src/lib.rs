//! flatskin-capi: the C ABI of `flatskin-player`'s push decoder, for engines (link the
//! shared or static library, include `include/flatskin.h`, which cbindgen generates from this
//! file) and for hosts of the `.wasm` build (JavaScript allocates with [`fsk_alloc`], copies
//! bytes in, and reads results out of the module's memory).
//!
//! A decoder is an opaque pointer from [`fsk_decoder_new`], freed by [`fsk_decoder_free`].
//! Calls return 0 (or a frame index) on success and a negative value on error, the message of
//! which [`fsk_error`] copies out. Buffers are the caller's: a wrong length is an error, never
//! a write past its end. Arrays the decoder owns ([`fsk_rest`], ...) stay valid until the
//! decoder is freed.

#![warn(missing_docs)]

mod asset;

pub use asset::{
    fsk_attribute_corners, fsk_attribute_values, fsk_describe, fsk_face_materials, fsk_image_bytes,
};

use flatskin_player::{Affine, Weights};
use flatskin_player::{DecodeError, IndexEntry, Limits, Next, StreamDecoder, UsageError};

/// The decoder behind the C ABI's opaque pointer.
pub struct FskDecoder {
    inner: StreamDecoder,
    message: String,
    positions: Vec<[f32; 3]>,
    matrices: Vec<Affine>,
}

/// `fsk_next_frame` / `fsk_next_matrices`: the frame's group has not arrived yet (and any
/// call that needs the header or the rig before it is in).
pub const FSK_NEED_DATA: i64 = -1;
/// `fsk_next_frame` / `fsk_next_matrices`: every frame has been handed out.
pub const FSK_END: i64 = -2;
/// Any call: an error; [`fsk_error`] has the message.
pub const FSK_ERROR: i64 = -3;
/// [`fsk_parse_tail`]: the file has no index.
pub const FSK_NO_INDEX: i64 = -4;

fn decoder<'a>(d: *mut FskDecoder) -> Option<&'a mut FskDecoder> {
    // SAFETY: the caller passes a pointer from fsk_decoder_new (or null), per this module's
    // contract.
    unsafe { d.as_mut() }
}

impl FskDecoder {
    fn record(&mut self, e: DecodeError) -> i64 {
        self.message = e.to_string();
        FSK_ERROR
    }
}

/// A new decoder; `max_bytes` bounds what a file may make it allocate (0: 1 GiB).
#[unsafe(no_mangle)]
pub extern "C" fn fsk_decoder_new(max_bytes: u64) -> *mut FskDecoder {
    let mut limits = Limits::default();
    if max_bytes > 0 {
        limits.max_bytes = usize::try_from(max_bytes).unwrap_or(usize::MAX);
    }
    Box::into_raw(Box::new(FskDecoder {
        inner: StreamDecoder::new(limits.into()),
        message: String::new(),
        positions: Vec::new(),
        matrices: Vec::new(),
    }))
}

/// Frees a decoder (null is ignored).
///
/// # Safety
/// `d` comes from [`fsk_decoder_new`] and is not used afterwards.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_decoder_free(d: *mut FskDecoder) {
    if !d.is_null() {
        // SAFETY: per the contract, d came from Box::into_raw in fsk_decoder_new.
        drop(unsafe { Box::from_raw(d) });
    }
}

/// Feeds `len` bytes at `data`. Returns 0, or [`FSK_ERROR`] (frames before the error can
/// still be taken out).
///
/// # Safety
/// `d` is a live decoder; `data` points at `len` readable bytes (or `len` is 0).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_push(d: *mut FskDecoder, data: *const u8, len: usize) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    // SAFETY: the caller guarantees len readable bytes at data.
    match d.inner.push(unsafe { bytes(data, len) }) {
        Ok(()) => 0,
        Err(e) => d.record(e),
    }
}

/// The input has ended. Returns 0, or [`FSK_ERROR`] (a stream cut before its end).
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_finish(d: *mut FskDecoder) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    match d.inner.finish() {
        Ok(()) => 0,
        Err(e) => d.record(e),
    }
}

/// Writes the header into `out[0..8]`: N, P, h, frames per group, T, then the weight, matrix
/// and rest codings (the `HEAD` bytes: 0 or 1, and 2 for weights finer than 16 bits).
/// Returns 0, or [`FSK_NEED_DATA`] before the header is in.
///
/// # Safety
/// `d` is a live decoder; `out` points at 8 writable u32.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_header(d: *mut FskDecoder, out: *mut u32) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let Some(h) = d.inner.header() else {
        return FSK_NEED_DATA;
    };
    if out.is_null() {
        return FSK_ERROR;
    }
    let [weights, matrices, rest] = h.codings().to_bytes();
    let values = [
        h.vertices() as u32,
        h.frames() as u32,
        h.handles() as u32,
        h.frames_per_group() as u32,
        h.triangles() as u32,
        weights as u32,
        matrices as u32,
        rest as u32,
    ];
    // SAFETY: the caller guarantees 8 writable u32 at out.
    unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), out, 8) };
    0
}

/// Writes the timing into `out[0..3]`: start frame, sample rate, frames per second. Returns 0,
/// or [`FSK_NEED_DATA`].
///
/// # Safety
/// `d` is a live decoder; `out` points at 3 writable f32.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_timing(d: *mut FskDecoder, out: *mut f32) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let Some(h) = d.inner.header() else {
        return FSK_NEED_DATA;
    };
    if out.is_null() {
        return FSK_ERROR;
    }
    let t = h.timing();
    let values = [t.start_frame, t.sample_rate, t.fps];
    // SAFETY: the caller guarantees 3 writable f32 at out.
    unsafe { std::ptr::copy_nonoverlapping(values.as_ptr(), out, 3) };
    0
}

/// 1 once the rig (rest pose, weights, triangles) is in, else 0.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_has_rig(d: *mut FskDecoder) -> i64 {
    decoder(d).map_or(0, |d| d.inner.has_rig() as i64)
}

/// Weight slots per vertex as stored: K for sparse weights (see [`fsk_weight_handles`]), 0 for
/// dense ones (see [`fsk_weights_dense`]); [`FSK_NEED_DATA`] before the rig is in.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_influences(d: *mut FskDecoder) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    if !d.inner.has_rig() {
        return FSK_NEED_DATA;
    }
    match d.inner.weights() {
        Some(Weights::Dense(_)) => 0,
        Some(Weights::Sparse { influences, .. }) => influences as i64,
        None => FSK_NEED_DATA,
    }
}

/// The 3N rest coordinates (x y z per vertex), or null before the rig is in.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_rest(d: *mut FskDecoder) -> *const f32 {
    match decoder(d) {
        Some(d) if d.inner.has_rig() => d
            .inner
            .rest()
            .map_or(std::ptr::null(), |r| r.as_ptr().cast()),
        _ => std::ptr::null(),
    }
}

/// Dense weights, N x h row-major, or null (sparse weights, or the rig not yet in).
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_weights_dense(d: *mut FskDecoder) -> *const f32 {
    match decoder(d).and_then(|d| d.inner.weights()) {
        Some(Weights::Dense(w)) if !w.is_empty() => w.as_ptr(),
        _ => std::ptr::null(),
    }
}

/// Sparse weights' handles, N x K (in increasing order per vertex, unused slots 0 with weight
/// 0), or null.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_weight_handles(d: *mut FskDecoder) -> *const u32 {
    match decoder(d).and_then(|d| d.inner.weights()) {
        Some(Weights::Sparse { handles, .. }) => handles.as_ptr(),
        _ => std::ptr::null(),
    }
}

/// Sparse weights' values, N x K, or null.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_weight_values(d: *mut FskDecoder) -> *const f32 {
    match decoder(d).and_then(|d| d.inner.weights()) {
        Some(Weights::Sparse { values, .. }) => values.as_ptr(),
        _ => std::ptr::null(),
    }
}

/// The 3T triangle indices, or null when the file has none (or the rig is not yet in).
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_triangles(d: *mut FskDecoder) -> *const u32 {
    match decoder(d).and_then(|d| d.inner.triangles()) {
        Some(t) => t.as_ptr().cast(),
        None => std::ptr::null(),
    }
}

impl FskDecoder {
    /// The next frame's output: `count` items of `W` f32 that `take` writes (positions or
    /// matrices), copied to the caller's `out` of `len` f32.
    ///
    /// # Safety
    /// `out` points at `len` writable f32 (or is null).
    unsafe fn next_into<const W: usize>(
        &mut self,
        out: *mut f32,
        len: usize,
        count: usize,
        what: &'static str,
        scratch: fn(&mut FskDecoder) -> &mut Vec<[f32; W]>,
        take: fn(&mut StreamDecoder, &mut [[f32; W]]) -> Result<Next, DecodeError>,
    ) -> i64 {
        if out.is_null() || len != W * count {
            return self.record(DecodeError::Usage(UsageError::BufferLength {
                what,
                expected: W * count,
                found: len,
            }));
        }
        let mut items = std::mem::take(scratch(self));
        items.resize(count, [0.0; W]);
        let code = match take(&mut self.inner, &mut items) {
            Ok(Next::Frame(p)) => {
                // SAFETY: the caller guarantees len = W * count writable f32 at out.
                unsafe { std::ptr::copy_nonoverlapping(items.as_ptr().cast::<f32>(), out, len) };
                p as i64
            }
            Ok(Next::NeedData) => FSK_NEED_DATA,
            Ok(Next::End) => FSK_END,
            Err(e) => self.record(e),
        };
        *scratch(self) = items;
        code
    }
}

/// Skins the next frame into `out` (`len` f32, which must be 3N); in a file with a position
/// layer, the layer's positions. Returns the frame's index, [`FSK_NEED_DATA`], [`FSK_END`] or
/// [`FSK_ERROR`].
///
/// # Safety
/// `d` is a live decoder; `out` points at `len` writable f32.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_next_frame(d: *mut FskDecoder, out: *mut f32, len: usize) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let Some(n) = d.inner.header().map(|h| h.vertices()) else {
        return FSK_NEED_DATA;
    };
    let (what, take) = ("f32 for positions", StreamDecoder::next_frame);
    // SAFETY: the caller guarantees len writable f32 at out.
    unsafe { d.next_into(out, len, n, what, |d| &mut d.positions, take) }
}

/// Copies the next frame's h matrices (12 f32 each, row-major 3x4) into `out` (`len` f32,
/// which must be 12h). Returns as [`fsk_next_frame`].
///
/// # Safety
/// `d` is a live decoder; `out` points at `len` writable f32.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_next_matrices(d: *mut FskDecoder, out: *mut f32, len: usize) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let Some(h) = d.inner.header().map(|h| h.handles()) else {
        return FSK_NEED_DATA;
    };
    let (what, take) = ("f32 for matrices", StreamDecoder::next_matrices);
    // SAFETY: the caller guarantees len writable f32 at out.
    unsafe { d.next_into(out, len, h, what, |d| &mut d.matrices, take) }
}

/// Skins h matrices (`matrices_len` f32, which must be 12h) with the rig into `out`
/// (`out_len` f32, which must be 3N): x_i = sum_j w_ij M_j [r_i; 1]. Returns 0,
/// [`FSK_NEED_DATA`] before the rig is in, or [`FSK_ERROR`].
///
/// # Safety
/// `d` is a live decoder; `matrices` points at `matrices_len` readable f32 and `out` at
/// `out_len` writable f32.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_skin(
    d: *mut FskDecoder,
    matrices: *const f32,
    matrices_len: usize,
    out: *mut f32,
    out_len: usize,
) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let (Some(header), true) = (d.inner.header(), d.inner.has_rig()) else {
        return FSK_NEED_DATA;
    };
    let (n, h) = (header.vertices(), header.handles());
    let wrong = |what, expected, found| {
        DecodeError::Usage(UsageError::BufferLength {
            what,
            expected,
            found,
        })
    };
    if matrices.is_null() || matrices_len != 12 * h {
        return d.record(wrong("f32 for matrices", 12 * h, matrices_len));
    }
    if out.is_null() || out_len != 3 * n {
        return d.record(wrong("f32 for positions", 3 * n, out_len));
    }
    // SAFETY: the caller guarantees matrices_len = 12h readable f32 at matrices.
    let given = unsafe { std::slice::from_raw_parts(matrices, matrices_len) };
    d.matrices.clear();
    d.matrices.extend(
        given
            .chunks_exact(12)
            .map(|m| <Affine>::try_from(m).expect("12 f32")),
    );
    d.positions.resize(n, [0.0; 3]);
    if let Err(e) = d.inner.skin(&d.matrices, &mut d.positions) {
        return d.record(e);
    }
    // SAFETY: the caller guarantees out_len = 3N writable f32 at out.
    unsafe { std::ptr::copy_nonoverlapping(d.positions.as_ptr().cast::<f32>(), out, out_len) };
    0
}

/// 1 when the file has a position layer (its frames are then the layer's positions, and the
/// matrices only what they were predicted from), 0 when not, [`FSK_NEED_DATA`] before the rig
/// is in.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_has_position_layer(d: *mut FskDecoder) -> i64 {
    match decoder(d) {
        None => FSK_ERROR,
        Some(d) if !d.inner.has_rig() => FSK_NEED_DATA,
        Some(d) => d.inner.has_position_layer() as i64,
    }
}

/// The file offset right after the rig's chunks: the bytes a second decoder is pushed before a
/// group fetched on its own (see [`fsk_seek_to_group`]); [`FSK_NEED_DATA`] before the rig is
/// in.
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_rig_end(d: *mut FskDecoder) -> i64 {
    match decoder(d) {
        None => FSK_ERROR,
        Some(d) => d.inner.rig_end().map_or(FSK_NEED_DATA, |x| x as i64),
    }
}

/// Makes the bytes pushed from now on start at the `GRUP` chunk at `offset` (first frame
/// `first_frame`, from the index), and `frame` the next frame handed out. Returns 0 or
/// [`FSK_ERROR`].
///
/// # Safety
/// `d` is a live decoder.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_seek_to_group(
    d: *mut FskDecoder,
    first_frame: u32,
    offset: u64,
    frame: u32,
) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    let entry = IndexEntry {
        first_frame,
        offset,
    };
    match d.inner.seek_to_group(entry, frame as usize) {
        Ok(()) => 0,
        Err(e) => d.record(e),
    }
}

/// Reads a file's last 20 bytes (its `FEND`; `len` must be 20) of a file of `file_len` bytes:
/// returns the offset of its `INDX` chunk, [`FSK_NO_INDEX`], or [`FSK_ERROR`] (not a `.fsk`
/// tail; the message is `d`'s).
///
/// # Safety
/// `d` is a live decoder; `tail` points at `len` readable bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_parse_tail(
    d: *mut FskDecoder,
    tail: *const u8,
    len: usize,
    file_len: u64,
) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    // SAFETY: the caller guarantees len readable bytes at tail.
    let tail = unsafe { bytes(tail, len) };
    match flatskin_player::decoder::parse_tail(tail, file_len) {
        Ok(Some(offset)) => i64::try_from(offset).unwrap_or(FSK_ERROR),
        Ok(None) => FSK_NO_INDEX,
        Err(e) => d.record(e),
    }
}

/// Reads an `INDX` chunk (`len` bytes at `chunk`, read at file offset `offset`): writes its
/// entries into `out` as pairs (a group's first frame, then its file offset), as many as `cap`
/// u64 hold, and returns how many groups it has (call with `cap` 0 to learn it), or
/// [`FSK_ERROR`].
///
/// # Safety
/// `d` is a live decoder; `chunk` points at `len` readable bytes, `out` at `cap` writable u64.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_parse_index(
    d: *mut FskDecoder,
    chunk: *const u8,
    len: usize,
    offset: u64,
    out: *mut u64,
    cap: usize,
) -> i64 {
    let Some(d) = decoder(d) else {
        return FSK_ERROR;
    };
    // SAFETY: the caller guarantees len readable bytes at chunk.
    let chunk = unsafe { bytes(chunk, len) };
    let entries = match flatskin_player::decoder::parse_index(chunk, offset) {
        Ok(entries) => entries,
        Err(e) => return d.record(e),
    };
    let pairs: Vec<u64> = entries
        .iter()
        .flat_map(|e| [u64::from(e.first_frame), e.offset])
        .take(cap & !1)
        .collect();
    if !out.is_null() {
        // SAFETY: the caller guarantees cap >= pairs.len() writable u64 at out.
        unsafe { std::ptr::copy_nonoverlapping(pairs.as_ptr(), out, pairs.len()) };
    }
    entries.len() as i64
}

/// `len` bytes at `data` (none when `len` is 0 or `data` null).
///
/// # Safety
/// `data` points at `len` readable bytes, or `len` is 0, or `data` is null.
unsafe fn bytes<'a>(data: *const u8, len: usize) -> &'a [u8] {
    if len == 0 || data.is_null() {
        &[]
    } else {
        // SAFETY: per the contract.
        unsafe { std::slice::from_raw_parts(data, len) }
    }
}

/// Copies the last error's message (UTF-8, no terminating zero) into `buf` (at most `cap`
/// bytes) and returns its full length.
///
/// # Safety
/// `d` is a live decoder; `buf` points at `cap` writable bytes (or `cap` is 0).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_error(d: *mut FskDecoder, buf: *mut u8, cap: usize) -> usize {
    let Some(d) = decoder(d) else { return 0 };
    let m = d.message.as_bytes();
    if !buf.is_null() {
        // SAFETY: the caller guarantees cap writable bytes at buf.
        unsafe { std::ptr::copy_nonoverlapping(m.as_ptr(), buf, m.len().min(cap)) };
    }
    m.len()
}

/// Allocates `len` bytes for a host to write into (wasm: JavaScript copies file bytes here);
/// null when `len` is 0 or too large.
#[unsafe(no_mangle)]
pub extern "C" fn fsk_alloc(len: usize) -> *mut u8 {
    match std::alloc::Layout::array::<u8>(len) {
        Ok(layout) if len > 0 => {
            // SAFETY: the layout has a non-zero size.
            unsafe { std::alloc::alloc(layout) }
        }
        _ => std::ptr::null_mut(),
    }
}

/// Frees what [`fsk_alloc`] gave.
///
/// # Safety
/// `ptr` came from `fsk_alloc(len)` with this `len`, and is not used afterwards.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn fsk_free(ptr: *mut u8, len: usize) {
    if let (false, Ok(layout)) = (ptr.is_null(), std::alloc::Layout::array::<u8>(len))
        && len > 0
    {
        // SAFETY: per the contract, ptr was allocated by fsk_alloc with this layout.
        unsafe { std::alloc::dealloc(ptr, layout) };
    }
}
