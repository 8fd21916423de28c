// Decodes the conformance vectors with the player's .wasm build through its C ABI (no glue
// code beyond this file), pushing each file in pieces, and prints one JSON line per vector:
// {"name", "frames", "error", "mismatched_frames"}.
//
//   node conformance.mjs flatskin_capi.wasm VECTORS_DIR [PIECE_BYTES]
import fs from 'node:fs';

const [wasmPath, dir, piece = '997'] = process.argv.slice(2);
const { instance } = await WebAssembly.instantiate(fs.readFileSync(wasmPath), {});
const x = instance.exports;
const NEED_DATA = -1n, END = -2n;

function errorMessage(d) {
  const cap = 4096, buf = x.fsk_alloc(cap);
  const len = x.fsk_error(d, buf, cap);
  const text = new TextDecoder().decode(new Uint8Array(x.memory.buffer, buf, Math.min(len, cap)));
  x.fsk_free(buf, cap);
  return text;
}

const manifest = JSON.parse(fs.readFileSync(`${dir}/vectors.json`, 'utf8'));
for (const v of manifest.vectors) {
  const file = fs.readFileSync(`${dir}/${v.name}.fsk`);
  const expected = fs.readFileSync(`${dir}/${v.name}.f32`);
  const d = x.fsk_decoder_new(0n);
  const head = x.fsk_alloc(32);
  let out = 0, outLen = 0, frames = 0, mismatched = 0, error = null;
  const drain = () => {
    if (x.fsk_header(d, head) !== 0n) return;
    const n = new Uint32Array(x.memory.buffer, head, 8)[0];
    if (!out) { outLen = 3 * n; out = x.fsk_alloc(4 * outLen); }
    for (;;) {
      const r = x.fsk_next_frame(d, out, outLen);
      if (r === NEED_DATA || r === END) return;
      if (r < 0n) { error = errorMessage(d); return; }
      const got = new Uint8Array(x.memory.buffer, out, 4 * outLen);
      const want = expected.subarray(frames * 4 * outLen, (frames + 1) * 4 * outLen);
      if (want.length !== got.length || !want.every((b, k) => b === got[k])) mismatched++;
      frames++;
    }
  };
  const step = Number(piece);
  for (let at = 0; at < file.length && error === null; at += step) {
    const chunk = file.subarray(at, at + step);
    const ptr = x.fsk_alloc(chunk.length);
    new Uint8Array(x.memory.buffer, ptr, chunk.length).set(chunk);
    const r = x.fsk_push(d, ptr, chunk.length);
    x.fsk_free(ptr, chunk.length);
    drain();
    if (r < 0n && error === null) error = errorMessage(d);
  }
  if (error === null && x.fsk_finish(d) < 0n) { drain(); if (error === null) error = errorMessage(d); }
  if (error === null) drain();
  console.log(JSON.stringify({ name: v.name, frames, error, mismatched_frames: mismatched }));
  x.fsk_decoder_free(d);
}
