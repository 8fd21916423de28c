// The player's wasm build (flatskin-capi compiled to wasm32: pkg/flatskin.wasm) as a
// JavaScript class, written by hand over its C ABI (capi/include/flatskin.h): no generated glue.
// JavaScript copies bytes into the module's memory (fsk_alloc), calls fsk_* and copies results
// out; a negative return is NEED_DATA (-1), END (-2), ERROR (-3, thrown as an Error carrying
// the decoder's message) or NO_INDEX (-4).

let x = null;
let loading = null;

const ERROR = -3;
const NO_INDEX = -4;

/**
 * Loads the module once: from `source` (a URL or string, a Response, bytes, or a compiled
 * WebAssembly.Module), else from pkg/flatskin.wasm next to this package's sources.
 */
export function init(source) {
  loading ??= (async () => {
    const from = source ?? new URL('../pkg/flatskin.wasm', import.meta.url);
    let instance;
    if (from instanceof WebAssembly.Module) {
      instance = await WebAssembly.instantiate(from, {});
    } else if (from instanceof ArrayBuffer || ArrayBuffer.isView(from)) {
      ({ instance } = await WebAssembly.instantiate(from, {}));
    } else {
      const response = from instanceof Response ? from : await fetch(from);
      if (!response.ok) throw new Error(`${response.url}: HTTP ${response.status} ${response.statusText}`);
      ({ instance } = await WebAssembly.instantiate(await response.arrayBuffer(), {}));
    }
    x = instance.exports;
  })();
  return loading;
}

function exports() {
  if (!x) throw new Error('the flatskin wasm module is not loaded: await init() first');
  return x;
}

/** Memory views are made afresh after every call: the module's memory may have grown. */
const f32 = (ptr, len) => new Float32Array(x.memory.buffer, ptr, len);
const u32 = (ptr, len) => new Uint32Array(x.memory.buffer, ptr, len);

/** A buffer in the module's memory, kept and grown for repeated calls. */
class Scratch {
  constructor() { this.ptr = 0; this.bytes = 0; }
  get(bytes) {
    if (bytes > this.bytes) {
      this.release();
      this.ptr = x.fsk_alloc(Math.max(bytes, 8));
      if (!this.ptr) throw new Error(`the wasm module could not allocate ${bytes} bytes`);
      this.bytes = Math.max(bytes, 8);
    }
    return this.ptr;
  }
  release() {
    if (this.ptr) x.fsk_free(this.ptr, this.bytes);
    this.ptr = 0;
    this.bytes = 0;
  }
}

/** Reads a `usize` the module wrote at `ptr`. */
const usize = (ptr) => u32(ptr, 1)[0];

/** A streaming .fsk decoder (the C ABI's FskDecoder). */
export class FskDecoder {
  /** `maxBytes` bounds what a file may make the decoder allocate (0: 1 GiB). */
  constructor(maxBytes = 0) {
    this.d = exports().fsk_decoder_new(BigInt(Math.max(0, Math.floor(maxBytes))));
    this.input = new Scratch();
    this.output = new Scratch();
    this.small = new Scratch();
    this.head = null;
  }

  /** Frees the decoder's memory in the module; the object is unusable afterwards. */
  free() {
    if (!this.d) return;
    for (const s of [this.input, this.output, this.small]) s.release();
    x.fsk_decoder_free(this.d);
    this.d = 0;
  }

  /** The decoder's last error as an Error. */
  error() {
    const cap = 4096;
    const buf = this.small.get(cap);
    const len = x.fsk_error(this.d, buf, cap);
    return new Error(new TextDecoder().decode(new Uint8Array(x.memory.buffer, buf, Math.min(len, cap))));
  }

  /** Returns `r` (a BigInt) as a Number, throwing the decoder's error for ERROR. */
  check(r) {
    const v = Number(r);
    if (v === ERROR) throw this.error();
    return v;
  }

  /** Feeds the next bytes of the file (any size). Throws on a broken stream; frames before the break can still be taken out. */
  push(bytes) {
    if (!bytes.length) return;
    const ptr = this.input.get(bytes.length);
    new Uint8Array(x.memory.buffer, ptr, bytes.length).set(bytes);
    this.check(x.fsk_push(this.d, ptr, bytes.length));
  }

