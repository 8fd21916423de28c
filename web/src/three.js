// A three.js mesh that skins a flatskin rig in its vertex shader: the frame's h affine 3x4
// matrices (shear included, no TRS decomposition) in a float data texture rewritten each
// frame; K <= 4 weights as vertex attributes, more (and dense weights) in slot textures;
// normals skinned with the same matrices. A whole asset (format 1.4) comes with its UV sets
// and colours (vertices split at their seams), its materials (glTF's PBR model as
// MeshStandardMaterial, one group of triangles each) and their textures from the file's images. Frames are shown as decoded (no interpolation). A
// file with a position layer has no skinning to do: its frames' positions (and normals from
// them) are uploaded as they are shown.
//
//   import * as THREE from 'three';
//   import { createMesh } from 'flatskin-player/three';
//   const skinned = createMesh(THREE, player);     // after `await player.ready`
//   scene.add(skinned.mesh);
//   skinned.show(await player.seek(p));

import { SKIN_GLSL, restNormals, slotData } from './glsl.js';

/** Turns a Z-up file's mesh to three.js's Y up: -90 degrees about X, (x, y, z) -> (x, z, -y). */
function upright(mesh, player) {
  if (player.up === 'Z') mesh.rotation.x = -Math.PI / 2;
}

/**
 * Builds the mesh. `options.material`: any three.js material built on the standard chunks
 * (default: a MeshStandardMaterial); its vertex shader is patched to skin.
 */
export function createMesh(THREE, player, options = {}) {
  const rig = player.rig;
  if (!rig) throw new Error('the rig has not arrived yet: await player.ready first');
  if (player.hasPositionLayer) return positionMesh(THREE, player, options);
  const n = player.vertices;
  const h = player.handles;
  const asset = player.asset;
  // A rig vertex whose corners carry different UVs or colours becomes one mesh vertex each.
  const split = expand(rig, asset, n);
  const gather = (data, width) => {
    if (!split) return data;
    const out = new Float32Array(width * split.source.length);
    split.source.forEach((v, i) => out.set(data.subarray(width * v, width * v + width), width * i));
    return out;
  };
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(gather(rig.rest, 3), 3));
  if (rig.triangles.length) {
    geometry.setAttribute('normal', new THREE.BufferAttribute(gather(restNormals(rig.rest, rig.triangles), 3), 3));
    geometry.setIndex(new THREE.BufferAttribute(split ? split.index : rig.triangles, 1));
  } else {
    geometry.setAttribute('normal', new THREE.BufferAttribute(new Float32Array(3 * n).fill(0).map((_, k) => (k % 3 === 2 ? 1 : 0)), 3));
  }
  for (const [name, data, width] of split?.attributes ?? []) {
    geometry.setAttribute(name, new THREE.BufferAttribute(data, width));
  }
  const matrices = new THREE.DataTexture(new Float32Array(12 * h), 3, h, THREE.RGBAFormat, THREE.FloatType);
  matrices.minFilter = matrices.magFilter = THREE.NearestFilter;
  matrices.needsUpdate = true;
  const uniforms = { fskMatrices: { value: matrices } };
  const slots = slotData(rig, n);
  let defines = '';
  const textures = [matrices];
  if (slots.texture) {
    const texture = (data) => {
      const t = new THREE.DataTexture(data, slots.width, slots.height, THREE.RedFormat, THREE.FloatType);
      t.minFilter = t.magFilter = THREE.NearestFilter;
      t.needsUpdate = true;
      textures.push(t);
      return t;
    };
    uniforms.fskSlotHandle = { value: texture(slots.handle) };
    uniforms.fskSlotWeight = { value: texture(slots.weight) };
    defines = `#define FSK_TEXTURE_SLOTS\n#define FSK_SLOTS ${slots.slots}\n`;
    if (split) {
      geometry.setAttribute('fskVertex', new THREE.BufferAttribute(Float32Array.from(split.source), 1));
      defines += '#define FSK_VERTEX_ATTRIBUTE\n';
    }
  } else {
    geometry.setAttribute('fskIndex', new THREE.BufferAttribute(gather(slots.index, 4), 4));
    geometry.setAttribute('fskWeight', new THREE.BufferAttribute(gather(slots.weight, 4), 4));
  }
  const built = options.material ? { materials: [options.material], loaded: Promise.resolve() } : fileMaterials(THREE, asset, options);
  const groups = split?.groups ?? [];
  for (const g of groups) geometry.addGroup(g.start, g.count, Math.min(g.material, built.materials.length - 1));
  for (const material of built.materials) {
    material.onBeforeCompile = (shader) => {
      Object.assign(shader.uniforms, uniforms);
      shader.vertexShader =
        defines +
        SKIN_GLSL +
        shader.vertexShader
          .replace(
            '#include <beginnormal_vertex>',
            'vec3 fskPosition, fskNormal;\nfskSkin(position, normal, fskPosition, fskNormal);\nvec3 objectNormal = fskNormal;\n#ifdef USE_TANGENT\nvec3 objectTangent = vec3(tangent.xyz);\n#endif',
          )
          .replace('#include <begin_vertex>', 'vec3 transformed = fskPosition;');
    };
    material.customProgramCacheKey = () => `flatskin-${defines}`;
  }
  const mesh = new THREE.Mesh(geometry, groups.length ? built.materials : built.materials[0]);
  // The rest pose's bounds say nothing of where the frames go.
  mesh.frustumCulled = false;
  upright(mesh, player);
  return {
    mesh,
    /** Resolves when the file's images are on their materials. */
    loaded: built.loaded,
    /** Shows a frame: its h matrices (12 h floats, as `player.seek` gives them). */
    show(frameMatrices) {
      matrices.image.data.set(frameMatrices);
      matrices.needsUpdate = true;
    },
    dispose() {
      geometry.dispose();
      for (const m of built.materials) m.dispose();
      for (const t of [...textures, ...built.textures ?? []]) t.dispose();
    },
  };
}

