// A small WebGL2 renderer for fauna's meshes: shaded triangles with vertex
// colours, line sets, a translucent ghost, orbit (drag) / pan (right or
// shift drag) / zoom (wheel), ray–triangle picking and numbered markers.

const VERTEX_SHADER = `#version 300 es
in vec3 a_position;
in vec3 a_normal;
in vec3 a_color;
uniform mat4 u_view;
uniform mat4 u_projection;
out vec3 v_normal;
out vec3 v_color;
void main() {
  v_normal = mat3(u_view) * a_normal;
  v_color = a_color;
  gl_Position = u_projection * u_view * vec4(a_position, 1.0);
}`;

const FRAGMENT_SHADER = `#version 300 es
precision highp float;
in vec3 v_normal;
in vec3 v_color;
uniform float u_alpha;
uniform bool u_lit;
out vec4 color;
void main() {
  float light = 1.0;
  if (u_lit) {
    vec3 n = normalize(v_normal);
    light = 0.3 + 0.7 * abs(n.z);  // a headlight, both faces lit
  }
  color = vec4(v_color * light, u_alpha);
}`;

/** How far (in barycentric units) a pick may land outside a triangle: rays through shared edges and vertices must hit one of them. */
const EDGE_TOLERANCE = 1e-6;
/** Half the vertical field of view. */
const HALF_FOV = Math.PI / 9;

// Column-major 4x4 matrices.
function multiply(a, b) {
  const out = new Float32Array(16);
  for (let c = 0; c < 4; c++)
    for (let r = 0; r < 4; r++)
      out[c * 4 + r] = a[r] * b[c * 4] + a[4 + r] * b[c * 4 + 1] + a[8 + r] * b[c * 4 + 2] + a[12 + r] * b[c * 4 + 3];
  return out;
}

function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2);
  const out = new Float32Array(16);
  out[0] = f / aspect;
  out[5] = f;
  out[10] = (far + near) / (near - far);
  out[11] = -1;
  out[14] = (2 * far * near) / (near - far);
  return out;
}

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const normalize = (a) => { const l = Math.hypot(...a) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };

/** Area-weighted vertex normals of a triangle mesh. */
export function vertexNormals(positions, indices) {
  const normals = new Float32Array(positions.length);
  const p = (i) => [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]];
  for (let t = 0; t < indices.length; t += 3) {
    const [a, b, c] = [indices[t], indices[t + 1], indices[t + 2]];
    const n = cross(sub(p(b), p(a)), sub(p(c), p(a)));
    for (const v of [a, b, c]) for (let k = 0; k < 3; k++) normals[3 * v + k] += n[k];
  }
  return normals;
}

/** The surface point a click of annotations.json (`vertex`, or `face` + `bary`) names on `mesh`. */
export function clickPoint(mesh, click) {
  const p = mesh.positions;
  const at = (v) => [p[3 * v], p[3 * v + 1], p[3 * v + 2]];
  if (click.vertex !== undefined) return at(click.vertex);
  const corners = [0, 1, 2].map((k) => at(mesh.indices[3 * click.face + k]));
  return [0, 1, 2].map((a) => corners.reduce((sum, c, k) => sum + click.bary[k] * c[a], 0));
}

/** The unique edges of tetrahedra (`[[a, b, c, d], ...]`) as line indices. */
export function tetEdges(tets) {
  const seen = new Set();
  const lines = [];
  for (const t of tets)
    for (let i = 0; i < 4; i++)
      for (let j = i + 1; j < 4; j++) {
        const [a, b] = t[i] < t[j] ? [t[i], t[j]] : [t[j], t[i]];
        const key = a * 4294967296 + b;
        if (!seen.has(key)) { seen.add(key); lines.push(a, b); }
      }
  return Uint32Array.from(lines);
}

export class Viewer {
  /** `container` gets the WebGL canvas and a 2D overlay for the markers. */
  constructor(container) {
    this.canvas = document.createElement('canvas');
    this.overlay = document.createElement('canvas');
    this.overlay.className = 'overlay';
    container.classList.add('viewer');
    container.append(this.canvas, this.overlay);
    const gl = this.canvas.getContext('webgl2', { antialias: true, preserveDrawingBuffer: true });
    if (!gl) throw new Error('this browser has no WebGL2');
    this.gl = gl;
    this.program = this.#program();
    this.layers = new Map();
    this.markers = [];
    this.yaw = Math.PI / 2;  // looking from +x (the synthetic animal's left side)
    this.pitch = 0.25;
    this.distance = 3;
    this.target = [0, 0, 0];
    this.radius = 1;
    /** Words `{point: [x, y, z], text, normal}` written over the mesh while `normal` faces the camera (Annotate's left/right cue). */
    this.labels = [];
    /** Called with `{face, bary, point}` when the pickable layer is clicked, and with no argument after a click beside it. */
    this.onPick = null;
    this.onMiss = null;
    this.#listen();
    this.resizer = new ResizeObserver(() => this.render());
    this.resizer.observe(container);
  }

