// npm run bench: wasm decode throughput in Chromium and in Node, next to the native player
// on the same files (horse-gallop, h = 30, quantised dense and K = 4; the clip from
// FLATSKIN_CORPUS or ../shared/corpus, see docs/corpus.md, else the corpus's cloth-drape),
// and the time to the first frame of a throttled download in the demo, with the render rate of
// the (software, SwiftShader) GL: not a target, reported. Then the position layer:
// horse-gallop, samba and elephant-gallop (those present) at --target-erms 0.1, 0.03, 0.01
// and 0 (lossless), each in --position-coding range (format 1.2), segmented-1.6 (1.6) and
// segmented (1.7), in
// Chromium, Node and natively. Prints tables. FLATSKIN_BENCH_LAYER=0 leaves the layer out.
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

import { launch } from '../test/browser.mjs';
import { flatskinBinary, repo, web } from '../test/fixtures.mjs';
import { serve } from '../test/server.mjs';

const research = process.env.FLATSKIN_CORPUS ?? path.join(repo, '..', 'shared', 'corpus');
let clip = path.join(research, 'horse-gallop');
let handles = '30';
if (!fs.existsSync(path.join(clip, 'frames.pc2'))) {
  console.log(`${clip} not found: cloth-drape (h = 16) instead`);
  clip = path.join(repo, 'corpus', 'cloth-drape');
  handles = '16';
}
const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'flatskin-bench-'));
const bin = flatskinBinary();
const files = {
  dense: path.join(dir, 'dense.fsk'),
  k4: path.join(dir, 'k4.fsk'),
};
console.log(`encoding ${path.basename(clip)} (h = ${handles}) ...`);
execFileSync(bin, ['encode', clip, '-H', handles, '--iterations', '3', '-o', files.dense, '-q'], { stdio: 'ignore' });
execFileSync(bin, ['encode', clip, '-H', handles, '--iterations', '3', '--influences', '4', '-o', files.k4, '-q'], { stdio: 'ignore' });

// Native, same files.
const native = execFileSync('cargo', ['run', '--release', '-q', '--example', 'decode_speed', '--', files.dense, files.k4], { cwd: repo, encoding: 'utf8' })
  .trim().split('\n').map((l) => JSON.parse(l));

// Node.
const { init, FskDecoder } = await import('../src/wasm.js');
await init(fs.readFileSync(path.join(web, 'pkg', 'flatskin.wasm')));
const nodeSpeed = (file) => {
  const bytes = fs.readFileSync(file);
  const times = [];
  let n = 0, p = 0;
  for (let r = 0; r < 11; r++) {
    const d = new FskDecoder(0);
    d.push(bytes);
    d.finish();
    n = d.vertices; p = d.frames;
    const out = new Float32Array(3 * n);
    const t0 = process.hrtime.bigint();
    while (d.nextFrame(out) >= 0);
    if (r > 0) times.push(Number(process.hrtime.bigint() - t0) / 1e9);
    d.free();
  }
  times.sort((a, b) => a - b);
  return (n * p) / times[times.length >> 1] / 1e6;
};

// Chromium.
const server = await serve({ root: web, files: dir });
const browser = await launch();
const page = await browser.newPage();
await page.goto(`${server.url}/bench/index.html?file=/files/dense.fsk&file=/files/k4.fsk&rounds=10`);
await page.waitForFunction(() => window.benchResult, null, { timeout: 300000 });
const chromium = await page.evaluate(() => window.benchResult);