/**
 * The mesh vertices of a file with face-varying attributes or materials: one per distinct
 * (rig vertex, attribute values) at the corners, the triangles sorted by material into
 * groups. `null` for a file without either (the rig's vertices are the mesh's).
 */
function expand(rig, asset, n) {
  const attrs = asset?.attributes ?? [];
  const materials = asset?.faceMaterials ?? new Uint16Array(0);
  const t = rig.triangles.length / 3;
  if (!t || (!attrs.length && !materials.length)) return null;
  const source = [];
  const seen = new Map();
  const corners = new Uint32Array(3 * t);
  for (let c = 0; c < 3 * t; c++) {
    const v = rig.triangles[c];
    const key = `${v}:${attrs.map((a) => a.corners[c]).join(':')}`;
    let i = seen.get(key);
    if (i === undefined) {
      i = source.length;
      seen.set(key, i);
      source.push(v);
    }
    corners[c] = i;
  }
  const firstCorner = new Uint32Array(source.length);
  for (let c = 3 * t - 1; c >= 0; c--) firstCorner[corners[c]] = c;
  const names = { uv: 0, color: 0, normal: 0 };
  const attributes = [];
  for (const a of attrs) {
    // 'uv_up' (USD's and Alembic's texture coordinates, V up) is a UV set like 'uv' (glTF's, V down).
    const kind = a.kind === 'uv_up' ? 'uv' : a.kind;
    const k = names[kind]++;
    // three.js names: uv, uv1, uv2...; color; normal (authored normals replace the rebuilt ones).
    const name = kind === 'uv' ? (k ? `uv${k}` : 'uv') : kind === 'color' ? (k ? null : 'color') : k ? null : 'normal';
    if (!name) continue;
    const w = a.components;
    const data = new Float32Array(w * source.length);
    for (let i = 0; i < source.length; i++) {
      const at = a.corners[firstCorner[i]] * w;
      data.set(a.values.subarray(at, at + w), w * i);
    }
    // three.js draws glTF's convention: V down from the image's top (1 - v, rounded to f32 once).
    if (a.kind === 'uv_up') for (let i = 1; i < data.length; i += 2) data[i] = 1 - data[i];
    attributes.push([name, data, w]);
  }
  // Triangles by material, in order of first appearance.
  const order = [...Array(t).keys()];
  const material = (f) => (materials.length ? materials[f] : 0);
  order.sort((a, b) => material(a) - material(b) || a - b);
  const index = new Uint32Array(3 * t);
  const groups = [];
  order.forEach((f, k) => {
    index.set(corners.subarray(3 * f, 3 * f + 3), 3 * k);
    const m = material(f);
    if (!groups.length || groups[groups.length - 1].material !== m) groups.push({ start: 3 * k, count: 0, material: m });
    groups[groups.length - 1].count += 3;
  });
  // A face without a material takes a default one, placed after the file's.
  const count = asset?.materials?.materials?.length ?? 0;
  for (const g of groups) if (g.material === 65535) g.material = count;
  return { source: Uint32Array.from(source), index, attributes, groups };
}

const WRAP = { 33071: 'ClampToEdgeWrapping', 33648: 'MirroredRepeatWrapping', 10497: 'RepeatWrapping' };

