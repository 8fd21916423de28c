// The positions a WebGL2 GPU computes with the shared skinning shader (src/glsl.js), read back
// by transform feedback: what the three.js mesh draws, as numbers. On a context of its own,
// so three.js's state is never touched.

import { SKIN_GLSL, slotData } from './glsl.js';

const VERTEX = (defines) => `#version 300 es
${defines}
precision highp float;
precision highp int;
in vec3 position;
in vec3 normal;
${SKIN_GLSL}
out vec3 fskOut;
void main() {
  vec3 n;
  fskSkin(position, normal, fskOut, n);
  gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
}`;

const FRAGMENT = `#version 300 es
precision highp float;
out vec4 color;
void main() { color = vec4(1.0); }`;

export class GpuReadback {
  constructor(player) {
    const canvas = typeof OffscreenCanvas !== 'undefined' ? new OffscreenCanvas(1, 1) : document.createElement('canvas');
    const gl = canvas.getContext('webgl2');
    if (!gl) throw new Error('WebGL2 is not available');
    this.gl = gl;
    this.n = player.vertices;
    this.h = player.handles;
    const rig = player.rig;
    const slots = slotData(rig, this.n);
    const defines = slots.texture ? `#define FSK_TEXTURE_SLOTS\n#define FSK_SLOTS ${slots.slots}` : '';
    const compile = (type, source) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, source);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const program = gl.createProgram();
    gl.attachShader(program, compile(gl.VERTEX_SHADER, VERTEX(defines)));
    gl.attachShader(program, compile(gl.FRAGMENT_SHADER, FRAGMENT));
    gl.transformFeedbackVaryings(program, ['fskOut'], gl.SEPARATE_ATTRIBS);
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
    this.program = program;
    this.vao = gl.createVertexArray();
    gl.bindVertexArray(this.vao);
    const attribute = (name, data, size) => {
      const at = gl.getAttribLocation(program, name);
      if (at < 0) return;
      const b = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(at);
      gl.vertexAttribPointer(at, size, gl.FLOAT, false, 0, 0);
    };
    attribute('position', rig.rest, 3);
    attribute('normal', new Float32Array(3 * this.n).map((_, k) => (k % 3 === 2 ? 1 : 0)), 3);
    gl.useProgram(program);
    const texture = (unit, name, width, height, format, internal, data) => {
      const t = gl.createTexture();
      gl.activeTexture(gl.TEXTURE0 + unit);
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
      gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
      gl.texImage2D(gl.TEXTURE_2D, 0, internal, width, height, 0, format, gl.FLOAT, data);
      gl.uniform1i(gl.getUniformLocation(program, name), unit);
      return t;
    };
    this.matrices = texture(0, 'fskMatrices', 3, this.h, gl.RGBA, gl.RGBA32F, new Float32Array(12 * this.h));
    if (slots.texture) {
      texture(1, 'fskSlotHandle', slots.width, slots.height, gl.RED, gl.R32F, slots.handle);
      texture(2, 'fskSlotWeight', slots.width, slots.height, gl.RED, gl.R32F, slots.weight);
    } else {
      attribute('fskIndex', slots.index, 4);
      attribute('fskWeight', slots.weight, 4);
    }
    this.output = gl.createBuffer();
    gl.bindBuffer(gl.TRANSFORM_FEEDBACK_BUFFER, this.output);
    gl.bufferData(gl.TRANSFORM_FEEDBACK_BUFFER, 12 * this.n, gl.STREAM_READ);
    this.feedback = gl.createTransformFeedback();
  }

  /** Skins the h matrices (12 h floats) on the GPU and reads the 3N positions back. */
  positions(matrices) {
    const gl = this.gl;
    gl.useProgram(this.program);
    gl.bindVertexArray(this.vao);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.matrices);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, 3, this.h, gl.RGBA, gl.FLOAT, matrices);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, this.feedback);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, this.output);
    gl.enable(gl.RASTERIZER_DISCARD);
    gl.beginTransformFeedback(gl.POINTS);
    gl.drawArrays(gl.POINTS, 0, this.n);
    gl.endTransformFeedback();
    gl.disable(gl.RASTERIZER_DISCARD);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, null);
    const out = new Float32Array(3 * this.n);
    gl.bindBuffer(gl.TRANSFORM_FEEDBACK_BUFFER, this.output);
    gl.getBufferSubData(gl.TRANSFORM_FEEDBACK_BUFFER, 0, out);
    gl.bindBuffer(gl.TRANSFORM_FEEDBACK_BUFFER, null);
    return out;
  }
}
