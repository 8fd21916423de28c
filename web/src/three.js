// A three.js mesh that skins a flatskin rig in its vertex shader: the frame's h affine 3x4
// matrices (shear included, no TRS decomposition) in a float data texture rewritten each
// frame; K <= 4 weights as vertex attributes, more (and dense weights) in slot textures;
// normals skinned with the same matrices. Frames are shown as decoded (no interpolation). A
// file with a position layer has no skinning to do: its frames' positions (and normals from
// them) are uploaded as they are shown.
//
//   import * as THREE from 'three';
//   import { createMesh } from 'flatskin-player/three';
//   const skinned = createMesh(THREE, player);     // after `await player.ready`
//   scene.add(skinned.mesh);
//   skinned.show(await player.seek(p));

import { SKIN_GLSL, restNormals, slotData } from './glsl.js';

/**
 * Builds the mesh. `options.material`: any three.js material built on the standard chunks
 * (default: a MeshStandardMaterial); its vertex shader is patched to skin.
 */
export function createMesh(THREE, player, options = {}) {
  const rig = player.rig;
  if (!rig) throw new Error('the rig has not arrived yet: await player.ready first');
  if (player.hasPositions) return positionMesh(THREE, player, options);
  const n = player.vertices;
  const h = player.handles;
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(rig.rest, 3));
  if (rig.triangles.length) {
    geometry.setAttribute('normal', new THREE.BufferAttribute(restNormals(rig.rest, rig.triangles), 3));
    geometry.setIndex(new THREE.BufferAttribute(rig.triangles, 1));
  } else {
    geometry.setAttribute('normal', new THREE.BufferAttribute(new Float32Array(3 * n).fill(0).map((_, k) => (k % 3 === 2 ? 1 : 0)), 3));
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
  } else {
    geometry.setAttribute('fskIndex', new THREE.BufferAttribute(slots.index, 4));
    geometry.setAttribute('fskWeight', new THREE.BufferAttribute(slots.weight, 4));
  }
  const material = options.material ?? defaultMaterial(THREE, options);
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
  const mesh = new THREE.Mesh(geometry, material);
  // The rest pose's bounds say nothing of where the frames go.
  mesh.frustumCulled = false;
  return {
    mesh,
    /** Shows a frame: its h matrices (12 h floats, as `player.seek` gives them). */
    show(frameMatrices) {
      matrices.image.data.set(frameMatrices);
      matrices.needsUpdate = true;
    },
    dispose() {
      geometry.dispose();
      material.dispose();
      for (const t of textures) t.dispose();
    },
  };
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