  #program() {
    const gl = this.gl;
    const shader = (type, source) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, source);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const program = gl.createProgram();
    gl.attachShader(program, shader(gl.VERTEX_SHADER, VERTEX_SHADER));
    gl.attachShader(program, shader(gl.FRAGMENT_SHADER, FRAGMENT_SHADER));
    gl.bindAttribLocation(program, 0, 'a_position');
    gl.bindAttribLocation(program, 1, 'a_normal');
    gl.bindAttribLocation(program, 2, 'a_color');
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
    return program;
  }

  /**
   * Adds or replaces a layer. `mesh`: `{positions, indices, normals?, colors?}`;
   * options: `lines` (indices are line pairs), `color` (one RGB for all),
   * `alpha`, `pickable` (the layer that `onPick` reports on), `visible`.
   */
  set(name, mesh, { lines = false, color = [0.75, 0.75, 0.72], alpha = 1, pickable = false, visible = true } = {}) {
    const gl = this.gl;
    this.delete(name);
    const vao = gl.createVertexArray();
    gl.bindVertexArray(vao);
    const count = mesh.positions.length / 3;
    const colors = mesh.colors || Float32Array.from({ length: count * 3 }, (_, i) => color[i % 3]);
    const normals = mesh.normals || (lines ? new Float32Array(count * 3) : vertexNormals(mesh.positions, mesh.indices));
    const buffers = [mesh.positions, normals, colors].map((data, location) => {
      const buffer = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.bufferData(gl.ARRAY_BUFFER, data instanceof Float32Array ? data : Float32Array.from(data), gl.STATIC_DRAW);
      gl.enableVertexAttribArray(location);
      gl.vertexAttribPointer(location, 3, gl.FLOAT, false, 0, 0);
      return buffer;
    });
    const indexBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, indexBuffer);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, mesh.indices, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    this.layers.set(name, { mesh, vao, buffers: [...buffers, indexBuffer], lines, alpha, pickable, visible, count: mesh.indices.length });
    this.render();
  }

  delete(name) {
    const layer = this.layers.get(name);
    if (!layer) return;
    layer.buffers.forEach((b) => this.gl.deleteBuffer(b));
    this.gl.deleteVertexArray(layer.vao);
    this.layers.delete(name);
  }

  show(name, visible) {
    const layer = this.layers.get(name);
    if (layer) { layer.visible = visible; this.render(); }
  }

  /** Centres the view on a layer's bounding box. */
  frame(name) {
    const p = this.layers.get(name).mesh.positions;
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < p.length; i++) {
      lo[i % 3] = Math.min(lo[i % 3], p[i]);
      hi[i % 3] = Math.max(hi[i % 3], p[i]);
    }
    this.target = lo.map((l, k) => (l + hi[k]) / 2);
    this.radius = Math.hypot(...sub(hi, lo)) / 2 || 1;
    // The bounding sphere fits in the narrower of the two fields of view.
    const aspect = this.canvas.clientWidth / Math.max(1, this.canvas.clientHeight);
    const half = Math.min(HALF_FOV, Math.atan(Math.tan(HALF_FOV) * aspect));
    this.distance = this.radius / Math.sin(half);
    this.render();
  }

  /** Whether a label's `normal` faces the camera. */
  facing({ point, normal }) {
    return dot(sub(this.#eye(), point), normal) > 0;
  }

  /** Where the camera is: `{yaw, pitch, distance, target}`, for `setCamera`. */
  camera() {
    return { yaw: this.yaw, pitch: this.pitch, distance: this.distance, target: [...this.target] };
  }

  setCamera({ yaw, pitch, distance, target }) {
    Object.assign(this, { yaw, pitch, distance, target: [...target] });
    this.render();
  }

  /** Markers `{point: [x, y, z], label, color}` drawn over the mesh. */
  setMarkers(markers) {
    this.markers = markers;
    this.render();
  }

  #eye() {
    const c = Math.cos(this.pitch);
    const t = this.target;
    return [t[0] + this.distance * c * Math.sin(this.yaw), t[1] + this.distance * Math.sin(this.pitch), t[2] + this.distance * c * Math.cos(this.yaw)];
  }

  /** The view matrix and the camera's axes. */
  #view() {
    const eye = this.#eye();
    const back = normalize(sub(eye, this.target));
    const right = normalize(cross([0, 1, 0], back));
    const up = cross(back, right);
    const m = new Float32Array([
      right[0], up[0], back[0], 0,
      right[1], up[1], back[1], 0,
      right[2], up[2], back[2], 0,
      -dot(right, eye), -dot(up, eye), -dot(back, eye), 1,
    ]);
    return { m, eye, right, up, back };
  }

  #projection() {
    const aspect = this.canvas.width / Math.max(1, this.canvas.height);
    return perspective(2 * HALF_FOV, aspect, this.distance / 100, this.distance + this.radius * 4);
  }

  #resize() {
    const ratio = window.devicePixelRatio || 1;
    const { clientWidth: w, clientHeight: h } = this.canvas;
    for (const c of [this.canvas, this.overlay]) {
      if (c.width !== Math.round(w * ratio) || c.height !== Math.round(h * ratio)) {
        c.width = Math.round(w * ratio);
        c.height = Math.round(h * ratio);
      }
    }
  }

  /** Draws now (also after every change). */
  render() {
    const gl = this.gl;
    this.#resize();
    gl.viewport(0, 0, this.canvas.width, this.canvas.height);
    gl.clearColor(0.97, 0.97, 0.96, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.useProgram(this.program);
    const view = this.#view().m;
    gl.uniformMatrix4fv(gl.getUniformLocation(this.program, 'u_view'), false, view);
    gl.uniformMatrix4fv(gl.getUniformLocation(this.program, 'u_projection'), false, this.#projection());
    gl.enable(gl.DEPTH_TEST);
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    const layers = [...this.layers.values()].filter((l) => l.visible);
    // Opaque layers first, translucent ones over them without writing depth.
    for (const layer of [...layers.filter((l) => l.alpha >= 1), ...layers.filter((l) => l.alpha < 1)]) {
      gl.depthMask(layer.alpha >= 1);
      gl.uniform1f(gl.getUniformLocation(this.program, 'u_alpha'), layer.alpha);
      gl.uniform1i(gl.getUniformLocation(this.program, 'u_lit'), layer.lines ? 0 : 1);
      gl.bindVertexArray(layer.vao);
      gl.drawElements(layer.lines ? gl.LINES : gl.TRIANGLES, layer.count, gl.UNSIGNED_INT, 0);
    }
    gl.bindVertexArray(null);
    gl.depthMask(true);
    this.#drawMarkers();
  }

  /** Where a world point shows, in CSS pixels of the canvas, and its depth. */
  project(point) {
    const m = multiply(this.#projection(), this.#view().m);
    const [x, y, z] = point;
    const w = m[3] * x + m[7] * y + m[11] * z + m[15];
    const nx = (m[0] * x + m[4] * y + m[8] * z + m[12]) / w;
    const ny = (m[1] * x + m[5] * y + m[9] * z + m[13]) / w;
    return { x: ((nx + 1) / 2) * this.canvas.clientWidth, y: ((1 - ny) / 2) * this.canvas.clientHeight, depth: w };
  }

  /** Where a world point shows in the page's client coordinates. */
  clientPoint(point) {
    const rect = this.canvas.getBoundingClientRect();
    const p = this.project(point);
    return { x: rect.left + p.x, y: rect.top + p.y };
  }

  #drawMarkers() {
    const ctx = this.overlay.getContext('2d');
    const ratio = this.overlay.width / Math.max(1, this.overlay.clientWidth);
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.clearRect(0, 0, this.overlay.clientWidth, this.overlay.clientHeight);
    ctx.font = 'bold 13px sans-serif';
    ctx.textAlign = 'center';
    ctx.fillStyle = '#37474f';
    for (const label of this.labels.filter((l) => this.facing(l))) {
      const p = this.project(label.point);
      ctx.fillText(label.text, p.x, p.y);
    }
    ctx.textAlign = 'start';
    for (const marker of this.markers) drawMarker(ctx, this.project(marker.point), marker);
  }

  /** The first pickable triangle under a canvas pixel: `{face, bary, point}` or null. */
  pick(x, y) {
    const layer = [...this.layers.values()].find((l) => l.pickable && l.visible);
    if (!layer) return null;
    const { eye, right, up, back } = this.#view();
    const f = Math.tan(HALF_FOV);
    const aspect = this.canvas.clientWidth / Math.max(1, this.canvas.clientHeight);
    const nx = (2 * x) / this.canvas.clientWidth - 1;
    const ny = 1 - (2 * y) / this.canvas.clientHeight;
    const dir = normalize([0, 1, 2].map((k) => right[k] * nx * f * aspect + up[k] * ny * f - back[k]));
    const { positions: p, indices } = layer.mesh;
    const vertex = (i) => [p[3 * i], p[3 * i + 1], p[3 * i + 2]];
    let best = null;
    for (let t = 0; t < indices.length; t += 3) {
      // Möller–Trumbore
      const a = vertex(indices[t]);
      const e1 = sub(vertex(indices[t + 1]), a);
      const e2 = sub(vertex(indices[t + 2]), a);
      const q = cross(dir, e2);
      const det = dot(e1, q);
      if (Math.abs(det) < 1e-12) continue;
      const s = sub(eye, a);
      const u = dot(s, q) / det;
      if (u < -EDGE_TOLERANCE || u > 1 + EDGE_TOLERANCE) continue;
      const r = cross(s, e1);
      const v = dot(dir, r) / det;
      if (v < -EDGE_TOLERANCE || u + v > 1 + EDGE_TOLERANCE) continue;
      const distance = dot(e2, r) / det;
      if (distance > 0 && (!best || distance < best.distance)) {
        best = { face: t / 3, uv: [u, v], distance, point: [0, 1, 2].map((k) => eye[k] + dir[k] * distance) };
      }
    }
    if (!best) return null;
    // A ray through an edge or a vertex may land a rounding error outside
    // its triangle: clamp into it, so the barycentrics are ≥ 0 and sum to 1.
    const [u, v] = best.uv.map((x) => Math.max(0, x));
    const scale = u + v > 1 ? 1 / (u + v) : 1;
    return { face: best.face, bary: [1 - (u + v) * scale, u * scale, v * scale], point: best.point };
  }

  #listen() {
    const c = this.overlay;
    let drag = null;
    c.addEventListener('contextmenu', (e) => e.preventDefault());
    c.addEventListener('pointerdown', (e) => {
      c.setPointerCapture(e.pointerId);
      drag = { x: e.clientX, y: e.clientY, moved: false, pan: e.button === 2 || e.shiftKey };
    });
    c.addEventListener('pointermove', (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x;
      const dy = e.clientY - drag.y;
      if (!drag.moved && Math.hypot(dx, dy) < 4) return;
      drag.moved = true;
      drag.x = e.clientX;
      drag.y = e.clientY;
      if (drag.pan) {
        const { right, up } = this.#view();
        const scale = (this.distance * 0.8) / c.clientHeight;
        this.target = this.target.map((t, k) => t - right[k] * dx * scale + up[k] * dy * scale);
      } else {
        this.yaw -= dx * 0.01;
        this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.01));
      }
      this.render();
    });
    c.addEventListener('pointerup', (e) => {
      if (drag && !drag.moved && e.button === 0 && this.onPick) {
        const rect = c.getBoundingClientRect();
        const hit = this.pick(e.clientX - rect.left, e.clientY - rect.top);
        if (hit) this.onPick(hit);
        else this.onMiss?.();
      }
      drag = null;
    });
    c.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.distance *= Math.exp(e.deltaY * 0.001);
      this.render();
    }, { passive: false });
  }

  dispose() {
    this.resizer.disconnect();
    for (const name of [...this.layers.keys()]) this.delete(name);
    this.gl.getExtension('WEBGL_lose_context')?.loseContext();
  }
}

