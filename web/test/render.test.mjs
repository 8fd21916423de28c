// What three.js shows of the whole asset: the Khronos Fox (corpus/fox-skinned/Fox.glb) encoded
// and exported by the native CLI with no options, drawn by three.js's own GLTFLoader in headless
// Chromium at the same animation, time and camera as the original, for each of its three
// animations, at key times (between keys each file interpolates its own joints: the export's
// are the rig's handles, not the fox's bones). The pictures must agree pixel for pixel within
// the stated tolerance, and the export must be textured as the original is.
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { after, before, test } from 'node:test';

import { launch } from './browser.mjs';
import { flatskinBinary, repo, web } from './fixtures.mjs';
import { serve } from './server.mjs';

/** A pixel differs when one of its channels is off by more than this (of 255). */
const CHANNEL = 24;
/** At most this fraction of the fox's pixels may differ (measured: 0.04 to 0.15 %). */
const TOLERANCE = 0.01;

/** A side view of the fox, the same for both files. */
const VIEW = { eye: [230, 90, 40], target: [0, 38, -8], near: 1, far: 2000 };

let server, browser, dir;
const results = path.join(web, 'test-results');

before(async () => {
  dir = fs.mkdtempSync(path.join(os.tmpdir(), 'flatskin-render-'));
  const bin = flatskinBinary();
  const original = path.join(repo, 'corpus', 'fox-skinned', 'Fox.glb');
  fs.copyFileSync(original, path.join(dir, 'original.glb'));
  const fsk = path.join(dir, 'fox.fsk');
  execFileSync(bin, ['encode', original, '-o', fsk, '-q'], { stdio: ['ignore', 'ignore', 'pipe'] });
  execFileSync(bin, ['export', fsk, '-o', path.join(dir, 'exported.glb')], { stdio: ['ignore', 'ignore', 'pipe'] });
  server = await serve({ root: web, files: dir });
  browser = await launch();
  fs.mkdirSync(results, { recursive: true });
});

after(async () => {
  await browser?.close();
  await server?.close();
  if (dir) fs.rmSync(dir, { recursive: true, force: true });
});

async function page() {
  const p = await browser.newPage({ viewport: { width: 480, height: 360 } });
  const messages = [];
  p.on('console', (m) => messages.push(m.text()));
  p.on('pageerror', (e) => messages.push(String(e)));
  await p.goto(`${server.url}/test/render.html`);
  await p.waitForFunction(() => window.ready, null, { timeout: 30000 }).catch(() => {
    throw new Error(`render page: ${messages.join('\n')}`);
  });
  return p;
}

/** Pixels of `a` and `b` that differ, and pixels that are not background in `a`. */
function compare(a, b) {
  const background = [a[0], a[1], a[2]];
  let differ = 0, object = 0;
  for (let k = 0; k < a.length; k += 4) {
    let d = 0, bg = 0;
    for (let c = 0; c < 3; c++) {
      d = Math.max(d, Math.abs(a[k + c] - b[k + c]));
      bg = Math.max(bg, Math.abs(a[k + c] - background[c]));
    }
    if (d > CHANNEL) differ++;
    if (bg > CHANNEL) object++;
  }
  return { differ, object };
}

for (const animation of ['Survey', 'Walk', 'Run']) {
  test(`${animation}: three.js draws the exported fox as it draws the original`, async () => {
    const p = await page();
    const draw = (file, t) => p.evaluate(async ([f, a, t, v]) => window.render(`/files/${f}`, a, t, v), [file, animation, t, VIEW]);
    const { keys } = await draw('original.glb', 0);
    // At the original's keys a quarter, half and three quarters in: what both files store.
    for (const share of [0.25, 0.5, 0.75]) {
      const t = keys[Math.round(share * (keys.length - 1))];
      const [want, got] = [await draw('original.glb', t), await draw('exported.glb', t)];
      for (const [name, r] of [['original', want], ['exported', got]]) {
        fs.writeFileSync(path.join(results, `fox-${animation}-${share}-${name}.png`), Buffer.from(r.png.split(',')[1], 'base64'));
      }
      assert.ok(got.materials.every((m) => m.map), `the export is textured: ${JSON.stringify(got.materials)}`);
      const { differ, object } = compare(want.pixels, got.pixels);
      assert.ok(object > 0.02 * want.pixels.length / 4, `${animation} at ${t.toFixed(3)} s: the fox is in view (${object} pixels)`);
      console.log(`${animation} at ${t.toFixed(3)} s: ${differ} of ${object} fox pixels differ (${(100 * differ / object).toFixed(2)} %)`);
      assert.ok(differ <= TOLERANCE * object, `${animation} at ${t.toFixed(3)} s: ${differ} of ${object} pixels differ`);
    }
    await p.close();
  });
}
