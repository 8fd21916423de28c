// flatskin web player: stream a .fsk into the browser with the wasm build of flatskin-player.
//
//   import { open } from 'flatskin-player';
//   const player = await open('clip.fsk', { onProgress: (loaded, total) => {} });
//   await player.ready;                 // the rig is in: rest pose, weights, triangles
//   const m = await player.seek(10);    // frame 10: its handle matrices (12 h floats), or
//                                       // its positions (3N floats) when player.hasPositionLayer
//
// Frames become available group by group while the rest of the file is still downloading.
// seek(p) of a frame that has not arrived fetches its group alone with an HTTP Range request
// (found through the file's trailing index) when the server supports ranges, and otherwise
// waits for the stream. Every failure rejects with the decoder's message; nothing hangs.

import { FskDecoder, init as initWasm, parseIndex, parseTail } from './wasm.js';

export { FskDecoder } from './wasm.js';

/**
 * Loads the wasm module once: from `wasm` (a URL, a Response, bytes or a compiled module),
 * else from pkg/flatskin.wasm.
 */
export function init(wasm) {
  return initWasm(wasm);
}

/**
 * Opens a .fsk from a URL (string or URL) or a ReadableStream of bytes. Resolves at once with
 * the Player; `player.ready` resolves when the rig is in (or rejects with the decoder's error).
 * Options: `onProgress(loadedBytes, totalBytes, framesAvailable)`, `maxBytes` (what the file
 * may make the decoder allocate), `totalBytes` (for a stream), `wasmUrl`.
 */
export async function open(source, options = {}) {
  await init(options.wasmUrl);
  const player = new Player(options);
  if (typeof source === 'string' || source instanceof URL) {
    player._start(player._openUrl(String(source)));
  } else {
    player.total = options.totalBytes ?? 0;
    player._start(player._pump(source));
  }
  return player;
}

/** A track's description with its `seconds(k)`: the time of its frame k. */
function track(t) {
  return { ...t, seconds: (k) => (t.times ? t.times[k] : t.start + k / t.fps) };
}

/** The asset of a decoder whose rig is in. */
function readAsset(d, a) {
  return {
    tracks: a.tracks.map(track),
    meshes: a.meshes,
    attributes: a.attributes.map((x, i) => ({ ...x, values: d.attributeValues(i), corners: d.attributeCorners(i) })),
    faceMaterials: d.faceMaterials(),
    materials: a.materials,
    images: a.images.map((x, i) => ({ ...x, bytes: x.uri ? null : d.imageBytes(i) })),
  };
}

/**
 * A .fsk being streamed: the rig, and each frame as it arrives: its handle matrices, or, in a
 * file with a position layer (`hasPositionLayer`), its decoded positions.
 */
export class Player {
  constructor({ maxBytes = 0, onProgress = null } = {}) {
    this.decoder = new FskDecoder(maxBytes);
    this.onProgress = onProgress;
    this.url = null;
    /** Bytes received so far, and the file's size when known (0: unknown). */
    this.loaded = 0;
    this.total = 0;
    /**
     * Each decoded frame by index: its h matrices (Float32Array of 12 h), or its positions
     * (Float32Array of 3 N) when the file has a position layer.
     */
    this.decoded = [];
    /** True when the file has a position layer (known with the rig). */
    this.hasPositionLayer = false;
    /** The axis up in the frames' coordinates: 'Z' when the file says so (format 1.5), else 'Y' (known with the rig). */
    this.up = 'Y';
    /** The decoder's error message, once the stream broke (frames before it stay). */
    this.error = null;
    /** True once the whole stream has been decoded. */
    this.done = false;
    this._waiters = new Map();
    this._prefix = [];
    this._rig = null;
    this._index = undefined;
    this.ready = new Promise((resolve, reject) => {
      this._readyResolve = resolve;
      this._readyReject = reject;
    });
    this.ready.catch(() => {});
  }

  _start(pumping) {
    pumping.catch((e) => this._fail(e));
  }

  /** N, P, h, K (weight slots per vertex as stored), frames per second (0: unknown). */
  get vertices() { return this.decoder.vertices; }
  get frames() { return this.decoder.frames; }
  get handles() { return this.decoder.handles; }
  get influences() { return this.decoder.influences; }
  get fps() { return this.decoder.fps; }
  /** Whole-file bits per vertex per frame (once the size is known). */
  get bpfv() { return this.total ? (8 * this.total) / (this.vertices * this.frames) : NaN; }