  /** The input has ended; throws when the stream stopped before its end. */
  finish() { this.check(x.fsk_finish(this.d)); }

  /** The header's 8 numbers (N, P, h, frames per group, T, codings), or null before it. */
  header() {
    if (this.head) return this.head;
    const ptr = this.small.get(32);
    if (this.check(x.fsk_header(this.d, ptr)) !== 0) return null;
    this.head = Array.from(u32(ptr, 8));
    return this.head;
  }

  /** True once the header is in. */
  get hasHeader() { return this.header() !== null; }
  /** True once the rest pose, weights and triangles are in. */
  get hasRig() { return Number(x.fsk_has_rig(this.d)) === 1; }
  /**
   * True when the file has a position layer (known with the rig): its frames are then the
   * layer's positions (`nextFrame`), and the rig is only what they were predicted from.
   */
  get hasPositionLayer() { return Number(x.fsk_has_position_layer(this.d)) === 1; }

  /** N, P, h, frames per group and T (0 before the header). */
  get vertices() { return this.header()?.[0] ?? 0; }
  get frames() { return this.header()?.[1] ?? 0; }
  get handles() { return this.header()?.[2] ?? 0; }
  get framesPerGroup() { return this.header()?.[3] ?? 0; }
  get triangleCount() { return this.header()?.[4] ?? 0; }

  /** Frames per second (0 or less: unknown). */
  get fps() {
    const ptr = this.small.get(12);
    return this.check(x.fsk_timing(this.d, ptr)) === 0 ? f32(ptr, 3)[2] : 0;
  }

  /** K: weight slots per vertex as stored (h for dense weights; 0 before the rig). */
  get influences() {
    const k = this.check(x.fsk_influences(this.d));
    if (k < 0) return 0;
    return k === 0 ? this.handles : k;
  }

  /** The file's description (`fsk_describe`): codings, tracks, meshes, attributes, materials, images; null before the rig. */
  describe() {
    const len = this.check(x.fsk_describe(this.d, 0, 0));
    if (len < 0) return null;
    const buf = this.small.get(len);
    x.fsk_describe(this.d, buf, len);
    return JSON.parse(new TextDecoder().decode(new Uint8Array(x.memory.buffer, buf, len)));
  }

  /** Rest positions, 3N floats (empty before the rig). */
  rest() {
    const ptr = x.fsk_rest(this.d);
    return ptr ? f32(ptr, 3 * this.vertices).slice() : new Float32Array(0);
  }

  /** Triangles, 3T indices (empty without topology). */
  triangles() {
    const ptr = x.fsk_triangles(this.d);
    return ptr ? u32(ptr, 3 * this.triangleCount).slice() : new Uint32Array(0);
  }

  /** Weight slots, K per vertex (N x K handle indices); for dense weights 0..h for every vertex. */
  slotHandles() {
    const n = this.vertices, k = this.influences;
    const sparse = x.fsk_weight_handles(this.d);
    if (sparse) return u32(sparse, n * k).slice();
    if (!x.fsk_weights_dense(this.d)) return new Uint32Array(0);
    return Uint32Array.from({ length: n * k }, (_, s) => s % k);
  }

  /** Weight slots' values, N x K. */
  slotWeights() {
    const n = this.vertices, k = this.influences;
    const ptr = x.fsk_weight_values(this.d) || x.fsk_weights_dense(this.d);
    return ptr ? f32(ptr, n * k).slice() : new Float32Array(0);
  }

  /** An array the decoder owns, by its C getter (`get(d, ..., lenPtr)`), copied out. */
  owned(View, get, ...args) {
    const lenPtr = this.small.get(4);
    const ptr = get(this.d, ...args, lenPtr);
    return ptr ? new View(x.memory.buffer, ptr, usize(lenPtr)).slice() : new View(0);
  }

