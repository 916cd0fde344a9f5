// A small line chart on a 2D canvas: series of numbers over the η steps, the
// y axis labelled in plain numbers, the legend to the right of the plot.

import { plain } from './dom.js';

/**
 * Draws `series` (`{name, color, values}`) on `canvas`; `log` for a log10 y
 * axis. Its layout (the plot and legend boxes, the axis labels, the points)
 * is kept in `canvas.dataset.layout` as JSON.
 */
export function lineChart(canvas, title, series, { log = false } = {}) {
  const ratio = window.devicePixelRatio || 1;
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  canvas.width = Math.round(w * ratio);
  canvas.height = Math.round(h * ratio);
  const ctx = canvas.getContext('2d');
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, w, h);
  ctx.font = '11px sans-serif';
  ctx.fillStyle = '#333';
  ctx.fillText(title, 6, 12);
  const y = (v) => (log ? Math.log10(Math.max(v, 1e-12)) : v);
  const values = series.flatMap((s) => s.values.filter(Number.isFinite).map(y));
  const steps = Math.max(1, ...series.map((s) => s.values.length));
  canvas.dataset.layout = JSON.stringify({ labels: [] });
  if (!values.length) return;
  let lo = Math.min(...values);
  let hi = Math.max(...values);
  // A flat series in the middle of a range of half a decade, or of a tenth of its size.
  const span = log ? 0.5 : 0.1 * Math.max(Math.abs(lo), Math.abs(hi)) || 1;
  if (hi - lo < span) [lo, hi] = [(lo + hi - span) / 2, (lo + hi + span) / 2];
  const number = (v) => plain(log ? 10 ** v : v);
  const labels = [hi, (lo + hi) / 2, lo].map(number);
  const legendWidth = 22 + Math.max(...series.map((s) => ctx.measureText(s.name).width));
  const left = 8 + Math.max(...labels.map((l) => ctx.measureText(l).width));
  const top = 18;
  const right = w - legendWidth - 14;
  const bottom = h - 16;
  const plot = { x: left, y: top, width: right - left, height: bottom - top };
  const legend = { x: right + 8, y: top, width: legendWidth, height: 6 + 14 * series.length };
  const px = (i) => left + (steps === 1 ? 0.5 : i / (steps - 1)) * (right - left);
  const py = (v) => bottom - ((y(v) - lo) / (hi - lo)) * (bottom - top);
  ctx.strokeStyle = '#bbb';
  ctx.strokeRect(plot.x, plot.y, plot.width, plot.height);
  ctx.strokeStyle = '#eee';
  ctx.beginPath();
  ctx.moveTo(left, (top + bottom) / 2);
  ctx.lineTo(right, (top + bottom) / 2);
  ctx.stroke();
  ctx.fillStyle = '#666';
  ctx.textAlign = 'right';
  labels.forEach((l, k) => ctx.fillText(l, left - 4, top + 4 + (k * (bottom - top)) / 2));
  ctx.textAlign = 'left';
  ctx.fillText(`step 1…${steps}`, left, h - 3);
  const points = series.map((s) => s.values.map((v, i) => [px(i), py(v)]));
  series.forEach((s, k) => {
    ctx.strokeStyle = s.color;
    ctx.fillStyle = s.color;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    points[k].forEach(([u, v], i) => (i ? ctx.lineTo(u, v) : ctx.moveTo(u, v)));
    ctx.stroke();
    points[k].forEach(([u, v]) => ctx.fillRect(u - 2, v - 2, 4, 4));
    const row = legend.y + 12 + 14 * k;
    ctx.fillRect(legend.x + 4, row - 4, 12, 2);
    ctx.fillText(s.name, legend.x + 20, row);
  });
  ctx.strokeStyle = '#ddd';
  ctx.lineWidth = 1;
  ctx.strokeRect(legend.x, legend.y, legend.width, legend.height);
  canvas.setAttribute('role', 'img');
  canvas.setAttribute('aria-label', `${title}: ${series.map((s) => s.name).join(', ')} over steps 1…${steps}, from ${labels[2]} to ${labels[0]}`);
  canvas.dataset.layout = JSON.stringify({ plot, legend, labels, points });
}