/**
 * three.js materials for the file's glTF materials (base colour and its texture, metallic and
 * roughness and their texture, emissive, alpha mode, double-sided), then a default one for
 * faces without a material; their images loaded from the file's bytes.
 */
function fileMaterials(THREE, asset, options) {
  const doc = asset?.materials;
  const list = doc?.materials ?? [];
  const textures = [];
  const loads = [];
  const cache = new Map();
  const texture = (ref, srgb) => {
    const t = ref && doc.textures?.[ref.index];
    const image = t && asset.images[t.source];
    if (!image) return null;
    const key = `${ref.index}:${srgb}`;
    if (cache.has(key)) return cache.get(key);
    const url = image.bytes ? URL.createObjectURL(new Blob([image.bytes], { type: image.mime })) : image.uri;
    const tex = new THREE.Texture();
    loads.push(
      new Promise((resolve, reject) => {
        const img = new Image();
        img.onload = () => {
          tex.image = img;
          tex.needsUpdate = true;
          resolve();
        };
        img.onerror = () => reject(new Error(`image ${t.source} (${image.mime}) does not load`));
        img.src = url;
      }),
    );
    // glTF's UV origin is the image's top-left corner.
    tex.flipY = false;
    if (srgb) tex.colorSpace = THREE.SRGBColorSpace;
    tex.channel = ref.texCoord ?? 0;
    const sampler = doc.samplers?.[t.sampler] ?? {};
    tex.wrapS = THREE[WRAP[sampler.wrapS ?? 10497]];
    tex.wrapT = THREE[WRAP[sampler.wrapT ?? 10497]];
    if (sampler.magFilter === 9728) tex.magFilter = THREE.NearestFilter;
    cache.set(key, tex);
    textures.push(tex);
    return tex;
  };
  const materials = list.map((m) => {
    const pbr = m.pbrMetallicRoughness ?? {};
    const [r, g, b, a] = pbr.baseColorFactor ?? [1, 1, 1, 1];
    const material = new THREE.MeshStandardMaterial({
      name: m.name ?? '',
      color: new THREE.Color().setRGB(r, g, b),
      opacity: a,
      transparent: m.alphaMode === 'BLEND',
      alphaTest: m.alphaMode === 'MASK' ? (m.alphaCutoff ?? 0.5) : 0,
      metalness: pbr.metallicFactor ?? 1,
      roughness: pbr.roughnessFactor ?? 1,
      side: m.doubleSided ? THREE.DoubleSide : THREE.FrontSide,
      vertexColors: (asset.attributes ?? []).some((x) => x.kind === 'color'),
    });
    material.map = texture(pbr.baseColorTexture, true);
    const mr = texture(pbr.metallicRoughnessTexture, false);
    if (mr) material.metalnessMap = material.roughnessMap = mr;
    if (m.emissiveFactor) material.emissive = new THREE.Color().setRGB(...m.emissiveFactor);
    material.emissiveMap = texture(m.emissiveTexture, true);
    return material;
  });
  materials.push(defaultMaterial(THREE, options));
  return { materials, textures, loaded: Promise.all(loads) };
}

/** The mesh of a file with a position layer: each frame's positions go to the GPU as they are. */
function positionMesh(THREE, player, options) {
  const { triangles } = player.rig;
  const n = player.vertices;
  const geometry = new THREE.BufferGeometry();
  const position = new THREE.BufferAttribute(new Float32Array(3 * n), 3);
  position.setUsage(THREE.DynamicDrawUsage);
  geometry.setAttribute('position', position);
  const normal = new THREE.BufferAttribute(new Float32Array(3 * n), 3);
  normal.setUsage(THREE.DynamicDrawUsage);
  geometry.setAttribute('normal', normal);
  if (triangles.length) geometry.setIndex(new THREE.BufferAttribute(triangles, 1));
  const material = options.material ?? defaultMaterial(THREE, options);
  const mesh = new THREE.Mesh(geometry, material);
  upright(mesh, player);
  mesh.frustumCulled = false;
  return {
    mesh,
    /** Shows a frame: its positions (3 N floats, as `player.seek` gives them). */
    show(framePositions) {
      position.array.set(framePositions);
      position.needsUpdate = true;
      if (triangles.length) normal.array.set(restNormals(framePositions, triangles));
      else for (let k = 2; k < 3 * n; k += 3) normal.array[k] = 1;
      normal.needsUpdate = true;
    },
    dispose() {
      geometry.dispose();
      material.dispose();
    },
  };
}

/** The material both meshes use unless `options.material` is given. */
function defaultMaterial(THREE, options) {
  return new THREE.MeshStandardMaterial({ color: options.color ?? 0x9aa7b8, roughness: 0.6, metalness: 0.05, side: THREE.DoubleSide });
}
