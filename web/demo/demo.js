// The demo page: index.html?src=URL plays the .fsk at URL while it streams. For tests it
// exposes window.flatskin = { ready, vertices, frames, seek(p), cpuPositions(), gpuPositions(),
// shown, error, loadedAtFirstFrame, totalBytes }.
import * as THREE from 'three';
import { open } from '../src/index.js';
import { createMesh } from '../src/three.js';
import { GpuReadback } from '../src/readback.js';

const $ = (id) => document.getElementById(id);
const src = new URLSearchParams(location.search).get('src');
const api = (window.flatskin = { shown: -1, error: null, loadedAtFirstFrame: -1, totalBytes: 0 });

function fail(e) {
  api.error = e?.message ?? String(e);
  $('error').textContent = `error: ${api.error}`;
}

async function main() {
  if (!src) throw new Error('give the file as index.html?src=URL');
  const progress = $('progress');
  const player = await open(src, {
    onProgress(loaded, total, frames) {
      progress.max = total || loaded;
      progress.value = loaded;
      api.totalBytes = total;
      $('info').dataset.frames = frames;
    },
  });
  api.player = player;
  await player.ready;
  const { vertices: n, frames: p, handles: h, influences: k } = player;
  Object.assign(api, { vertices: n, frames: p });
  const describe = () =>
    `${src.split('/').pop().split('?')[0]}: N ${n}, P ${p}, ` +
    `${player.hasPositions ? 'position layer' : `h ${h}, K ${k}${k === h ? ' (dense)' : ''}`}, ` +
    `${player.total ? `${player.total} bytes, ${player.bpfv.toFixed(3)} bpfv` : 'size unknown'}`;
  $('info').textContent = describe();

  const canvas = $('view');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x1d2026);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x334455, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.8);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  const skinned = createMesh(THREE, player);
  scene.add(skinned.mesh);
  // Frame the rest pose (a file with a position layer: its first frame, as its rest pose may
  // be a placeholder).
  const rest = player.hasPositions ? await player.frameReady(0) : player.rig.rest;
  const box = new THREE.Box3().setFromBufferAttribute(new THREE.BufferAttribute(rest, 3));
  const centre = box.getCenter(new THREE.Vector3());
  const radius = box.getSize(new THREE.Vector3()).length() / 2 || 1;
  const camera = new THREE.PerspectiveCamera(40, 1, radius / 100, radius * 100);
  camera.position.copy(centre).add(new THREE.Vector3(0.9, 0.6, 1.6).multiplyScalar(radius * 1.6));
  camera.lookAt(centre);
  const resize = () => {
    const w = canvas.clientWidth, hgt = canvas.clientHeight;
    renderer.setSize(w, hgt, false);
    camera.aspect = w / hgt;
    camera.updateProjectionMatrix();
  };
  resize();
  addEventListener('resize', resize);
  let readback = null;
  rigIn();

  const slider = $('slider');
  slider.max = p - 1;
  slider.disabled = false;
  const button = $('play');
  button.disabled = false;
  let playing = true;
  let current = -1;
  const waiting = new Map();
  const show = (frame, data) => {
    skinned.show(data);
    renderer.render(scene, camera);
    current = frame;
    api.shown = frame;
    if (api.loadedAtFirstFrame < 0) api.loadedAtFirstFrame = player.loaded;
    slider.value = frame;
    $('frame').textContent = `frame ${frame} / ${p}`;
    for (const resolve of waiting.get(frame) ?? []) resolve(frame);
    waiting.delete(frame);
  };
  api.seek = async (frame) => {
    const data = await player.seek(frame);
    playing = false;
    button.textContent = 'play';
    return new Promise((resolve) => {
      waiting.set(frame, [...(waiting.get(frame) ?? []), resolve]);
      show(frame, data);
    });
  };
  api.cpuPositions = () => player.positions(current);
  // A layer's positions are drawn as decoded: there is no GPU skinning to read back.
  api.gpuPositions = () => {
    if (player.hasPositions) return player.positions(current);
    readback ??= new GpuReadback(player);
    return readback.positions(player.decoded[current]);
  };
  button.onclick = () => {
    playing = !playing;
    button.textContent = playing ? 'pause' : 'play';
  };
  slider.oninput = () => api.seek(Number(slider.value)).catch(fail);

  // Playback at the file's frame rate (24 fps when unknown); a frame not yet arrived holds
  // the one before it.
  const rate = player.fps > 0 ? player.fps : 24;
  let start = performance.now(), drawn = 0, clock = performance.now();
  const tick = (now) => {
    if (playing) {
      const want = Math.floor(((now - start) / 1000) * rate) % p;
      const next = (current + 1) % p;
      if (want !== current && player.decoded[want]) show(want, player.decoded[want]);
      else if (!player.decoded[want] && player.decoded[next]) show(next, player.decoded[next]);
    } else {
      start = now - (current / rate) * 1000;
    }
    drawn++;
    if (now - clock > 500) {
      $('fps').textContent = `${((1000 * drawn) / (now - clock)).toFixed(0)} fps`;
      drawn = 0;
      clock = now;
      $('info').textContent = describe();
    }
    requestAnimationFrame(tick);
  };
  const first = await player.frameReady(0);
  show(0, first);
  requestAnimationFrame(tick);
  player.frameReady(p - 1).catch(fail);
}

// `ready`: the rig is in and on the GPU (frames follow as they arrive).
let rigIn;
api.ready = new Promise((resolve, reject) => {
  rigIn = () => resolve(api);
  main().catch((e) => { fail(e); reject(e); });
});
api.ready.catch(() => {});
