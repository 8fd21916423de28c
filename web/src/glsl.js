// The vertex-shader skinning of a flatskin rig (GLSL ES 3.00, WebGL2), shared by the three.js
// material and the transform-feedback readback so both skin with the same code:
//
//   B = sum over vertex i's slots s of w_s T_(j_s)      (three rows of four)
//   position = (B0 . (r, 1), B1 . (r, 1), B2 . (r, 1))
//   normal   = normalize(A^-T n),  A = the linear part of B  (shear and scale included)
//
// the CPU's formula of format-spec.md section 6, up to the GPU's fused multiply-adds.
// Matrices: `fskMatrices`, an RGBA32F texture 3 wide (rows) and h high, rewritten each frame.
// Weights: with at most 4 slots, the attributes `fskIndex` and `fskWeight`; with more
// (FSK_TEXTURE_SLOTS defined, FSK_SLOTS slots), R32F textures of slot handles and weights laid
// out 4096 wide, slot s of vertex i at texel i * FSK_SLOTS + s, i the rig's vertex: the
// attribute `fskVertex` when FSK_VERTEX_ATTRIBUTE is defined (a mesh whose UV seams split
// vertices), else gl_VertexID.

export const SLOT_TEXTURE_WIDTH = 4096;

export const SKIN_GLSL = /* glsl */ `
uniform highp sampler2D fskMatrices;
#ifdef FSK_TEXTURE_SLOTS
uniform highp sampler2D fskSlotHandle;
uniform highp sampler2D fskSlotWeight;
#ifdef FSK_VERTEX_ATTRIBUTE
in float fskVertex;
#define FSK_VERTEX int(fskVertex)
#else
#define FSK_VERTEX gl_VertexID
#endif
#else
in vec4 fskIndex;
in vec4 fskWeight;
#endif

void fskBlend(int j, float w, inout vec4 b0, inout vec4 b1, inout vec4 b2) {
  b0 += w * texelFetch(fskMatrices, ivec2(0, j), 0);
  b1 += w * texelFetch(fskMatrices, ivec2(1, j), 0);
  b2 += w * texelFetch(fskMatrices, ivec2(2, j), 0);
}

void fskSkin(vec3 r, vec3 n, out vec3 position, out vec3 normal) {
  vec4 b0 = vec4(0.0), b1 = vec4(0.0), b2 = vec4(0.0);
#ifdef FSK_TEXTURE_SLOTS
  for (int s = 0; s < FSK_SLOTS; ++s) {
    int t = FSK_VERTEX * FSK_SLOTS + s;
    ivec2 at = ivec2(t % ${SLOT_TEXTURE_WIDTH}, t / ${SLOT_TEXTURE_WIDTH});
    fskBlend(int(texelFetch(fskSlotHandle, at, 0).r), texelFetch(fskSlotWeight, at, 0).r, b0, b1, b2);
  }
#else
  for (int s = 0; s < 4; ++s) fskBlend(int(fskIndex[s]), fskWeight[s], b0, b1, b2);
#endif
  vec4 q = vec4(r, 1.0);
  position = vec3(dot(b0, q), dot(b1, q), dot(b2, q));
  // mat3 takes columns: these columns are A's rows, so the matrix is A^T, and its inverse is
  // A^-T, the normals' transform.
  normal = normalize(inverse(mat3(b0.xyz, b1.xyz, b2.xyz)) * n);
}
`;

// The h matrices as the player gives them (12 h floats, row-major 3x4 each) are already the
// texels of fskMatrices in order: texel (r, j) is row r of handle j.

/** Vertex normals from positions and triangles (area-weighted): the rest pose's or a frame's. */
export function restNormals(rest, triangles) {
  const n = new Float32Array(rest.length);
  for (let t = 0; t < triangles.length; t += 3) {
    const [a, b, c] = [triangles[t] * 3, triangles[t + 1] * 3, triangles[t + 2] * 3];
    const u = [rest[b] - rest[a], rest[b + 1] - rest[a + 1], rest[b + 2] - rest[a + 2]];
    const v = [rest[c] - rest[a], rest[c + 1] - rest[a + 1], rest[c + 2] - rest[a + 2]];
    const f = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    for (const k of [a, b, c]) for (let e = 0; e < 3; e++) n[k + e] += f[e];
  }
  for (let k = 0; k < n.length; k += 3) {
    const l = Math.hypot(n[k], n[k + 1], n[k + 2]) || 1;
    n[k] /= l; n[k + 1] /= l; n[k + 2] /= l;
  }
  return n;
}

/**
 * The weight slots for the shaders: with K <= 4, vec4 attributes (padded with weight 0);
 * else slot textures' data (4096 wide).
 */
export function slotData(rig, vertices) {
  const k = rig.influences;
  if (k <= 4) {
    const index = new Float32Array(4 * vertices);
    const weight = new Float32Array(4 * vertices);
    for (let i = 0; i < vertices; i++) {
      for (let s = 0; s < k; s++) {
        index[4 * i + s] = rig.slotHandles[i * k + s];
        weight[4 * i + s] = rig.slotWeights[i * k + s];
      }
    }
    return { texture: false, index, weight };
  }
  const count = vertices * k;
  const height = Math.ceil(count / SLOT_TEXTURE_WIDTH);
  const handle = new Float32Array(SLOT_TEXTURE_WIDTH * height);
  const weight = new Float32Array(SLOT_TEXTURE_WIDTH * height);
  for (let t = 0; t < count; t++) {
    handle[t] = rig.slotHandles[t];
    weight[t] = rig.slotWeights[t];
  }
  return { texture: true, slots: k, handle, weight, width: SLOT_TEXTURE_WIDTH, height };
}
