// Body regions of a template: a coarse k-means split of its vertices, named
// as a four-legged animal's parts by where their centres sit in the bounding
// box (+y up, +z forward, +x the animal's left: the axes of fauna's synthetic
// animal, src/synth/skeleton.rs, and of glTF).

/** k-means of `positions` (flat xyz) into `k` regions, seeded by farthest points. */
export function kmeans(positions, k = 8, iterations = 12) {
  const n = positions.length / 3;
  const point = (i) => [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]];
  const dist2 = (a, b) => (a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2;
  const centres = [point(0)];
  const nearest = new Float64Array(n).fill(Infinity);
  while (centres.length < Math.min(k, n)) {
    let far = 0;
    for (let i = 0; i < n; i++) {
      nearest[i] = Math.min(nearest[i], dist2(point(i), centres[centres.length - 1]));
      if (nearest[i] > nearest[far]) far = i;
    }
    centres.push(point(far));
  }
  const label = new Uint16Array(n);
  for (let it = 0; it < iterations; it++) {
    const sums = centres.map(() => [0, 0, 0, 0]);
    for (let i = 0; i < n; i++) {
      const p = point(i);
      let best = 0;
      for (let c = 1; c < centres.length; c++) if (dist2(p, centres[c]) < dist2(p, centres[best])) best = c;
      label[i] = best;
      for (let a = 0; a < 3; a++) sums[best][a] += p[a];
      sums[best][3] += 1;
    }
    sums.forEach((s, c) => { if (s[3]) centres[c] = [s[0] / s[3], s[1] / s[3], s[2] / s[3]]; });
  }
  return { label, centres };
}

/** The bounding box of `positions`: `[lo, hi]`. */
function box(positions) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i++) {
    lo[i % 3] = Math.min(lo[i % 3], positions[i]);
    hi[i % 3] = Math.max(hi[i % 3], positions[i]);
  }
  return [lo, hi];
}

/**
 * The template's body regions, `{label, names}` (a region per vertex, a name
 * per region): `k` k-means regions, each low one (a leg, or a pair of legs)
 * split at the middle of the box's width when it has vertices on both sides,
 * named as a four-legged animal's parts: the low ones are legs (front or
 * hind, left or right), the frontmost high one the head, the rearmost high
 * ones the tail (its tip the farthest), the rest the body (shoulders and
 * chest ahead of the legs' middle, hips and belly behind it). Repeated names
 * are numbered.
 */
export function bodyRegions(positions, k = 8) {
  const [lo, hi] = box(positions);
  /** A point in the box as -1..1 along x (left), y (up) and z (forward). */
  const inBox = (c) => c.map((v, a) => (2 * (v - lo[a])) / (hi[a] - lo[a] || 1) - 1);
  const { label } = kmeans(positions, k);
  const n = positions.length / 3;
  const centresOf = (count) => {
    const sums = Array.from({ length: count }, () => [0, 0, 0, 0]);
    for (let i = 0; i < n; i++) {
      for (let a = 0; a < 3; a++) sums[label[i]][a] += positions[3 * i + a];
      sums[label[i]][3] += 1;
    }
    return sums.map((s) => inBox(s.slice(0, 3).map((v) => v / (s[3] || 1))));
  };
  let t = centresOf(k);
  const low = (c) => c[1] < -0.25;
  // Legs side by side fall in one region: its right half becomes a region of its own.
  let count = k;
  const xMiddle = (lo[0] + hi[0]) / 2;
  const gap = 0.05 * (hi[0] - lo[0]);
  for (let r = 0; r < k; r++) {
    if (!low(t[r])) continue;
    const members = [];
    for (let i = 0; i < n; i++) if (label[i] === r) members.push(i);
    const right = members.filter((i) => positions[3 * i] < xMiddle - gap).length;
    const left = members.filter((i) => positions[3 * i] > xMiddle + gap).length;
    if (Math.min(left, right) < 0.2 * members.length) continue;
    for (const i of members) if (positions[3 * i] < xMiddle) label[i] = count;
    count += 1;
  }
  t = centresOf(count);
  const names = t.map(() => null);
  const side = (c) => (c[0] > 0.15 ? 'left ' : c[0] < -0.15 ? 'right ' : '');
  const legs = t.map((c, i) => i).filter((i) => low(t[i]));
  const mean = (ids, a) => (ids.length ? ids.reduce((sum, i) => sum + t[i][a], 0) / ids.length : 0);
  const spread = (ids, a) => (ids.length ? Math.max(...ids.map((i) => t[i][a])) - Math.min(...ids.map((i) => t[i][a])) : 0);
  const legMiddle = mean(legs, 2);
  for (const i of legs) names[i] = `${spread(legs, 2) < 0.2 ? '' : t[i][2] > legMiddle ? 'front ' : 'hind '}${side(t[i])}leg`;
  const upper = t.map((c, i) => i).filter((i) => !names[i]).sort((a, b) => t[b][2] - t[a][2]);
  if (upper.length > 1 && t[upper[0]][2] > 0.3) names[upper.shift()] = 'head';
  const tail = upper.filter((i) => t[i][2] < -0.4 && t[i][2] < legMiddle - 0.3);
  tail.forEach((i, j) => { names[i] = tail.length === 1 ? 'tail' : j === tail.length - 1 ? 'tail tip' : 'tail base'; });
  const body = upper.filter((i) => !names[i]);
  const bodyMiddle = spread(body, 1) < 0.2 ? -Infinity : mean(body, 1);
  for (const i of body) names[i] = [['belly', 'hips'], ['chest', 'shoulders']][t[i][2] > legMiddle ? 1 : 0][t[i][1] > bodyMiddle ? 1 : 0];
  const numbered = names.map((name, i) => (names.filter((m) => m === name).length > 1 ? `${name} ${names.slice(0, i + 1).filter((m) => m === name).length}` : name));
  return { label, names: numbered };
}

/** Light, distinct tints per region (RGB in 0..1), one a region, for vertex colours and their key. */
export function regionTints(k) {
  return Array.from({ length: k }, (_, c) => {
    const hue = (c / k) * 2 * Math.PI;
    return [0.74 + 0.16 * Math.cos(hue), 0.74 + 0.16 * Math.cos(hue - 2.1), 0.74 + 0.16 * Math.cos(hue + 2.1)];
  });
}

/** Vertex colours (RGB in 0..1), each vertex its region's tint. */
export function regionColors(label, k) {
  const tints = regionTints(k);
  const colors = new Float32Array(label.length * 3);
  label.forEach((c, i) => colors.set(tints[c], 3 * i));
  return colors;
}
