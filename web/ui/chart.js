// A small line chart on a 2D canvas: series of numbers over the η steps.

/** Draws `series` (`{name, color, values}`) on `canvas`; `log` for a log10 y axis. */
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
  if (!values.length) return;
  let lo = Math.min(...values);
  let hi = Math.max(...values);
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const left = 44;
  const top = 18;
  const right = w - 8;
  const bottom = h - 16;
  const px = (i) => left + (steps === 1 ? 0.5 : i / (steps - 1)) * (right - left);
  const py = (v) => bottom - ((y(v) - lo) / (hi - lo)) * (bottom - top);
  ctx.strokeStyle = '#bbb';
  ctx.strokeRect(left, top, right - left, bottom - top);
  ctx.fillStyle = '#666';
  const label = (v) => (log ? `1e${v.toFixed(1)}` : Number(v.toPrecision(3)).toString());
  ctx.fillText(label(hi), 2, top + 8);
  ctx.fillText(label(lo), 2, bottom);
  ctx.fillText(`step 1…${steps}`, left, h - 3);
  series.forEach((s, k) => {
    ctx.strokeStyle = s.color;
    ctx.fillStyle = s.color;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    s.values.forEach((v, i) => (i ? ctx.lineTo(px(i), py(v)) : ctx.moveTo(px(i), py(v))));
    ctx.stroke();
    s.values.forEach((v, i) => ctx.fillRect(px(i) - 2, py(v) - 2, 4, 4));
    ctx.fillText(s.name, right - 70, top + 12 + 12 * k);
  });
}
