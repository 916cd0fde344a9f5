// A photo on a 2D canvas with zoom (wheel) and pan (drag), markers in image
// pixels, clicks reported in image pixels, and markers that can be dragged;
// over the photo, a fitted surface seen by its weak-perspective camera
// (semi-transparent, its silhouette drawn on top) and each click's fitted
// point joined to it. Annotate (the preview) and Results (the fit) share it.

import { drawMarker } from './viewer.js';

/** How opaque the fitted surface is over the photo. */
const SURFACE_ALPHA = 0.4;
/** The surface's colour (RGB), shaded by how squarely each triangle faces the camera. */
const SURFACE_RGB = [176, 96, 255];
const SILHOUETTE = '#f3e5ff';
const SHADES = 24;
const FITTED = '#1e88e5';

/**
 * A weak-perspective camera (`{scale: [sx, sy], rotation: rows, translation:
 * [tx, ty]}`, template units to pixels: cameras.json, the preview) applied to
 * point `p`: its pixel, and its depth along the view (R's third row; larger is
 * farther).
 */
export function project(camera, p) {
  const [r0, r1, r2] = camera.rotation;
  return {
    x: camera.scale[0] * (r0[0] * p[0] + r0[1] * p[1] + r0[2] * p[2]) + camera.translation[0],
    y: camera.scale[1] * (r1[0] * p[0] + r1[1] * p[1] + r1[2] * p[2]) + camera.translation[1],
    depth: r2[0] * p[0] + r2[1] * p[1] + r2[2] * p[2],
  };
}

const EDGES = new WeakMap();

/** A triangle mesh's edges, `[a, b, f, g]` each (faces f and g, g = -1 on the boundary), cached per index array. */
function meshEdges(indices) {
  let edges = EDGES.get(indices);
  if (edges) return edges;
  const at = new Map();
  const list = [];
  for (let f = 0; f < indices.length / 3; f++) {
    for (let k = 0; k < 3; k++) {
      const a = indices[3 * f + k];
      const b = indices[3 * f + ((k + 1) % 3)];
      const key = a < b ? a * 4294967296 + b : b * 4294967296 + a;
      const e = at.get(key);
      if (e === undefined) {
        at.set(key, list.length);
        list.push(a, b, f, -1);
      } else list[e + 3] = f;
    }
  }
  edges = Int32Array.from(list);
  EDGES.set(indices, edges);
  return edges;
}

/**
 * What drawing a surface `{positions, indices, camera}` takes, in image
 * pixels: its projected vertices, its triangles from far to near with their
 * shades, and its silhouette (the edges between a triangle facing the
 * camera and one facing away, and the boundary edges) as vertex pairs.
 */
function projectSurface({ positions, indices, camera }) {
  const n = positions.length / 3;
  const xy = new Float64Array(2 * n);
  const depth = new Float64Array(n);
  for (let i = 0; i < n; i++) {
    const p = project(camera, [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]]);
    xy[2 * i] = p.x;
    xy[2 * i + 1] = p.y;
    depth[i] = p.depth;
  }
  const faces = indices.length / 3;
  const facing = new Int8Array(faces);
  const shade = new Uint8Array(faces);
  const far = new Float64Array(faces);
  const view = camera.rotation[2];
  const at = (v, k) => positions[3 * v + k];
  for (let f = 0; f < faces; f++) {
    const [a, b, c] = [indices[3 * f], indices[3 * f + 1], indices[3 * f + 2]];
    const area = (xy[2 * b] - xy[2 * a]) * (xy[2 * c + 1] - xy[2 * a + 1]) - (xy[2 * b + 1] - xy[2 * a + 1]) * (xy[2 * c] - xy[2 * a]);
    facing[f] = area >= 0 ? 1 : -1;
    far[f] = depth[a] + depth[b] + depth[c];
    const u = [0, 1, 2].map((k) => at(b, k) - at(a, k));
    const w = [0, 1, 2].map((k) => at(c, k) - at(a, k));
    const normal = [u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]];
    const toward = Math.abs(normal[0] * view[0] + normal[1] * view[1] + normal[2] * view[2]) / (Math.hypot(...normal) || 1);
    shade[f] = Math.min(SHADES - 1, Math.floor(toward * SHADES));
  }
  const order = Uint32Array.from({ length: faces }, (_, f) => f).sort((f, g) => far[g] - far[f]);
  const edges = meshEdges(indices);
  const silhouette = [];
  for (let e = 0; e < edges.length; e += 4) {
    const [a, b, f, g] = [edges[e], edges[e + 1], edges[e + 2], edges[e + 3]];
    if (g < 0 || facing[f] !== facing[g]) silhouette.push(a, b);
  }
  return { xy, indices, order, shade, silhouette: Uint32Array.from(silhouette) };
}

