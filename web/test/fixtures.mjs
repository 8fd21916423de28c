// The files the browser tests play, encoded from the repository's corpus by the native
// flatskin CLI (built when missing), and the native decode of each as the reference.
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

export const web = path.dirname(path.dirname(fileURLToPath(import.meta.url)));
export const repo = path.dirname(web);

export function flatskinBinary() {
  const bin = path.join(repo, 'target', 'release', 'flatskin');
  if (!fs.existsSync(bin)) {
    execFileSync('cargo', ['build', '--release', '--bin', 'flatskin'], { cwd: repo, stdio: 'inherit' });
  }
  return bin;
}

/** Reads a PC2: { vertices, frames, positions: Float32Array (P x N x 3) }. */
export function readPc2(file) {
  const b = fs.readFileSync(file);
  const vertices = b.readInt32LE(16);
  const frames = b.readInt32LE(28);
  const positions = new Float32Array(b.buffer.slice(b.byteOffset + 32, b.byteOffset + b.length));
  return { vertices, frames, positions };
}

/** Builds the fixtures in a fresh folder: name -> { file, reference?, what }. */
export function fixtures() {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'flatskin-web-'));
  const bin = flatskinBinary();
  const corpus = (c) => path.join(repo, 'corpus', c);
  const run = (args) => execFileSync(bin, args, { stdio: ['ignore', 'ignore', 'pipe'] });
  const out = {};
  const make = (name, clip, args, what) => {
    const file = path.join(dir, `${name}.fsk`);
    run(['encode', corpus(clip), '-o', file, '-q', ...args]);
    const pc2 = path.join(dir, `${name}.pc2`);
    run(['decode', file, '-o', pc2]);
    out[name] = { file, reference: readPc2(pc2), what };
  };
  make('cloth', 'cloth-drape', ['-H', '16', '--group', '4'], 'quantised, dense (K = h = 16: slot textures)');
  make('fox4', 'fox-skinned', ['-H', '12', '--influences', '4', '--group', '8'], 'quantised, K = 4 (vertex attributes)');
  make('foxf32', 'fox-skinned', ['-H', '8', '--lossless', '--group', '16'], 'lossless float32, dense');
  make('clothpos', 'cloth-drape', ['--max-error', '0.05', '--group', '8'], 'a position layer alone');
  // The whole asset: the Fox's glTF encoded with no options (tracks, UVs, material, texture).
  make('foxasset', path.join('fox-skinned', 'Fox.glb'), [], 'the whole Fox: 3 tracks, a UV set, a textured material');
  // The Fox through USD: its Walk to .usdc, encoded again, so its UVs are kept V up ('uv_up').
  const usdc = path.join(dir, 'foxusd.usdc');
  run(['decode', out.foxasset.file, '-o', usdc, '--track', 'Walk', '-q']);
  const foxusd = path.join(dir, 'foxusd.fsk');
  run(['encode', usdc, '-o', foxusd, '-q']);
  out.foxusd = { file: foxusd, what: 'the Fox through .usdc: its UVs V up (uv_up)' };
  // A Z-up file: Blender's USD of a blob and a box (tests/data/blender), which says so (1.5).
  const blobz = path.join(dir, 'blobz.fsk');
  run(['encode', path.join(repo, 'tests', 'data', 'blender', 'blender.usdc'), '-o', blobz, '-q']);
  out.blobz = { file: blobz, what: "Blender's Z-up USD: the file says Z up" };
  const cloth = fs.readFileSync(out.cloth.file);
  const cut = path.join(dir, 'cut.fsk');
  fs.writeFileSync(cut, cloth.subarray(0, Math.floor(cloth.length * 0.6)));
  out.cut = { file: cut, what: 'the cloth file cut at 60%' };
  const corrupt = Buffer.from(cloth);
  corrupt[Math.floor(corrupt.length * 0.7)] ^= 0x55;
  const bad = path.join(dir, 'corrupt.fsk');
  fs.writeFileSync(bad, corrupt);
  out.corrupt = { file: bad, what: 'the cloth file with a byte flipped at 70%' };
  return { dir, files: out };
}

/** The bounding-box diagonal of frame 0. */
export function diagonal(ref) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < ref.vertices; i++) {
    for (let a = 0; a < 3; a++) {
      const x = ref.positions[3 * i + a];
      lo[a] = Math.min(lo[a], x);
      hi[a] = Math.max(hi[a], x);
    }
  }
  return Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]);
}
