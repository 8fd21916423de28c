// The demo page: plays a .fsk while it streams, from index.html?src=URL, the file picker or a
// file dropped on the page; orbit and zoom with the mouse, a track menu for files with tracks.
// For tests it exposes window.flatskin = { ready, vertices, frames, tracks, seek(p),
// cpuPositions(), gpuPositions(), uv(), up, toWorld(v), shown, error, loadedAtFirstFrame, totalBytes, texturesLoaded }.
import * as THREE from 'three';
import { OrbitControls } from '../node_modules/three/examples/jsm/controls/OrbitControls.js';
import { open } from '../src/index.js';
import { createMesh } from '../src/three.js';
import { GpuReadback } from '../src/readback.js';

const $ = (id) => document.getElementById(id);
let api = null;
let stop = () => {};

function fail(e) {
  api.error = e?.message ?? String(e);
  $('error').textContent = `error: ${api.error}`;
}

const canvas = $('view');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 100);
const controls = new OrbitControls(camera, canvas);
const resize = () => {
  const w = canvas.clientWidth, hgt = canvas.clientHeight;
  renderer.setSize(w, hgt, false);
  camera.aspect = w / hgt;
  camera.updateProjectionMatrix();
};
resize();
addEventListener('resize', resize);

/** Every vertex (up to 4,096 of them, evenly) of `positions`, into `box`. */
function extend(box, positions) {
  const n = positions.length / 3;
  const step = Math.max(1, Math.floor(n / 4096));
  const v = new THREE.Vector3();
  for (let i = 0; i < n; i += step) box.expandByPoint(v.fromArray(positions, 3 * i));
}

/** Points the camera at `box` from the side it looks from now (the default view at first). */
function frame(box) {
  const centre = box.getCenter(new THREE.Vector3());
  const radius = box.getSize(new THREE.Vector3()).length() / 2 || 1;
  const dir = camera.position.clone().sub(controls.target);
  if (dir.lengthSq() === 0) dir.set(0.9, 0.6, 1.6);
  dir.normalize().multiplyScalar(radius * 2.6);
  camera.near = radius / 100;
  camera.far = radius * 100;
  camera.updateProjectionMatrix();
  controls.target.copy(centre);
  camera.position.copy(centre).add(dir);
  controls.update();
}

