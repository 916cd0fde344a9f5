// A photo on a 2D canvas with zoom (wheel) and pan (drag), markers in image
// pixels, clicks reported in image pixels, and markers that can be dragged.

import { drawMarker } from './viewer.js';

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
    this.lines = [];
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

  /** Markers `{x, y, label, color, cross, ring, draggable}` in image pixels. */
  setMarkers(markers, lines = []) {
    this.markers = markers;
    this.lines = lines;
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
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    ctx.strokeStyle = '#ffb000';
    ctx.lineWidth = 1.5;
    for (const [a, b] of this.lines) {
      const p = this.toCanvas(a.x, a.y);
      const q = this.toCanvas(b.x, b.y);
      ctx.beginPath();
      ctx.moveTo(p.x, p.y);
      ctx.lineTo(q.x, q.y);
      ctx.stroke();
    }
    for (const m of this.markers) drawMarker(ctx, this.toCanvas(m.x, m.y), m);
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
