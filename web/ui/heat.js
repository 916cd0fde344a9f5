// The stiffness colour map of src/fit/output.rs (`heat_colors`), from the
// stops the server serves as heat-stops.js: s on a log scale with a floor,
// blue (s = 0: stiff, rigid) through grey to red (the largest s: soft, it
// bends), interpolated in sRGB; and its legend.

import { h, plain } from './dom.js';
import { FLOOR, STOPS } from './heat-stops.js';

/** The sRGB colour (0..1) of t ∈ [0, 1]. */
function color(t) {
  const x = Math.min(Math.max(t, 0), 1) * (STOPS.length - 1);
  const k = Math.min(Math.floor(x), STOPS.length - 2);
  const f = x - k;
  return [0, 1, 2].map((c) => (STOPS[k][c] + f * (STOPS[k + 1][c] - STOPS[k][c])) / 255);
}

/** Per-vertex sRGB (flat, 0..1) for stiffness values, the map of the server's COLOR_0 before it linearises it. */
export function heatColors(values) {
  const top = values.reduce((a, b) => Math.max(a, b), 0);
  const scale = Math.log(1 + top / FLOOR);
  const out = new Float32Array(values.length * 3);
  values.forEach((v, i) => out.set(color(scale > 0 ? Math.log(1 + Math.max(v, 0) / FLOOR) / scale : 0), 3 * i));
  return out;
}

/** A colour bar from 0 (stiff) to `max` (soft), the value at its middle under it. */
export function heatLegend(max) {
  const stops = STOPS.map((c, k) => `rgb(${c.join(', ')}) ${(100 * k) / (STOPS.length - 1)}%`).join(', ');
  const middle = FLOOR * ((1 + max / FLOOR) ** 0.5 - 1);
  return h('div', { class: 'legend', id: 'stiffness-legend' },
    h('span', {}, 'stiff (rigid)'), h('span', { class: 'end' }, 'soft (bends)'),
    h('span', { class: 'bar', style: `background: linear-gradient(to right, ${stops})` }),
    h('span', {}, '0'), h('span', { class: 'middle' }, plain(middle)), h('span', { class: 'end' }, plain(max)),
    h('span', { class: 'muted scale' }, 's per vertex, log scale'));
}