  /** The rig in the file's layout: rest (3N), triangles (3T), K slots per vertex. */
  get rig() { return this._rig; }

  /**
   * The file's tracks (format 1.4), in frame order: `{ name, first, frames, fps, start,
   * times, seconds(k) }` (frames `first .. first + frames - 1` of the file; `times` when the
   * keys are uneven, else `fps` and `start`). One track for the whole file when it has none.
   */
  get tracks() {
    const t = this._asset?.tracks ?? [];
    return t.length ? t : [track({ name: '', first: 0, frames: this.frames, fps: this.fps > 0 ? this.fps : 24, start: 0, times: null })];
  }

  /**
   * What the file carries besides the rig (format 1.4; empty lists for older files): `meshes`
   * (names), `attributes` (`{ name, kind: 'uv' | 'uv_up' | 'color' | 'normal', components,
   * values, corners }`: 'uv' V down as glTF, 'uv_up' V up as USD and Alembic (1.5); face-varying: corner `3 t + c` of triangle `t` has value `corners[3 t + c]`),
   * `faceMaterials` (per triangle, 65535: none), `materials` (the glTF 2.0 materials document:
   * `materials`, `textures`, `samplers`, `images`, or null) and `images` (`{ name, mime, uri,
   * bytes }`).
   */
  get asset() { return this._asset; }

