// The web player in real headless Chromium, served from 127.0.0.1 by the test itself:
// the wasm decode against the native decode, the GPU's skinning against both, a screenshot
// of the mesh, streaming (first frame before the file is in), seeking by Range while it
// downloads, and the decoder's errors on the page.
import assert from 'node:assert/strict';
import fs from 'node:fs';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';

import { launch } from './browser.mjs';
import { diagonal, fixtures, web } from './fixtures.mjs';
import { serve } from './server.mjs';

if (!fs.existsSync(path.join(web, 'pkg', 'flatskin.wasm'))) {
  throw new Error('pkg/ is missing: run `npm run build` first');
}

let server, browser, fx;
const results = path.join(web, 'test-results');

before(async () => {
  fx = fixtures();
  server = await serve({ root: web, files: fx.dir });
  browser = await launch();
  fs.mkdirSync(results, { recursive: true });
});

after(async () => {
  await browser?.close();
  await server?.close();
  if (fx) fs.rmSync(fx.dir, { recursive: true, force: true });
});

/** Opens the demo on a file and waits for `flatskin.ready` (or the page's error). */
async function demo(name, query = '') {
  const page = await browser.newPage({ viewport: { width: 640, height: 480 } });
  const messages = [];
  page.on('console', (m) => messages.push(m.text()));
  page.on('pageerror', (e) => messages.push(String(e)));
  await page.goto(`${server.url}/demo/index.html?src=/files/${name}.fsk${query}`);
  await page.waitForFunction(() => window.flatskin && (window.flatskin.vertices || window.flatskin.error), null, { timeout: 60000 });
  const error = await page.evaluate(() => window.flatskin.error);
  assert.equal(error, null, `${name}: ${error}\n${messages.join('\n')}`);
  await page.evaluate(() => window.flatskin.ready);
  return page;
}

const bits = (a) => new Uint32Array(Float32Array.from(a).buffer);

/**
 * The share of the demo canvas's pixels that are `kind`: 'mesh' (not the background),
 * 'orange' (the fox's fur: red above green above blue) or 'dark' (mesh in shadow, or drawn
 * black by NaN normals).
 */