  /** Attribute `i`'s distinct values (`components` floats each). */
  attributeValues(i) { return this.owned(Float32Array, x.fsk_attribute_values, i); }
  /** Attribute `i`'s value index at every corner (3 per triangle). */
  attributeCorners(i) { return this.owned(Uint32Array, x.fsk_attribute_corners, i); }
  /** Each triangle's material (65535: none; empty without meshes). */
  faceMaterials() { return this.owned(Uint16Array, x.fsk_face_materials); }
  /** Image `i`'s bytes (empty for an external image). */
  imageBytes(i) { return this.owned(Uint8Array, x.fsk_image_bytes, i); }

  /** The offset right after the rig's chunks (-1 before the rig is in). */
  get rigEnd() {
    const r = this.check(x.fsk_rig_end(this.d));
    return r < 0 ? -1 : r;
  }

  /** One frame's output by `call` (fsk_next_frame or fsk_next_matrices) into `out`. */
  next(call, out) {
    const ptr = this.output.get(4 * out.length);
    const p = this.check(call(this.d, ptr, out.length));
    if (p >= 0) out.set(f32(ptr, out.length));
    return p;
  }

  /**
   * The next frame's h matrices (12h floats, row-major 3x4 each) into `out`: returns the
   * frame's index, -1 when its group has not arrived, -2 after the last frame; throws on errors.
   */
  nextMatrices(out) { return this.next(x.fsk_next_matrices, out); }

  /** Skins the next frame into `out` (3N floats; a position layer's positions): returns as `nextMatrices`. */
  nextFrame(out) { return this.next(x.fsk_next_frame, out); }

  /** Skins h matrices (12h floats) with the rig into `out` (3N floats). */
  skin(matrices, out) {
    const m = this.input.get(4 * matrices.length);
    f32(m, matrices.length).set(matrices);
    const o = this.output.get(4 * out.length);
    this.check(x.fsk_skin(this.d, m, matrices.length, o, out.length));
    out.set(f32(o, out.length));
  }

  /**
   * The bytes pushed from now on start at the group at `offset` whose first frame is
   * `firstFrame` (a byte range fetched with the index); `frame` is handed out next.
   */
  seekToGroup(firstFrame, offset, frame) {
    this.check(x.fsk_seek_to_group(this.d, firstFrame, BigInt(offset), frame));
  }

  /** The offset of the `INDX` chunk from a file's last 20 bytes (its `FEND`), or -1 without an index. */
  parseTail(tail, fileLen) {
    const ptr = this.input.get(tail.length);
    new Uint8Array(x.memory.buffer, ptr, tail.length).set(tail);
    const r = this.check(x.fsk_parse_tail(this.d, ptr, tail.length, BigInt(fileLen)));
    return r === NO_INDEX ? -1 : r;
  }

  /** The entries of an `INDX` chunk (its bytes, read at `offset`): `{ first, offset }` per group. */
  parseIndex(bytes, offset) {
    const ptr = this.input.get(bytes.length);
    new Uint8Array(x.memory.buffer, ptr, bytes.length).set(bytes);
    const groups = this.check(x.fsk_parse_index(this.d, ptr, bytes.length, BigInt(offset), 0, 0));
    const out = this.output.get(16 * groups);
    x.fsk_parse_index(this.d, ptr, bytes.length, BigInt(offset), out, 2 * groups);
    const pairs = new BigUint64Array(x.memory.buffer, out, 2 * groups);
    const entries = [];
    for (let k = 0; k < groups; k++) entries.push({ first: Number(pairs[2 * k]), offset: Number(pairs[2 * k + 1]) });
    return entries;
  }
}

/** `parseTail` and `parseIndex` without a decoder of one's own. */
function once(f) {
  const d = new FskDecoder(0);
  try {
    return f(d);
  } finally {
    d.free();
  }
}

/** The offset of the `INDX` chunk from a file's last 20 bytes, or -1 without an index. */
export const parseTail = (tail, fileLen) => once((d) => d.parseTail(tail, fileLen));
/** The entries of an `INDX` chunk read at `offset`: `{ first, offset }` per group. */
export const parseIndex = (bytes, offset) => once((d) => d.parseIndex(bytes, offset));