  async _openUrl(url) {
    this.url = url;
    const response = await fetch(url);
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status} ${response.statusText}`);
    this.total = Number(response.headers.get('content-length') ?? 0);
    await this._pump(response.body);
  }

  async _pump(stream) {
    const reader = stream.getReader();
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      this._push(value);
      if (this.error) {
        reader.cancel().catch(() => {});
        return;
      }
    }
    if (!this.total) this.total = this.loaded;
    try {
      this.decoder.finish();
    } catch (e) {
      this._drain();
      this._fail(e);
      return;
    }
    this._drain();
    this.done = true;
    this._settle();
  }

  _push(bytes) {
    this.loaded += bytes.length;
    if (!this._rig) this._prefix.push(bytes.slice());
    let failure = null;
    try {
      this.decoder.push(bytes);
    } catch (e) {
      failure = e;
    }
    if (!this._rig && this.decoder.hasRig) this._rigArrived();
    this._drain();
    if (failure) this._fail(failure);
    this.onProgress?.(this.loaded, this.total, this.decoded.length);
  }

  _rigArrived() {
    const d = this.decoder;
    // The bytes a second decoder needs before a group fetched on its own.
    const end = d.rigEnd;
    const prefix = new Uint8Array(end);
    let at = 0;
    for (const piece of this._prefix) {
      const take = Math.min(piece.length, end - at);
      prefix.set(piece.subarray(0, take), at);
      at += take;
      if (at >= end) break;
    }
    this._prefix = prefix;
    this.hasPositionLayer = d.hasPositionLayer;
    const description = d.describe();
    this.up = description.up ?? 'Y';
    this._rig = {
      rest: d.rest(),
      triangles: d.triangles(),
      influences: d.influences,
      slotHandles: d.slotHandles(),
      slotWeights: d.slotWeights(),
      weightCoding: description.codings.weights,
    };
    this._asset = readAsset(d, description);
    this._readyResolve(this);
  }

  /** Takes every frame the decoder has into `decoded`. */
  _drain(decoder = this.decoder) {
    if (!decoder.hasRig) return;
    const layer = decoder.hasPositionLayer;
    const out = new Float32Array(layer ? 3 * this.vertices : 12 * this.handles);
    for (;;) {
      let p;
      try {
        p = layer ? decoder.nextFrame(out) : decoder.nextMatrices(out);
      } catch (e) {
        if (decoder === this.decoder) this._fail(e);
        else throw e;
        return;
      }
      if (p < 0) return;
      if (!this.decoded[p]) {
        this.decoded[p] = out.slice();
        for (const w of this._waiters.get(p) ?? []) w.resolve(this.decoded[p]);
        this._waiters.delete(p);
      }
    }
  }

  _fail(e) {
    if (this.error) return;
    this.error = e?.message ?? String(e);
    const err = new Error(this.error);
    this._readyReject(err);
    for (const [, list] of this._waiters) for (const w of list) w.reject(err);
    this._waiters.clear();
  }

  /** After the stream ended: frames still awaited will never come. */
  _settle() {
    for (const [p, list] of this._waiters) {
      for (const w of list) w.reject(new Error(`frame ${p} is not in the file (${this.frames} frames)`));
    }
    this._waiters.clear();
  }

  /** A promise of frame p (as in `decoded`) once its group has arrived. */
  frameReady(p) {
    if (this.decoded[p]) return Promise.resolve(this.decoded[p]);
    if (this.error) return Promise.reject(new Error(this.error));
    if (this.done || (this.frames && (p < 0 || p >= this.frames))) {
      return Promise.reject(new Error(`frame ${p} is not in the file (${this.frames} frames)`));
    }
    return new Promise((resolve, reject) => {
      if (!this._waiters.has(p)) this._waiters.set(p, []);
      this._waiters.get(p).push({ resolve, reject });
    });
  }

  /**
   * Frame p (its matrices, or its positions with a layer): at once when its group is in;
   * else, when the file came from a URL whose server takes Range requests, by fetching its
   * group alone through the trailing index; else once the stream brings it.
   */
  async seek(p) {
    await this.ready;
    if (!Number.isInteger(p) || p < 0 || p >= this.frames) {
      throw new Error(`frame ${p} is not in the file (${this.frames} frames)`);
    }
    if (this.decoded[p]) return this.decoded[p];
    if (this.url && !this.done && !this.error) {
      const entry = await this._groupOf(p).catch(() => null);
      if (entry) {
        await this._fetchGroup(entry);
        if (this.decoded[p]) return this.decoded[p];
      }
    }
    return this.frameReady(p);
  }

  /** The group holding frame p from the trailing index (fetched once), or null. */
  async _groupOf(p) {
    if (this._index === undefined) this._index = await this._fetchIndex().catch(() => null);
    if (!this._index) return null;
    const { entries, indexOffset } = this._index;
    for (let k = entries.length - 1; k >= 0; k--) {
      if (entries[k].first <= p) {
        const end = k + 1 < entries.length ? entries[k + 1].offset : indexOffset;
        return { ...entries[k], end };
      }
    }
    return null;
  }

  async _range(start, end) {
    const response = await fetch(this.url, { headers: { Range: `bytes=${start}-${end}` } });
    if (response.status !== 206) throw new Error(`${this.url}: no byte ranges (HTTP ${response.status})`);
    return { bytes: new Uint8Array(await response.arrayBuffer()), response };
  }

  async _fetchIndex() {
    const response = await fetch(this.url, { headers: { Range: 'bytes=-20' } });
    if (response.status !== 206) return null;
    const size = Number((response.headers.get('content-range') ?? '').split('/')[1]);
    if (!size) return null;
    const tail = new Uint8Array(await response.arrayBuffer());
    const indexOffset = parseTail(tail, size);
    if (indexOffset < 0) return null;
    const { bytes } = await this._range(indexOffset, size - 21);
    return { entries: parseIndex(bytes, indexOffset), indexOffset };
  }

  /** Decodes one group fetched by range with a decoder of its own (the rig's bytes first). */
  async _fetchGroup(entry) {
    const { bytes } = await this._range(entry.offset, entry.end - 1);
    const side = new FskDecoder(0);
    try {
      side.push(this._prefix);
      side.seekToGroup(entry.first, entry.offset, entry.first);
      side.push(bytes);
      this._drain(side);
    } finally {
      side.free();
    }
  }

  /**
   * Frame p's positions (3N floats): skinned on the CPU from its matrices, or the layer's
   * positions in a file with a position layer. Also skins any 12 h floats given instead of p.
   */
  positions(matricesOrFrame, out = new Float32Array(3 * this.vertices)) {
    const frame = typeof matricesOrFrame === 'number';
    const m = frame ? this.decoded[matricesOrFrame] : matricesOrFrame;
    if (!m) throw new Error(`frame ${matricesOrFrame} has not arrived`);
    if (frame && this.hasPositionLayer) out.set(m);
    else this.decoder.skin(m, out);
    return out;
  }
}