const shadeStyles = Array.from({ length: SHADES }, (_, s) => {
  const light = 0.35 + (0.65 * (s + 0.5)) / SHADES;
  return `rgb(${SURFACE_RGB.map((c) => Math.round(c * light)).join(', ')})`;
});

export class PhotoView {
  constructor(container) {
    this.canvas = document.createElement('canvas');
    container.classList.add('photo');
    container.append(this.canvas);
    this.image = null;
    this.width = 1;
    this.height = 1;
    this.scale = 1;
    this.offset = [0, 0];
    this.markers = [];
    /** The fitted surface, projected (`projectSurface`), or null. */
    this.surface = null;
    /** Where the surface's triangles are drawn opaque, to be laid over the photo translucent. */
    this.overlay = document.createElement('canvas');
    this.overlayKey = '';
    /** Called with `{x, y}` (image pixels) on a click off the markers. */
    this.onClick = null;
    /** Called with `(marker, {x, y})` when a draggable marker is dropped. */
    this.onMove = null;
    this.#listen();
    this.resizer = new ResizeObserver(() => { this.fit(); });
    this.resizer.observe(container);
  }

  /** Shows `image` (anything drawImage takes), or a blank `width`×`height` sheet. */
  setImage(image, width, height) {
    this.image = image;
    this.width = width;
    this.height = height;
    this.fit();
  }

  fit() {
    this.#resize();
    const { clientWidth: w, clientHeight: h } = this.canvas;
    this.scale = Math.min(w / this.width, h / this.height) || 1;
    this.offset = [(w - this.width * this.scale) / 2, (h - this.height * this.scale) / 2];
    this.render();
  }

  /**
   * Markers `{x, y, label, color, cross, ring, suspect, draggable}` in image
   * pixels; with `fitted` (`{x, y}`), a click's fitted point, drawn as a
   * dot joined to the marker.
   */
  setMarkers(markers) {
    this.markers = markers;
    this.render();
  }

  /** Lays a fitted surface `{positions, indices, camera}` (template units, cameras.json's camera) over the photo, or none. */
  setSurface(surface) {
    this.surface = surface && projectSurface(surface);
    this.overlayKey = '';
    this.render();
  }