function canvasShare(page, kind) {
  return page.evaluate((kind) => {
    const view = document.getElementById('view');
    const c = document.createElement('canvas');
    c.width = view.width;
    c.height = view.height;
    const g = c.getContext('2d');
    g.drawImage(view, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    const is = kind === 'orange'
      ? (r, gr, b) => r > gr + 40 && gr > b + 10
      : kind === 'dark'
        ? (r, gr, b) => Math.abs(r - 0x1d) + Math.abs(gr - 0x20) + Math.abs(b - 0x26) > 30 && r + gr + b < 200
        : (r, gr, b) => Math.abs(r - 0x1d) + Math.abs(gr - 0x20) + Math.abs(b - 0x26) > 30;
    let count = 0;
    for (let k = 0; k < d.length; k += 4) if (is(d[k], d[k + 1], d[k + 2])) count++;
    return count / (d.length / 4);
  }, kind);
}

for (const name of ['cloth', 'fox4', 'foxf32', 'clothpos', 'foxasset']) {
  describe(`${name}`, () => {
    test('the wasm decode is the native decode, bit for bit, at the first, middle and last frames', async () => {
      const { reference } = fx.files[name];
      const page = await demo(name);
      const n = reference.vertices;
      for (const p of [0, Math.floor(reference.frames / 2), reference.frames - 1]) {
        const got = await page.evaluate(async (p) => {
          await window.flatskin.seek(p);
          return Array.from(window.flatskin.cpuPositions());
        }, p);
        const want = reference.positions.subarray(3 * n * p, 3 * n * (p + 1));
        assert.deepEqual(bits(got), bits(want), `frame ${p}`);
      }
      await page.close();
    });

    test('the GPU skins within 1e-4 of the bounding-box diagonal', { skip: name === 'clothpos' && 'a position layer has no skinning' }, async () => {
      const { reference } = fx.files[name];
      const page = await demo(name);
      const n = reference.vertices;
      const d = diagonal(reference);
      for (const p of [0, Math.floor(reference.frames / 2), reference.frames - 1]) {
        const got = await page.evaluate(async (p) => {
          await window.flatskin.seek(p);
          return Array.from(window.flatskin.gpuPositions());
        }, p);
        const want = reference.positions.subarray(3 * n * p, 3 * n * (p + 1));
        let worst = 0;
        for (let k = 0; k < want.length; k++) worst = Math.max(worst, Math.abs(got[k] - want[k]));
        assert.ok(worst <= 1e-4 * d, `frame ${p}: ${worst} against ${1e-4 * d}`);
      }
      await page.close();
    });
  });
}

// The cloth's rest pose is exactly flat: a rig that left its handles singular there gave every
// vertex a blended matrix of determinant 0, NaN normals, and a solid black sheet (98 % of its
// pixels black); handles completed one by one, normals flipped in patches. Lit as its position
// layer is (normals from the geometry), 0.8 % of either cloth is dark: thin creases. The
// low-poly fox at this frame has faces turned from the light and dark silhouette pixels of its
// own: 4.95 % of it was dark with the rig of 4415bcf, 6.31 % with today's (a face under the
// chest, no black pixel, no blended matrix of det <= 0 at this frame); its bound leaves that
// room. Mirrored handles are counted exactly in tests/fit.rs.
const darkBound = { fox4: 0.1, clothpos: 0.05, cloth: 0.05 };
for (const name of ['fox4', 'clothpos', 'cloth']) {
  test(`${name}: a screenshot shows the mesh, lit (no dark patches of NaN or flipped normals)`, async () => {
    const page = await demo(name);
    const frame = Math.min(40, fx.files[name].reference.frames - 1);
    await page.evaluate((p) => window.flatskin.seek(p), frame);
    await page.screenshot({ path: path.join(results, `${name}.png`) });
    const covered = await canvasShare(page, 'mesh');
    assert.ok(covered > 0.02, `only ${(covered * 100).toFixed(2)} % of the canvas shows the mesh`);
    const dark = await canvasShare(page, 'dark');
    assert.ok(dark < darkBound[name] * covered, `${((100 * dark) / covered).toFixed(2)} % of the mesh is dark`);
    await page.close();
  });
}

test('the whole asset: tracks in the menu and the frame counter, the fox drawn with its texture', async () => {
  const page = await demo('foxasset');
  assert.deepEqual(await page.evaluate(() => window.flatskin.tracks), ['Survey', 'Walk', 'Run']);
  await page.waitForFunction(() => window.flatskin.texturesLoaded, null, { timeout: 30000 });
  // Frame 83 is Walk's first.
  await page.evaluate(() => window.flatskin.seek(83));
  assert.equal(await page.evaluate(() => document.getElementById('frame').textContent), 'frame 1 / 18 of Walk');
  assert.equal(await page.evaluate(() => document.getElementById('track').selectedOptions[0].textContent), 'Walk');
  const options = await page.evaluate(() => [...document.getElementById('track').options].map((o) => o.textContent));
  assert.deepEqual(options, ['Survey', 'Walk', 'Run']);
  await page.screenshot({ path: path.join(results, 'foxasset.png') });
  // The fox's fur is orange: the texture is on (an untextured mesh is grey).
  const orange = await canvasShare(page, 'orange');
  assert.ok(orange > 0.01, `only ${(orange * 100).toFixed(2)} % of the canvas is orange`);
  await page.close();
});

test('UVs kept V up (the Fox through USD) are drawn as the UVs glTF gave', async () => {
  const gltf = await demo('foxasset');
  const want = await gltf.evaluate(() => window.flatskin.uv());
  await gltf.close();
  const page = await demo('foxusd');
  const got = await page.evaluate(() => window.flatskin.uv());
  assert.ok(want.length > 0 && got.length === want.length, `${got.length} UV floats, ${want.length} expected`);
  // glTF's v went to USD as 1 - v and back as 1 - (1 - v): within 2^-25 of v.
  let worst = 0;
  for (let k = 0; k < want.length; k++) worst = Math.max(worst, Math.abs(got[k] - want[k]));
  assert.ok(worst <= 2 ** -24, `UVs differ by up to ${worst}`);
  // (Drawn untextured: flatskin reads USD's material bindings, not its shaders.)
  await page.close();
});

test('a Z-up file is drawn turned to three.js\'s Y up, and framed', async () => {
  const page = await demo('blobz');
  assert.equal(await page.evaluate(() => window.flatskin.up), 'Z');
  await page.evaluate(() => window.flatskin.seek(0));
  await page.screenshot({ path: path.join(results, 'blobz.png') });
  const covered = await canvasShare(page, 'mesh');
  assert.ok(covered > 0.02, `the mesh covers ${(covered * 100).toFixed(2)} % of the canvas`);
  // The file's +Z (Blender's up) is drawn as three.js's +Y.
  const up = await page.evaluate(() => window.flatskin.toWorld([0, 0, 1]));
  assert.deepEqual(up.map((x) => Math.round(x * 1e6) / 1e6 + 0), [0, 1, 0]);
  await page.close();
});

test('the frame counter reads 1..P', async () => {
  const page = await demo('cloth');
  await page.evaluate(() => window.flatskin.seek(0));
  const n = await page.evaluate(() => window.flatskin.frames);
  assert.equal(await page.evaluate(() => document.getElementById('frame').textContent), `frame 1 / ${n}`);
  await page.evaluate((p) => window.flatskin.seek(p), n - 1);
  assert.equal(await page.evaluate(() => document.getElementById('frame').textContent), `frame ${n} / ${n}`);
  await page.close();
});

test('with the server throttled, the first frame is shown before the file has arrived', async () => {
  const size = fs.statSync(fx.files.cloth.file).size;
  // About 4 s for the whole file.
  const page = await demo('cloth', `?throttle=${Math.ceil(size / 4)}`);
  await page.waitForFunction(() => window.flatskin.shown >= 0, null, { timeout: 30000 });
  const { loaded, total } = await page.evaluate(() => ({
    loaded: window.flatskin.loadedAtFirstFrame,
    total: window.flatskin.totalBytes,
  }));
  assert.equal(total, size);
  assert.ok(loaded < size, `the first frame came after ${loaded} of ${size} bytes`);
  await page.close();
});

for (const name of ['cloth', 'clothpos']) {
  test(`${name}: seeking while it downloads fetches the frame group by Range`, async () => {
    const size = fs.statSync(fx.files[name].file).size;
    const page = await demo(name, `?throttle=${Math.ceil(size / 20)}`);
    const last = fx.files[name].reference.frames - 1;
    const shown = await page.evaluate(async (p) => {
      await window.flatskin.seek(p);
      return { shown: window.flatskin.shown, loaded: window.flatskin.player.loaded, done: window.flatskin.player.done };
    }, last);
    assert.equal(shown.shown, last);
    assert.ok(!shown.done && shown.loaded < size, `the stream had ${shown.loaded} of ${size} bytes`);
    assert.ok(server.log.some((e) => e.status === 206 && e.path.endsWith(`/${name}.fsk`)), 'no Range request was made');
    const n = fx.files[name].reference.vertices;
    const got = await page.evaluate(() => Array.from(window.flatskin.cpuPositions()));
    const want = fx.files[name].reference.positions.subarray(3 * n * last, 3 * n * (last + 1));
    assert.deepEqual(bits(got), bits(want));
    await page.close();
  });
}

for (const [name, expected] of [
  ['cut', 'truncated'],
  ['corrupt', 'CRC'],
]) {
  test(`a ${name} file gives the decoder's error on the page`, async () => {
    const page = await browser.newPage();
    await page.goto(`${server.url}/demo/index.html?src=/files/${name}.fsk`);
    await page.waitForFunction(() => window.flatskin && window.flatskin.error, null, { timeout: 30000 });
    const shown = await page.evaluate(() => document.getElementById('error').textContent);
    assert.ok(shown.includes(expected), `${name}: ${shown}`);
    await page.close();
  });
}