// Time to the first frame: the demo on a download throttled to ~2 s for the whole file.
const size = fs.statSync(files.dense).size;
const rate = Math.ceil(size / 2);
const demo = await browser.newPage({ viewport: { width: 640, height: 480 } });
const t0 = Date.now();
await demo.goto(`${server.url}/demo/index.html?src=/files/dense.fsk?throttle=${rate}`);
await demo.waitForFunction(() => window.flatskin && window.flatskin.shown >= 0, null, { timeout: 120000 });
const firstFrame = (Date.now() - t0) / 1000;
const atFirst = await demo.evaluate(() => window.flatskin.loadedAtFirstFrame);
await demo.waitForFunction(() => window.flatskin.player && window.flatskin.player.done, null, { timeout: 120000 });
const whole = (Date.now() - t0) / 1000;
await demo.waitForTimeout(2500);
const renderFps = await demo.evaluate(() => document.getElementById('fps').textContent);
// The position layer, both codings.
const layerRows = [];
if (process.env.FLATSKIN_BENCH_LAYER !== '0') {
  for (const name of ['horse-gallop', 'samba', 'elephant-gallop']) {
    const dir = path.join(research, name);
    if (!fs.existsSync(path.join(dir, 'frames.pc2'))) {
      console.log(`${dir} not found: left out of the layer table`);
      continue;
    }
    for (const erms of ['0.1', '0.03', '0.01', '0']) {
      for (const coding of ['range', 'segmented-1.6', 'segmented']) {
        const file = path.join(os.tmpdir(), `flatskin-layer-${process.pid}-${name}-${erms}-${coding}.fsk`);
        console.log(`encoding ${name} at E_RMS ${erms}, ${coding} ...`);
        execFileSync(bin, ['encode', dir, '--target-erms', erms, '--position-coding', coding, '-o', file, '-q'], { stdio: 'ignore' });
        layerRows.push({ name, erms, coding, file });
      }
    }
  }
  if (layerRows.length) {
    const servedDir = fs.mkdtempSync(path.join(os.tmpdir(), 'flatskin-layer-'));
    layerRows.forEach((r, k) => fs.copyFileSync(r.file, path.join(servedDir, `${k}.fsk`)));
    const layerServer = await serve({ root: web, files: servedDir });
    const query = layerRows.map((_, k) => `file=/files/${k}.fsk`).join('&');
    const layerPage = await browser.newPage();
    await layerPage.goto(`${layerServer.url}/bench/index.html?${query}&rounds=7`);
    await layerPage.waitForFunction(() => window.benchResult, null, { timeout: 1200000 });
    const layerChromium = await layerPage.evaluate(() => window.benchResult);
    await layerServer.close();
    const layerNative = execFileSync('cargo', ['run', '--release', '-q', '--example', 'decode_speed', '--', ...layerRows.map((r) => r.file)], { cwd: repo, encoding: 'utf8' })
      .trim().split('\n').map((l) => JSON.parse(l));
    layerRows.forEach((r, k) => { r.chromium = layerChromium[k].mvfs; r.native = layerNative[k]; });
  }
}

await browser.close();
await server.close();

const rows = [['quantised, dense', files.dense, native[0], 0], ['quantised, K = 4', files.k4, native[1], 1]];
console.log(`\ndecode, frames of an open file, M vertex-frames/s (medians), ${path.basename(clip)} h = ${handles}:`);
console.log('| file | bytes | native 1 thread | native 2 threads | wasm, Node | wasm, Chromium | Chromium / native 1 thread |');
console.log('|---|---:|---:|---:|---:|---:|---:|');
for (const [name, file, nat, k] of rows) {
  const node = nodeSpeed(file);
  const chrome = chromium[k].mvfs;
  console.log(`| ${name} | ${fs.statSync(file).size} | ${nat.native_1_thread_mvfs.toFixed(1)} | ${nat.native_2_threads_mvfs.toFixed(1)} | ${node.toFixed(1)} | ${chrome.toFixed(1)} | ${(chrome / nat.native_1_thread_mvfs).toFixed(2)} |`);
}
console.log(`\nthrottled download (${size} bytes at ${rate} bytes/s): first frame shown after ${firstFrame.toFixed(2)} s with ${atFirst} bytes in; whole file after ${whole.toFixed(2)} s`);
console.log(`render rate in headless Chromium with SwiftShader (software GL): ${renderFps}`);
console.log(`pkg/flatskin.wasm: ${fs.statSync(path.join(web, 'pkg', 'flatskin.wasm')).size} bytes`);

if (layerRows.length) {
  console.log('\ndecode, position layer (flatskin encode --target-erms E --position-coding C), frames of an open file, M vertex-frames/s (medians):');
  console.log('| clip | E_RMS | coding | bytes | bytes / range | native 1 thread | native 2 threads | wasm, Node | wasm, Chromium | Chromium / native 1 thread |');
  console.log('|---|---:|---|---:|---:|---:|---:|---:|---:|---:|');
  let base = 0;
  for (const r of layerRows) {
    const size = fs.statSync(r.file).size;
    if (r.coding === 'range') base = size;
    const node = nodeSpeed(r.file);
    const one = r.native.native_1_thread_mvfs;
    console.log(`| ${r.name} | ${r.erms === '0' ? 'lossless' : r.erms} | ${r.coding} | ${size} | ${(size / base).toFixed(3)} | ${one.toFixed(1)} | ${r.native.native_2_threads_mvfs.toFixed(1)} | ${node.toFixed(1)} | ${r.chromium.toFixed(1)} | ${(r.chromium / one).toFixed(2)} |`);
  }
  for (const r of layerRows) fs.rmSync(r.file, { force: true });
}
