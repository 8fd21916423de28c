// Decode throughput of the player's .wasm build in Node (one thread), through its C ABI.
// For each file: push it whole (header, rig and every group in), then time next_frame over
// all frames ("frames of an open file"), and separately the whole decode from the first
// byte. Medians of `rounds`. Prints one JSON line per file.
//
//   node bench.mjs flatskin_capi.wasm ROUNDS FILE.fsk...
import fs from 'node:fs';

const [wasmPath, rounds, ...files] = process.argv.slice(2);
const { instance } = await WebAssembly.instantiate(fs.readFileSync(wasmPath), {});
const x = instance.exports;
const median = (v) => v.sort((a, b) => a - b)[v.length >> 1];

function decode(file, timeFrames) {
  const d = x.fsk_decoder_new(0n);
  const t0 = process.hrtime.bigint();
  const ptr = x.fsk_alloc(file.length);
  new Uint8Array(x.memory.buffer, ptr, file.length).set(file);
  if (x.fsk_push(d, ptr, file.length) < 0n) throw new Error('push failed');
  x.fsk_free(ptr, file.length);
  const head = x.fsk_alloc(32);
  x.fsk_header(d, head);
  const [n, p] = new Uint32Array(x.memory.buffer, head, 2);
  const out = x.fsk_alloc(12 * n);
  const t1 = process.hrtime.bigint();
  let frames = 0;
  for (;;) {
    const r = x.fsk_next_frame(d, out, 3 * n);
    if (r < 0n) break;
    frames++;
  }
  const t2 = process.hrtime.bigint();
  if (frames !== p) throw new Error(`decoded ${frames} of ${p} frames`);
  x.fsk_free(out, 12 * n);
  x.fsk_free(head, 32);
  x.fsk_decoder_free(d);
  return { n, p, seconds: Number(timeFrames ? t2 - t1 : t2 - t0) / 1e9 };
}

for (const path of files) {
  const file = fs.readFileSync(path);
  decode(file, true); // warm up
  const framesOnly = [], whole = [];
  let n = 0, p = 0;
  for (let k = 0; k < Number(rounds); k++) {
    const a = decode(file, true);
    framesOnly.push(a.seconds);
    whole.push(decode(file, false).seconds);
    n = a.n; p = a.p;
  }
  console.log(JSON.stringify({
    file: path, vertices: n, frames: p,
    frames_of_open_file_mvfs: n * p / median(framesOnly) / 1e6,
    open_and_all_frames_mvfs: n * p / median(whole) / 1e6,
  }));
}