/**
 * A numbered marker: a disc with its label (shared by the photo view);
 * `ring` outlines it in black (selected); `suspect`, the residual in pixels
 * of a click the fit flagged, circles it in red and writes it by the label.
 */
export function drawMarker(ctx, { x, y }, { label, color = '#d33', ring = false, cross = false, suspect = null }) {
  const flagged = typeof suspect === 'number';
  ctx.save();
  if (cross) {
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x - 5, y - 5); ctx.lineTo(x + 5, y + 5);
    ctx.moveTo(x + 5, y - 5); ctx.lineTo(x - 5, y + 5);
    ctx.stroke();
  } else {
    ctx.fillStyle = color;
    ctx.strokeStyle = ring ? '#000' : '#fff';
    ctx.lineWidth = ring ? 3 : 1.5;
    ctx.beginPath();
    ctx.arc(x, y, 7, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }
  if (flagged) {
    ctx.strokeStyle = '#e53935';
    ctx.lineWidth = 2.5;
    ctx.beginPath();
    ctx.arc(x, y, 12, 0, 2 * Math.PI);
    ctx.stroke();
  }
  if (label !== undefined) {
    const text = flagged ? `${label} · ${Math.round(suspect)} px` : String(label);
    const offset = flagged ? 12 : 8;
    ctx.font = 'bold 11px sans-serif';
    ctx.fillStyle = '#fff';
    ctx.strokeStyle = '#000';
    ctx.lineWidth = 3;
    ctx.strokeText(text, x + offset, y - offset);
    ctx.fillText(text, x + offset, y - offset);
  }
  ctx.restore();
}