async function play(source, name) {
  stop();
  api = window.flatskin = Object.assign(window.flatskin ?? {}, { shown: -1, error: null, loadedAtFirstFrame: -1, totalBytes: 0, texturesLoaded: false });
  $('error').textContent = '';
  let running = true;
  let skinned = null;
  stop = () => {
    running = false;
    skinned?.dispose();
  };
  const progress = $('progress');
  const onProgress = (loaded, total, frames) => {
    progress.max = total || loaded;
    progress.value = loaded;
    api.totalBytes = total;
    $('info').dataset.frames = frames;
  };
  const player = await open(source, { onProgress, totalBytes: source.size });
  api.player = player;
  await player.ready;
  const { vertices: n, frames: p, handles: h, influences: k } = player;
  const tracks = player.tracks;
  Object.assign(api, { vertices: n, frames: p, tracks: tracks.map((t) => t.name), up: player.up });
  const asset = player.asset;
  const describe = () =>
    `${name}: N ${n}, P ${p}, ` +
    `${player.hasPositionLayer ? 'position layer' : `h ${h}, K ${k}${k === h ? ' (dense)' : ''}`}, ` +
    `${player.total ? `${player.total} bytes, ${player.bpfv.toFixed(3)} bpfv` : 'size unknown'}` +
    `${asset.meshes.length ? `, ${asset.meshes.length} mesh${asset.meshes.length > 1 ? 'es' : ''}` : ''}` +
    `${asset.attributes.length ? `, ${asset.attributes.map((a) => a.name).join(' ')}` : ''}` +
    `${asset.images.length ? `, ${asset.images.length} image${asset.images.length > 1 ? 's' : ''}` : ''}`;
  $('info').textContent = describe();

  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x1d2026);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x334455, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  skinned = createMesh(THREE, player);
  scene.add(skinned.mesh);
  skinned.loaded?.then(() => { api.texturesLoaded = true; }, fail);
  // Where a direction of the file's coordinates points in three.js's world.
  api.toWorld = (v) => {
    skinned.mesh.updateMatrixWorld();
    return new THREE.Vector3(...v).transformDirection(skinned.mesh.matrixWorld).toArray();
  };
  // The mesh's first UV set as three.js draws it (glTF's convention), or [].
  api.uv = () => Array.from(skinned.mesh.geometry.getAttribute('uv')?.array ?? []);
  let readback = null;

  // Framing: the first frame's bounds, grown by frames across the animation as they arrive
  // (up to 32 of them), until the user moves the camera.
  const first = await player.frameReady(0);
  const box = new THREE.Box3();
  let moved = false;
  controls.addEventListener('start', () => { moved = true; });
  camera.position.set(0, 0, 0);
  controls.target.set(0, 0, 0);
  const sample = Math.max(1, Math.ceil(p / 32));
  const grow = (f) => {
    if (!running || !player.decoded[f]) return;
    // The frame's bounds where the mesh draws them (a Z-up file's mesh is turned).
    const local = new THREE.Box3();
    extend(local, player.positions(f));
    skinned.mesh.updateMatrixWorld();
    box.union(local.applyMatrix4(skinned.mesh.matrixWorld));
    if (!moved) frame(box);
  };
  grow(0);
  for (let f = sample; f < p; f += sample) player.frameReady(f).then(() => grow(f), () => {});
  player.frameReady(p - 1).then(() => grow(p - 1), () => {});
  rigIn();

  // Tracks: the menu plays one (frames first .. first + frames - 1 at its own times).
  const menu = $('track');
  menu.replaceChildren(...tracks.map((t, i) => new Option(t.name || 'the whole file', i)));
  menu.disabled = tracks.length < 2;
  let track = tracks[0];
  const slider = $('slider');
  const button = $('play');
  const setTrack = (i) => {
    track = tracks[i];
    slider.min = 0;
    slider.max = track.frames - 1;
    slider.disabled = false;
  };
  setTrack(0);
  button.disabled = false;
  let playing = true;
  let current = -1;
  const waiting = new Map();
  const show = (f, data) => {
    skinned.show(data);
    current = f;
    api.shown = f;
    if (api.loadedAtFirstFrame < 0) api.loadedAtFirstFrame = player.loaded;
    const t = tracks.find((x) => f >= x.first && f < x.first + x.frames) ?? track;
    slider.value = f - track.first;
    $('frame').textContent = `frame ${f - t.first + 1} / ${t.frames}${tracks.length > 1 ? ` of ${t.name}` : ''}`;
    for (const resolve of waiting.get(f) ?? []) resolve(f);
    waiting.delete(f);
  };
  api.seek = async (f) => {
    const data = await player.seek(f);
    // A frame of another track: that track in the menu and on the slider.
    const owner = tracks.findIndex((t) => f >= t.first && f < t.first + t.frames);
    if (owner >= 0 && tracks[owner] !== track) {
      menu.value = owner;
      setTrack(owner);
    }
    playing = false;
    button.textContent = 'play';
    return new Promise((resolve) => {
      waiting.set(f, [...(waiting.get(f) ?? []), resolve]);
      show(f, data);
      renderer.render(scene, camera);
    });
  };
  api.playTrack = (name) => {
    const i = tracks.findIndex((t) => t.name === name);
    if (i < 0) throw new Error(`no track ${name}`);
    menu.value = i;
    setTrack(i);
    start = performance.now();
    playing = true;
  };
  api.cpuPositions = () => player.positions(current);
  // A layer's positions are drawn as decoded: there is no GPU skinning to read back.
  api.gpuPositions = () => {
    if (player.hasPositionLayer) return player.positions(current);
    readback ??= new GpuReadback(player);
    return readback.positions(player.decoded[current]);
  };
  button.onclick = () => {
    playing = !playing;
    button.textContent = playing ? 'pause' : 'play';
  };
  slider.oninput = () => api.seek(track.first + Number(slider.value)).catch(fail);
  menu.onchange = () => {
    setTrack(Number(menu.value));
    start = performance.now();
    playing = true;
    button.textContent = 'pause';
  };

  // Playback at the track's own times; a frame not yet arrived holds the one before it.
  const frameAt = (seconds) => {
    const t0 = track.seconds(0);
    const span = track.seconds(track.frames - 1) - t0 + (track.times ? 0 : 1 / track.fps);
    const s = t0 + (span > 0 ? seconds % span : 0);
    let kf = 0;
    while (kf + 1 < track.frames && track.seconds(kf + 1) <= s) kf++;
    return track.first + kf;
  };
  let start = performance.now(), drawn = 0, clock = performance.now();
  const tick = (now) => {
    if (!running) return;
    const inTrack = current >= track.first && current < track.first + track.frames;
    if (playing) {
      const want = frameAt((now - start) / 1000);
      const next = inTrack && current + 1 < track.first + track.frames ? current + 1 : track.first;
      if (want !== current && player.decoded[want]) show(want, player.decoded[want]);
      else if (!player.decoded[want] && player.decoded[next]) show(next, player.decoded[next]);
    } else if (inTrack) {
      start = now - (track.seconds(current - track.first) - track.seconds(0)) * 1000;
    }
    controls.update();
    renderer.render(scene, camera);
    drawn++;
    if (now - clock > 500) {
      $('fps').textContent = `${((1000 * drawn) / (now - clock)).toFixed(0)} fps`;
      drawn = 0;
      clock = now;
      $('info').textContent = describe();
    }
    requestAnimationFrame(tick);
  };
  show(0, first);
  renderer.render(scene, camera);
  requestAnimationFrame(tick);
}

// `ready`: the rig is in and on the GPU (frames follow as they arrive).
let rigIn;
function start(source, name) {
  window.flatskin = api = { shown: -1, error: null };
  api.ready = new Promise((resolve, reject) => {
    rigIn = () => resolve(api);
    play(source, name).catch((e) => { fail(e); reject(e); });
  });
  api.ready.catch(() => {});
}

const src = new URLSearchParams(location.search).get('src');
if (src) start(src, src.split('/').pop().split('?')[0]);
else {
  window.flatskin = api = { shown: -1, error: null, ready: new Promise(() => {}) };
  $('info').textContent = 'no file yet: open a .fsk, drop one on the page, or give ?src=URL';
}
$('file').onchange = (e) => e.target.files[0] && startFile(e.target.files[0]);
/** Plays a local file: its stream, with its size for the progress bar. */
function startFile(file) {
  start(Object.assign(file.stream(), { size: file.size }), file.name);
}
addEventListener('dragover', (e) => { e.preventDefault(); document.body.classList.add('dragging'); });
addEventListener('dragleave', () => document.body.classList.remove('dragging'));
addEventListener('drop', (e) => {
  e.preventDefault();
  document.body.classList.remove('dragging');
  const file = e.dataTransfer.files[0];
  if (file) startFile(file);
});
