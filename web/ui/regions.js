// Body regions of a template: a coarse k-means split of its vertices, named
// by where their centres sit in the bounding box (+y up, +z forward, +x left,
// the axes of fauna's synthetic animal and of glTF).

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

const WORDS = [['right', 'left'], ['lower', 'upper'], ['back', 'front']];

/** Names like "upper front left" for region centres within the box of `positions`. */
export function regionNames(positions, centres) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i++) {
    lo[i % 3] = Math.min(lo[i % 3], positions[i]);
    hi[i % 3] = Math.max(hi[i % 3], positions[i]);
  }
  const names = centres.map((c) => {
    const words = [1, 2, 0].flatMap((a) => {
      const t = (2 * (c[a] - lo[a])) / (hi[a] - lo[a] || 1) - 1;
      return Math.abs(t) > 0.3 ? [WORDS[a][t > 0 ? 1 : 0]] : [];
    });
    return words.length ? words.join(' ') : 'middle';
  });
  // Number repeated names so that each region has its own.
  return names.map((name, i) => (names.filter((m) => m === name).length > 1 ? `${name} ${names.slice(0, i + 1).filter((m) => m === name).length}` : name));
}

/** Light, distinct tints per region (RGB in 0..1) for vertex colours. */
export function regionColors(label, k) {
  const tints = Array.from({ length: k }, (_, c) => {
    const hue = (c / k) * 2 * Math.PI;
    return [0.78 + 0.12 * Math.cos(hue), 0.78 + 0.12 * Math.cos(hue - 2.1), 0.78 + 0.12 * Math.cos(hue + 2.1)];
  });
  const colors = new Float32Array(label.length * 3);
  label.forEach((c, i) => colors.set(tints[c], 3 * i));
  return colors;
}
