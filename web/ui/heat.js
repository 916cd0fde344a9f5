// The stiffness colour map of src/fit/output.rs (`heat_colors`): t on a log
// scale with a floor, blue (soft) → red (stiff); and its legend.

import { fmt, h } from './dom.js';

const FLOOR = 1e-3;
const color = (t) => [t, 0.15 * (1 - Math.abs(2 * t - 1)), 1 - t];
const css = ([r, g, b]) => `rgb(${Math.round(r * 255)}, ${Math.round(g * 255)}, ${Math.round(b * 255)})`;

/** Per-vertex RGB (flat, 0..1) for stiffness values, as fauna writes in COLOR_0. */
export function heatColors(values) {
  const top = values.reduce((a, b) => Math.max(a, b), 0);
  const scale = Math.log(1 + top / FLOOR);
  const out = new Float32Array(values.length * 3);
  values.forEach((v, i) => out.set(color(scale > 0 ? Math.log(1 + Math.max(v, 0) / FLOOR) / scale : 0), 3 * i));
  return out;
}

/** A colour bar from 0 to `max` with the value at its middle. */
export function heatLegend(max) {
  const stops = Array.from({ length: 11 }, (_, i) => css(color(i / 10))).join(', ');
  const middle = FLOOR * ((1 + max / FLOOR) ** 0.5 - 1);
  return h('div', { class: 'legend', id: 'stiffness-legend' },
    'stiffness', h('span', {}, '0'), h('span', { class: 'bar', style: `background: linear-gradient(to right, ${stops})` }),
    h('span', {}, fmt(max)), h('span', { class: 'muted' }, `(log scale, middle ${fmt(middle)})`));
}