  #resize() {
    const ratio = window.devicePixelRatio || 1;
    const c = this.canvas;
    c.width = Math.round(c.clientWidth * ratio);
    c.height = Math.round(c.clientHeight * ratio);
  }

  /** An image pixel in canvas CSS pixels. */
  toCanvas(x, y) {
    return { x: this.offset[0] + x * this.scale, y: this.offset[1] + y * this.scale };
  }

  toImage(x, y) {
    return { x: (x - this.offset[0]) / this.scale, y: (y - this.offset[1]) / this.scale };
  }

  /** An image pixel in the page's client coordinates. */
  clientPoint(x, y) {
    const rect = this.canvas.getBoundingClientRect();
    const p = this.toCanvas(x, y);
    return { x: rect.left + p.x, y: rect.top + p.y };
  }

  render() {
    const c = this.canvas;
    const ctx = c.getContext('2d');
    const ratio = c.width / Math.max(1, c.clientWidth);
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = '#3a3a3a';
    ctx.fillRect(0, 0, c.width, c.height);
    ctx.setTransform(ratio * this.scale, 0, 0, ratio * this.scale, ratio * this.offset[0], ratio * this.offset[1]);
    if (this.image) ctx.drawImage(this.image, 0, 0, this.width, this.height);
    else {
      ctx.fillStyle = '#fff';
      ctx.fillRect(0, 0, this.width, this.height);
    }
    if (this.surface) this.#drawSurface(ctx, ratio);
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    const fitted = this.markers.filter((m) => m.fitted);
    ctx.strokeStyle = '#ffb000';
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    for (const m of fitted) {
      const p = this.toCanvas(m.x, m.y);
      const q = this.toCanvas(m.fitted.x, m.fitted.y);
      ctx.moveTo(p.x, p.y);
      ctx.lineTo(q.x, q.y);
    }
    ctx.stroke();
    for (const m of this.markers) drawMarker(ctx, this.toCanvas(m.x, m.y), m);
    ctx.fillStyle = FITTED;
    ctx.strokeStyle = '#fff';
    ctx.lineWidth = 1;
    for (const m of fitted) {
      const q = this.toCanvas(m.fitted.x, m.fitted.y);
      ctx.beginPath();
      ctx.arc(q.x, q.y, 3.5, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
    }
  }

  /**
   * The surface over the photo: its triangles far to near, opaque, on the
   * overlay canvas (redrawn only when the view changed), laid over the photo
   * translucent, so that layers do not darken each other; its silhouette
   * opaque on top.
   */
  #drawSurface(ctx, ratio) {
    const { xy, indices, order, shade, silhouette } = this.surface;
    const o = this.overlay;
    if (!this.canvas.width || !this.canvas.height) return; // hidden: nothing to lay over
    const key = [this.canvas.width, this.canvas.height, this.scale, ...this.offset].join();
    if (key !== this.overlayKey) {
      this.overlayKey = key;
      o.width = this.canvas.width;
      o.height = this.canvas.height;
      const octx = o.getContext('2d');
      octx.setTransform(ratio * this.scale, 0, 0, ratio * this.scale, ratio * this.offset[0], ratio * this.offset[1]);
      let style = -1;
      for (const f of order) {
        if (shade[f] !== style) {
          style = shade[f];
          octx.fillStyle = shadeStyles[style];
        }
        const [a, b, c] = [indices[3 * f], indices[3 * f + 1], indices[3 * f + 2]];
        octx.beginPath();
        octx.moveTo(xy[2 * a], xy[2 * a + 1]);
        octx.lineTo(xy[2 * b], xy[2 * b + 1]);
        octx.lineTo(xy[2 * c], xy[2 * c + 1]);
        octx.fill();
      }
      // Antialiased neighbours leave their shared edges partly transparent:
      // laying the canvas over itself closes those seams.
      octx.setTransform(1, 0, 0, 1, 0, 0);
      octx.drawImage(o, 0, 0);
      octx.drawImage(o, 0, 0);
    }
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.globalAlpha = SURFACE_ALPHA;
    ctx.drawImage(o, 0, 0);
    ctx.restore();
    ctx.save();
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.strokeStyle = SILHOUETTE;
    ctx.lineWidth = 1.25;
    ctx.beginPath();
    const [ox, oy] = this.offset;
    for (let e = 0; e < silhouette.length; e += 2) {
      const [a, b] = [silhouette[e], silhouette[e + 1]];
      ctx.moveTo(ox + xy[2 * a] * this.scale, oy + xy[2 * a + 1] * this.scale);
      ctx.lineTo(ox + xy[2 * b] * this.scale, oy + xy[2 * b + 1] * this.scale);
    }
    ctx.stroke();
    ctx.restore();
  }

  #markerAt(x, y) {
    return this.markers.find((m) => {
      if (!m.draggable) return false;
      const p = this.toCanvas(m.x, m.y);
      return Math.hypot(p.x - x, p.y - y) < 8;
    });
  }

  #listen() {
    const c = this.canvas;
    let drag = null;
    const local = (e) => {
      const rect = c.getBoundingClientRect();
      return { x: e.clientX - rect.left, y: e.clientY - rect.top };
    };
    c.addEventListener('pointerdown', (e) => {
      c.setPointerCapture(e.pointerId);
      const p = local(e);
      drag = { start: p, last: p, moved: false, marker: this.#markerAt(p.x, p.y) };
    });
    c.addEventListener('pointermove', (e) => {
      if (!drag) return;
      const p = local(e);
      if (!drag.moved && Math.hypot(p.x - drag.start.x, p.y - drag.start.y) < 4) return;
      drag.moved = true;
      if (drag.marker) Object.assign(drag.marker, this.toImage(p.x, p.y));
      else {
        this.offset[0] += p.x - drag.last.x;
        this.offset[1] += p.y - drag.last.y;
      }
      drag.last = p;
      this.render();
    });
    c.addEventListener('pointerup', (e) => {
      if (!drag) return;
      const p = local(e);
      const image = this.toImage(p.x, p.y);
      if (drag.moved && drag.marker) this.onMove?.(drag.marker, image);
      else if (!drag.moved && e.button === 0 && this.onClick) this.onClick(image);
      drag = null;
    });
    c.addEventListener('wheel', (e) => {
      e.preventDefault();
      const p = local(e);
      const factor = Math.exp(-e.deltaY * 0.0015);
      this.offset = [p.x - (p.x - this.offset[0]) * factor, p.y - (p.y - this.offset[1]) * factor];
      this.scale *= factor;
      this.render();
    }, { passive: false });
  }

  dispose() {
    this.resizer.disconnect();
  }
}
