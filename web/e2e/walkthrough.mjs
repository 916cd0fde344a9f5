// The web UI's whole flow in headless Chromium, against a running `fauna
// serve` and a `fauna synth` dataset: upload the template, annotate photos
// by clicking pairs on the template and the photo, run a job while the
// progress view updates, check the results' overlay and 3D view, store a
// prior and inspect it; then fit a set with a deliberately wrong click, see
// it flagged, and fix it into a new set. Along the way, the preview fit that
// Annotate lays over a photo follows a moved click, and Results lays each
// image's fitted mesh over its photo; the charts, progress and times of a
// job, the stiffness legend of Results and Priors, counts and sizes in
// words; forms that check themselves before sending (mode `prior` without a
// prior, a prior without a species, half-finished pairs) and a server error
// shown in words; Annotate's draft kept across leaving the tab and a reload,
// each photo's template view, a question before unsaved work is dropped;
// regions named by what they are, with a colour key, a left/right cue and a
// note on a click beside the mesh; a line of help on every parameter, mode
// and metric; "Download all" as one ZIP; the keyboard; and, on every view,
// axe-core (no serious or critical violations) and the layout at 1280×800
// and 1920×1080. Any console error or page error fails it.
// Used by run.mjs (the test) and screenshots.mjs (docs/screenshots/).

import { chromium } from 'playwright-core';
import { createHash } from 'node:crypto';
import { createRequire } from 'node:module';
import { mkdtempSync, readFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { crc32 } from 'node:zlib';

/** Chromium's flags here: no sandbox (root in a container), no GPU (SwiftShader WebGL), no network chatter. */
const ARGS = [
  '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--disable-background-networking',
  '--disable-component-update', '--no-first-run', '--disable-sync', '--use-angle=swiftshader', '--enable-unsafe-swiftshader',
];

/** Clicks per annotated photo: more than the 6 needed, few enough to be quick. */
const PAIRS_PER_PHOTO = 10;

/** axe-core, injected into the page to check each view. */
const AXE = readFileSync(createRequire(import.meta.url).resolve('axe-core/axe.min.js'), 'utf8');

function readObj(path) {
  const positions = [];
  const faces = [];
  for (const line of readFileSync(path, 'utf8').split('\n')) {
    const [tag, ...rest] = line.trim().split(/\s+/);
    if (tag === 'v') positions.push(rest.map(Number));
    else if (tag === 'f') faces.push(rest.map((r) => Number(r.split('/')[0]) - 1));
  }
  return { positions, faces };
}

/** The files of a ZIP archive of stored (uncompressed) files, read by their local headers: `[{name, bytes, crc}]`. */
function unzip(buffer) {
  const entries = [];
  for (let at = 0; buffer.readUInt32LE(at) === 0x04034b50;) {
    const [crc, size, nameLength, extra] = [buffer.readUInt32LE(at + 14), buffer.readUInt32LE(at + 18), buffer.readUInt16LE(at + 26), buffer.readUInt16LE(at + 28)];
    check(buffer.readUInt16LE(at + 8) === 0, 'the ZIP stores its files');
    const start = at + 30 + nameLength + extra;
    entries.push({ name: buffer.toString('utf8', at + 30, at + 30 + nameLength), bytes: buffer.subarray(start, start + size), crc });
    at = start + size;
  }
  return entries;
}

function check(condition, message) {
  if (!condition) throw new Error(`check failed: ${message}`);
}

/**
 * Pixels of a canvas (WebGL or 2D) that differ from its top-left pixel, and
 * the red, green and blue ones, counted in the page; with `around` (`{x, y,
 * r}`, CSS pixels of the canvas), only those in that square.
 */
const SAMPLE_CANVAS = (canvas, around) => {
  const copy = document.createElement('canvas');
  copy.width = canvas.width;
  copy.height = canvas.height;
  const ctx = copy.getContext('2d');
  ctx.drawImage(canvas, 0, 0);
  const ratio = canvas.width / canvas.clientWidth;
  const [x0, y0, side] = around
    ? [Math.round((around.x - around.r) * ratio), Math.round((around.y - around.r) * ratio), Math.round(2 * around.r * ratio)]
    : [0, 0, null];
  const data = ctx.getImageData(x0, y0, side ?? copy.width, side ?? copy.height).data;
  let differ = 0;
  let red = 0;
  let green = 0;
  let blue = 0;
  for (let i = 0; i < data.length; i += 4) {
    if (Math.abs(data[i] - data[0]) + Math.abs(data[i + 1] - data[1]) + Math.abs(data[i + 2] - data[2]) > 30) differ++;
    if (data[i] > 200 && data[i + 1] < 90 && data[i + 2] < 90) red++;
    if (data[i] < 80 && data[i + 1] > 100 && data[i + 1] < 150 && data[i + 2] < 80) green++;
    if (data[i] < 80 && data[i + 1] > 100 && data[i + 1] < 170 && data[i + 2] > 180) blue++;
  }
  return { differ, red, green, blue, total: data.length / 4 };
};

async function canvasStats(page, selector) {
  return page.locator(selector).first().evaluate(SAMPLE_CANVAS);
}

/**
 * Where image pixels `points` show on the photo view of `window[hook]`
 * (its canvas's CSS pixels), with the red pixels within 16 of each.
 */
async function redAround(page, hook, points) {
  const view = await page.evaluateHandle((name) => window[name].photoView, hook);
  const at = await view.evaluate((v, pts) => pts.map((p) => v.toCanvas(p.x, p.y)), points);
  const canvas = await view.evaluateHandle((v) => v.canvas);
  return Promise.all(at.map(async (p) => ({ ...p, red: (await canvas.evaluate(SAMPLE_CANVAS, { ...p, r: 16 })).red })));
}

/**
 * The surface overlay of the photo view of `window[hook]`, read in the page
 * from the canvas its triangles are drawn on (opaque, before they are laid
 * over the photo): how many of its pixels are drawn, of how many, and how
 * many of `points` (image pixels) are in view and how many of those lie on
 * it; with `keep`, its pixels are kept in the page under that name, and with
 * `against`, `differ` counts the pixels that differ from the ones kept there.
 */
async function overlayPixels(page, hook, { points = [], keep, against } = {}) {
  return page.evaluate(({ hook, points, keep, against }) => {
    const view = window[hook].photoView;
    const o = view.overlay;
    if (!view.surface || !o.width) return { drawn: 0, total: 0, inside: 0, covered: 0, differ: null };
    const data = o.getContext('2d').getImageData(0, 0, o.width, o.height).data;
    let drawn = 0;
    for (let i = 3; i < data.length; i += 4) if (data[i] > 0) drawn++;
    const ratio = o.width / view.canvas.clientWidth;
    const inside = points.map(({ x, y }) => {
      const p = view.toCanvas(x, y);
      return [Math.round(p.x * ratio), Math.round(p.y * ratio)];
    }).filter(([u, v]) => u >= 0 && v >= 0 && u < o.width && v < o.height);
    const covered = inside.filter(([u, v]) => data[4 * (v * o.width + u) + 3] > 0).length;
    let differ = null;
    if (against) {
      const old = window[against];
      differ = 0;
      for (let i = 0; i < data.length; i += 4) {
        if (data[i] !== old[i] || data[i + 1] !== old[i + 1] || data[i + 2] !== old[i + 2] || data[i + 3] !== old[i + 3]) differ++;
      }
    }
    if (keep) window[keep] = data;
    return { drawn, total: data.length / 4, inside: inside.length, covered, differ };
  }, { hook, points, keep, against });
}

/** Annotate's preview status line: its text, state and count of previews, and the clicks of the one shown. */
const previewState = (page) => page.$eval('#preview-status', (s) => ({
  text: s.textContent, state: s.dataset.state, count: Number(s.dataset.count), clicks: Number(s.dataset.clicks),
  refinements: Number(s.dataset.refinements),
}));

/** Waits until the preview of the current photo's `clicks` pairs newer than preview number `after` is shown, and refined. */
async function previewAfter(page, after, clicks) {
  await page.waitForFunction(({ after, clicks }) => {
    const s = document.querySelector('#preview-status');
    return ['done', 'failed'].includes(s.dataset.state) && Number(s.dataset.count) > after && Number(s.dataset.clicks) === clicks;
  }, { after, clicks }, { timeout: 60000 });
  const state = await previewState(page);
  check(state.state === 'done', `the preview succeeded (${state.text})`);
  check(/^preview: [\d.e-]+ s, RMSE [\d.e-]+ px, \d+ suspects?, refined \d+×$/.test(state.text), `the status line reports it (${state.text})`);
  check(state.refinements >= 1, `the preview was refined while the pairs rested (${state.refinements} times)`);
  return state;
}

/**
 * The preview in Annotate, on a photo whose `clicks` (image pixels) are all
 * placed: its surface drawn over the photo under the clicks, each click's
 * fitted point; then a click dragged away (the preview sent with the moved
 * click, the overlay and the status line changed), a preview aborted by a
 * newer one, the drag undone (another preview, the clicks as they were), and
 * the surface following the view's zoom and pan.
 */
async function previewFollowsClicks(page, clicks, { log }) {
  const n = clicks.length;
  const isPreview = (r) => r.method() === 'POST' && new URL(r.url()).pathname.endsWith('/preview');
  const tokens = [];
  const sentToken = (r) => { if (isPreview(r)) tokens.push(r.postDataJSON().token ?? null); };
  page.on('request', sentToken);
  const first = await previewAfter(page, 0, n);
  page.off('request', sentToken);
  const refinements = tokens.filter((t) => t !== null);
  check(refinements.length >= 1 && refinements.every((t) => /^[0-9a-f]{32}$/.test(t)),
    `the refinements were asked for with an answer's token (${JSON.stringify(tokens)})`);
  const shown = await overlayPixels(page, 'faunaAnnotate', { points: clicks, keep: 'e2eOverlay' });
  log(`annotate: preview ${first.count} (${first.text}), ${shown.drawn} of ${shown.total} overlay pixels, ${shown.covered} of ${n} clicks on it`);
  check(shown.drawn > 0.03 * shown.total && shown.drawn > 3000, `the preview's surface is drawn over the photo (${JSON.stringify(shown)})`);
  check(shown.covered >= n - 1, `the surface lies under the clicks (${shown.covered} of ${n})`);
  const fitted = await page.evaluate(() => window.faunaAnnotate.photo().pairs.map((q) => q.fit));
  check(fitted.every((f) => f && Number.isFinite(f.x) && Number.isFinite(f.y)), 'every click has its fitted point');

  // Drag click 1 by 30 CSS pixels: one more preview.
  const marker = () => page.evaluate(() => { const { x, y } = window.faunaAnnotate.photoView.markers[0]; return { x, y }; });
  const before = await marker();
  const drag = async (dx, dy) => {
    const from = await page.evaluate(({ x, y }) => window.faunaAnnotate.photoView.clientPoint(x, y), await marker());
    await page.mouse.move(from.x, from.y);
    await page.mouse.down();
    await page.mouse.move(from.x + dx, from.y + dy, { steps: 6 });
    await page.mouse.up();
  };
  const answered = page.waitForResponse((r) => isPreview(r.request()), { timeout: 60000 });
  await drag(24, -18);
  const response = await answered;
  const sent = response.request().postDataJSON();
  const body = await response.json();
  check(response.status() === 200 && body.clicks.length === n, `the next preview was answered (${response.status()})`);
  check(sent.image.clicks.length === n && Math.hypot(sent.image.clicks[0].x - before.x, sent.image.clicks[0].y - before.y) > 10, 'it sent the moved click');
  const moved = await previewAfter(page, first.count, n);
  const changed = await overlayPixels(page, 'faunaAnnotate', { against: 'e2eOverlay' });
  log(`annotate: after a drag, preview ${moved.count} (${moved.text}), ${changed.differ} overlay pixels changed`);
  check(changed.differ > 100, `the overlay follows the moved click (${changed.differ} pixels changed)`);

  // Undo, its preview held back on the way to the server; another drag before
  // it is answered: the page aborts the held one and shows the newer.
  let held = null;
  const holding = new Promise((resolve) => page.route('**/preview', (route) => { held = route; resolve(); }, { times: 1 }));
  await page.keyboard.press('u');
  await holding;
  const aborted = page.waitForEvent('requestfailed', { predicate: (r) => r === held.request(), timeout: 30000 });
  await drag(-30, 10);
  await aborted;
  await held.abort().catch(() => {}); // the page has dropped it already
  const again = await previewAfter(page, moved.count, n);
  log(`annotate: a preview held back was aborted by the next one, preview ${again.count} (${again.text})`);

  // Undo back to the clicks as they were, and a preview of them.
  await page.keyboard.press('u');
  const undone = await previewAfter(page, again.count, n);
  const back = await marker();
  check(back.x === before.x && back.y === before.y, `undo put the click back (${JSON.stringify({ before, back })})`);
  log(`annotate: after undo, preview ${undone.count} (${undone.text})`);


  // Zoom in on the photo, then pan it: the surface stays under the clicks.
  const box = await page.locator('#annotate-photo canvas').boundingBox();
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.wheel(0, -300);
  const zoomed = await overlayPixels(page, 'faunaAnnotate', { points: clicks });
  check(zoomed.drawn > 1.5 * shown.drawn && zoomed.covered >= zoomed.inside - 1 && zoomed.inside >= n / 2, `the surface follows the zoom (${JSON.stringify({ before: shown, zoomed })})`);
  const pan = async (dx, dy) => {
    await page.mouse.move(box.x + 15, box.y + 15);
    await page.mouse.down();
    await page.mouse.move(box.x + 15 + dx, box.y + 15 + dy, { steps: 4 });
    await page.mouse.up();
  };
  await pan(60, 40);
  const panned = await overlayPixels(page, 'faunaAnnotate', { points: clicks });
  check(panned.covered >= panned.inside - 1 && panned.inside >= n / 2, `the surface follows the pan (${JSON.stringify(panned)})`);
  log(`annotate: zoomed in, ${zoomed.covered} of ${zoomed.inside} clicks in view on the surface; panned, ${panned.covered} of ${panned.inside}`);
  await pan(-60, -40);
  await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
  await page.mouse.wheel(0, 300);
}

/** Counts that read "1 images", "1 clicks"…: every count should agree with its noun. */
const WRONG_PLURAL = /(^|[^\d.])1 (images|clicks|pairs|iterations|tets|vertices|faces|bytes|suspect clicks|suspects)\b/;

async function checkPlurals(page, view) {
  const text = await page.textContent('#view');
  const options = await page.$$eval('#view option', (os) => os.map((o) => o.textContent).join('\n'));
  const wrong = `${text}\n${options}`.match(WRONG_PLURAL);
  check(!wrong, `${view} pluralises its counts (${wrong?.[0]})`);
}

/** axe-core on the view as it is: no serious or critical violations; the rest are logged. */
async function checkAxe(page, view, log) {
  if (!(await page.evaluate(() => Boolean(window.axe)))) await page.addScriptTag({ content: AXE });
  const violations = await page.evaluate(async () => (await window.axe.run(document, { resultTypes: ['violations'] })).violations
    .map((v) => ({ id: v.id, impact: v.impact, nodes: v.nodes.length, first: v.nodes[0]?.target.join(' ') })));
  const bad = violations.filter((v) => v.impact === 'serious' || v.impact === 'critical');
  check(!bad.length, `${view} has no serious or critical accessibility violations (${JSON.stringify(bad)})`);
  log(`${view}: axe-core, 0 serious or critical violations${violations.length ? `, others: ${violations.map((v) => `${v.id} (${v.impact})`).join(', ')}` : ''}`);
}

/**
 * The view at 1280×800 and at 1920×1080: no horizontal scrollbar on the page
 * or its panes, every control of the side column inside it, and the elements
 * of `inView` (selectors) within the window; back to the window it had.
 */
async function checkLayout(page, view, inView = []) {
  const size = page.viewportSize();
  for (const [width, height] of [[1280, 800], [1920, 1080]]) {
    await page.setViewportSize({ width, height });
    const found = await page.evaluate(async (inView) => {
      await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));
      const name = (el) => el.id || el.className || el.tagName.toLowerCase();
      const wide = [document.documentElement, ...document.querySelectorAll('#view, #view .columns, #view .side, #view .stage')]
        .filter((el) => el.scrollWidth > el.clientWidth + 1).map((el) => {
          const right = el.getBoundingClientRect().left + el.clientWidth;
          const over = [...el.querySelectorAll('*')].filter((c) => c.getBoundingClientRect().right > right + 1).map(name);
          return `${name(el)} ${el.scrollWidth} > ${el.clientWidth}: ${over.slice(0, 5).join(', ')}`;
        });
      const side = document.querySelector('#view .side')?.getBoundingClientRect();
      const out = side ? [...document.querySelectorAll('#view .side :is(input, select, button, table)')].filter((el) => {
        const r = el.getBoundingClientRect();
        return r.width && (r.left < side.left - 1 || r.right > side.right + 1);
      }).map((el) => `${name(el)} ${Math.round(el.getBoundingClientRect().right - side.right)} px out`) : [];
      const hidden = inView.filter((selector) => {
        const r = document.querySelector(selector).getBoundingClientRect();
        return !(r.width && r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth);
      });
      return { wide, out, hidden };
    }, inView);
    check(!found.wide.length, `${view} at ${width}×${height} has no horizontal scrollbar (${found.wide.join(', ')})`);
    check(!found.out.length, `${view} at ${width}×${height} keeps its controls inside the side column (${found.out.join(', ')})`);
    check(!found.hidden.length, `${view} at ${width}×${height} shows ${found.hidden.join(', ')} without scrolling`);
  }
  await page.setViewportSize(size);
}

/** A view's checks shared by all: counts in words, accessibility, layout. */
async function checkView(page, view, log, inView = []) {
  await checkPlurals(page, view);
  await checkAxe(page, view, log);
  await checkLayout(page, view, inView);
}

/**
 * Annotate's regions of the synthetic animal named by what they are (from
 * template.obj: the rearmost vertex is the tail's tip, the lowest at the
 * front, left or back-right are paws), and their colour key.
 */
async function checkRegions(page, synthDir) {
  const p = readObj(join(synthDir, 'template.obj')).positions;
  const lowest = (f) => p.reduce((best, q, i) => (f(q) < f(p[best]) ? i : best), 0);
  const vertices = { tip: lowest((q) => q[2]), front: lowest((q) => q[1] - q[2]), left: lowest((q) => q[1] - q[0]), hindRight: lowest((q) => q[1] + q[0] + q[2]) };
  const names = await page.evaluate((vs) => {
    const r = window.faunaAnnotate.regions();
    return Object.fromEntries(Object.entries(vs).map(([k, v]) => [k, r.names[r.label[v]]]));
  }, vertices);
  const say = JSON.stringify(names);
  check(/^tail( tip)?$/.test(names.tip), `the tail's tip is in the tail (${say})`);
  check(/^front (left |right )?leg$/.test(names.front), `a front paw is on a front leg (${say})`);
  check(/left leg$/.test(names.left), `a left paw is on a left leg (${say})`);
  check(names.hindRight === 'hind right leg', `a hind right paw is on the hind right leg (${say})`);
  const key = await page.$$eval('#region-key li', (items) => items.map((li) => ({ text: li.textContent, swatch: li.querySelector('.swatch')?.style.background })));
  const all = await page.evaluate(() => window.faunaAnnotate.regions().names);
  check(key.length === all.length && key.every((k, i) => k.text.startsWith(all[i]) && /^rgb/.test(k.swatch)), `the colour key lists every region with its colour (${JSON.stringify(key)})`);
  return names;
}

/** The state of Annotate that a draft keeps: each photo's pairs, the photo shown, the template's camera. */
const annotateState = (page) => page.evaluate(() => {
  const a = window.faunaAnnotate;
  return JSON.stringify({
    photos: a.photos().map((p) => ({ id: p.id, pairs: p.pairs.map((q) => [q.target?.face, q.target?.bary, q.pixel]) })),
    shown: a.photo()?.id, camera: a.viewer.camera(),
  });
});

/** The template labels that face the camera: "left side", "right side". */
const facingSides = (page) => page.evaluate(() => {
  const { viewer } = window.faunaAnnotate;
  return viewer.labels.filter((l) => viewer.facing(l)).map((l) => l.text).join(', ');
});

/**
 * Tab from `from` (a selector) `count` times: the ids of the elements
 * focused, and whether each showed a focus ring (an outline of 2 px or more).
 */
async function tabOrder(page, from, count) {
  await page.focus(from);
  const seen = [];
  for (let i = 0; i < count; i++) {
    await page.keyboard.press('Tab');
    seen.push(await page.evaluate(() => {
      const el = document.activeElement;
      const style = getComputedStyle(el);
      return { id: el.id || el.textContent.slice(0, 20), ring: style.outlineStyle !== 'none' && parseFloat(style.outlineWidth) >= 2 };
    }));
  }
  return seen;
}

/** The stiffness legend shown: its words and numbers, and its bar's colours. */
const legendOf = (page) => page.$eval('#stiffness-legend', (l) => ({
  text: [...l.children].map((c) => c.textContent).join(' | '),
  gradient: getComputedStyle(l.querySelector('.bar')).backgroundImage,
}));

/**
 * Starts recording, at each change of the Jobs view, the shown job's
 * progress and state in the detail and in its row of the list.
 */
const WATCH_PROGRESS = () => {
  window.e2eProgress = [];
  new MutationObserver(() => {
    const bar = document.querySelector('#job-progress');
    const id = location.hash.match(/job=(\d+)/)?.[1];
    const row = id && document.querySelector(`#job-list tr[data-id="${id}"]`);
    if (!bar || !row) return;
    window.e2eProgress.push({
      detail: `${bar.getAttribute('value')}/${bar.getAttribute('max')} ${document.querySelector('#job-status').textContent}`,
      list: `${row.cells[3].textContent} ${row.cells[2].textContent}`,
    });
  }).observe(document.querySelector('#view'), { subtree: true, childList: true, characterData: true, attributes: true });
};

/**
 * The charts of a job: axis labels in plain numbers, the legend off the plot
 * and inside the canvas, every point in the plot; and, drawn in the page on
 * a canvas of their own, two equal values (and two a millionth apart) as a
 * flat line in the middle of the plot, on a linear and a log axis.
 */
async function checkCharts(page) {
  const layouts = await page.$$eval('.charts canvas', (cs) => cs.map((c) => ({ id: c.id, width: c.clientWidth, height: c.clientHeight, ...JSON.parse(c.dataset.layout) })));
  const flat = await page.evaluate(async () => {
    const { lineChart } = await import('/ui/chart.js');
    const canvas = document.createElement('canvas');
    canvas.style.cssText = 'width: 400px; height: 170px';
    document.body.append(canvas);
    const drawn = [[1.5, 1.5, false], [1.5, 1.5 + 1e-6, false], [16, 16, true], [16, 16.00001, true]].map(([a, b, log]) => {
      lineChart(canvas, 'flat', [{ name: 'max', color: '#000', values: [a, b] }], { log });
      return { id: `flat ${a}, ${b}${log ? ' (log)' : ''}`, width: 400, height: 170, ...JSON.parse(canvas.dataset.layout) };
    });
    canvas.remove();
    return drawn;
  });
  for (const l of [...layouts, ...flat]) {
    const { plot, legend } = l;
    const say = `${l.id}: ${JSON.stringify({ labels: l.labels, plot, legend })}`;
    check(l.labels.length === 3 && l.labels.every((t) => /^-?\d+(\.\d+)?$/.test(t)), `the axis labels are plain numbers (${say})`);
    const apart = legend.x >= plot.x + plot.width || legend.x + legend.width <= plot.x || legend.y >= plot.y + plot.height || legend.y + legend.height <= plot.y;
    check(apart && legend.x + legend.width <= l.width && legend.y + legend.height <= l.height, `the legend is beside the plot, in the canvas (${say})`);
    const inside = l.points.flat().filter(([, y]) => y !== null).every(([x, y]) => x >= plot.x && x <= plot.x + plot.width && y >= plot.y && y <= plot.y + plot.height);
    check(inside, `every point is in the plot (${say})`);
  }
  for (const l of flat) {
    const [[, y0], [, y1]] = l.points[0];
    const middle = l.plot.y + l.plot.height / 2;
    check(Math.abs(y0 - y1) < 1 && Math.abs(y0 - middle) < 1, `two equal values draw flat in the middle (${l.id}: ${y0}, ${y1})`);
  }
  return layouts.map((l) => `${l.id} ${l.labels.join('/')}`).join(', ');
}

/** Counts the page's requests `method path` from now on: `count()` is how many so far, `stop()` stops counting. */
function countRequests(page, method, path) {
  let n = 0;
  const seen = (r) => { if (r.method() === method && new URL(r.url()).pathname === path) n += 1; };
  page.on('request', seen);
  return { count: () => n, stop: () => page.off('request', seen) };
}

/** Presses "Start job" (`press`, a click by default): the body the page sent and the job the server queued. */
async function startJob(page, press = () => page.click('#start-job')) {
  const [response] = await Promise.all([
    page.waitForResponse((r) => r.request().method() === 'POST' && new URL(r.url()).pathname === '/v1/jobs'),
    press(),
  ]);
  return { sent: response.request().postDataJSON(), job: await response.json() };
}

/**
 * Renders "photos" of the synthetic animal: its posed ground-truth mesh
 * projected with the true camera, shaded by facing, as PNG buffers.
 */
async function renderPhotos(page, synthDir, images) {
  const cameras = JSON.parse(readFileSync(join(synthDir, 'cameras_gt.json'), 'utf8'));
  const poses = JSON.parse(readFileSync(join(synthDir, 'gt_map.json'), 'utf8'));
  const photos = [];
  for (const image of images) {
    const camera = cameras.find((c) => c.id === image.id);
    const mesh = readObj(join(synthDir, 'gt', `${poses[image.id]}.obj`));
    const [r0, r1, r2] = camera.rotation;
    const dot = (r, p) => r[0] * p[0] + r[1] * p[1] + r[2] * p[2];
    const projected = mesh.positions.map((p) => [camera.scale[0] * dot(r0, p) + camera.translation[0], camera.scale[1] * dot(r1, p) + camera.translation[1], dot(r2, p)]);
    const triangles = mesh.faces.map((f) => {
      const [a, b, c] = f.map((v) => projected[v]);
      const area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
      return { pts: [a, b, c].map((p) => [p[0], p[1]]), depth: a[2] + b[2] + c[2], area };
    });
    const png = await page.evaluate(({ width, height, triangles }) => {
      const canvas = document.createElement('canvas');
      canvas.width = width;
      canvas.height = height;
      const ctx = canvas.getContext('2d');
      const sky = ctx.createLinearGradient(0, 0, 0, height);
      sky.addColorStop(0, '#b3cde0');
      sky.addColorStop(1, '#6f8f5f');
      ctx.fillStyle = sky;
      ctx.fillRect(0, 0, width, height);
      triangles.sort((a, b) => b.depth - a.depth);
      const biggest = Math.max(...triangles.map((t) => Math.abs(t.area)));
      for (const t of triangles) {
        const shade = Math.round(110 + 110 * Math.sqrt(Math.abs(t.area) / biggest));
        ctx.fillStyle = `rgb(${shade}, ${Math.round(shade * 0.8)}, ${Math.round(shade * 0.6)})`;
        ctx.beginPath();
        t.pts.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
        ctx.closePath();
        ctx.fill();
      }
      return canvas.toDataURL('image/png');
    }, { width: image.width, height: image.height, triangles });
    photos.push({ name: `${image.id}.png`, mimeType: 'image/png', buffer: Buffer.from(png.split(',')[1], 'base64') });
  }
  return photos;
}

/** Drags the template view half a turn around (the viewer turns 0.01 rad per pixel). */
async function orbitHalfTurn(page) {
  const box = await page.locator('#annotate-viewer').boundingBox();
  const y = box.y + box.height * 0.9;
  await page.mouse.move(box.x + box.width / 2 - 157, y);
  await page.mouse.down();
  await page.mouse.move(box.x + box.width / 2 + 157, y, { steps: 10 });
  await page.mouse.up();
}

/** What Results and Annotate say about `n` suspect clicks. */
const suspectCount = (n) => `${n} suspect click${n === 1 ? '' : 's'}`;

/**
 * Robust clicks, fixed in the UI. A copy of `annotations` with one wrong
 * click: of the first image's clicks, the one farthest from their centre,
 * its pixel mirrored through that centre (hundreds of pixels off). A short
 * robust job on it; the click ringed as suspect in Results; "Fix suspect
 * clicks" opens the set in Annotate with it marked; deleting it and saving
 * makes a new set with one click fewer, the old one unchanged.
 */
async function fixWrongClick(page, { url, api, templateId, annotations, photos, expected, log }) {
  const wrong = structuredClone(annotations);
  const image = wrong.images[0];
  const centre = ['x', 'y'].map((a) => image.clicks.reduce((sum, c) => sum + c[a], 0) / image.clicks.length);
  const offCentre = image.clicks.map((c) => Math.hypot(c.x - centre[0], c.y - centre[1]));
  const k = offCentre.indexOf(Math.max(...offCentre));
  const clamp = (v, hi) => Math.min(Math.max(v, 0), hi);
  const moved = { x: clamp(2 * centre[0] - image.clicks[k].x, image.width), y: clamp(2 * centre[1] - image.clicks[k].y, image.height) };
  const distance = Math.hypot(moved.x - image.clicks[k].x, moved.y - image.clicks[k].y);
  check(distance > 200, `the wrong click is far off (${distance.toFixed(0)} px)`);
  Object.assign(image.clicks[k], moved);
  const set = await api(`/v1/templates/${templateId}/annotations?name=e2e-wrong`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(wrong) });
  for (const [i, photo] of photos.entries()) {
    await api(`/v1/templates/${templateId}/annotations/${set.id}/photos/${wrong.images[i].id}`, { method: 'POST', headers: { 'Content-Type': photo.mimeType }, body: photo.buffer });
  }
  const before = await api(`/v1/templates/${templateId}/annotations/${set.id}`);
  // A set of one image, for its label in the Jobs view's list of sets.
  const single = await api(`/v1/templates/${templateId}/annotations?name=e2e-one`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ ...annotations, images: annotations.images.slice(0, 1) }) });
  // And one with a long name, which the Jobs view's list of sets must fit in its column.
  const long = 'e2e, the second afternoon session, every photo of the cat again';
  await api(`/v1/templates/${templateId}/annotations?name=${encodeURIComponent(long)}`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(annotations) });

  log(`robust: click ${k + 1} of ${image.id} moved ${distance.toFixed(0)} px, a short job`);
  await page.goto(`${url}/#/jobs?template=${templateId}&set=${set.id}`);
  await page.waitForFunction((id) => document.querySelector('#job-set')?.value === id, String(set.id));
  const label = await page.textContent(`#job-set option[value="${single.id}"]`);
  check(label === `#${single.id} e2e-one (1 image, ${annotations.images[0].clicks.length} clicks)`, `a set of one image says so (${label})`);
  await checkLayout(page, 'Jobs, with a set of a long name');
  check(await page.isChecked('#param-robust'), 'robust clicks are on by default');
  await page.fill('#param-steps', '2');
  await page.fill('#param-max_iter', '2');
  // From the keyboard: Tab down the form with focus rings, Enter on "Start job".
  const order = await tabOrder(page, '#job-template', 5);
  check(order.map((o) => o.id).join() === 'job-set,job-mode,job-solver,job-prior,param-steps' && order.every((o) => o.ring), `Tab goes down the Jobs form with a focus ring (${JSON.stringify(order)})`);
  const { job } = await startJob(page, async () => { await page.focus('#start-job'); await page.keyboard.press('Enter'); });
  await page.waitForSelector('#job-detail[data-status="succeeded"]', { timeout: 60000 });
  const verdicts = (await api(`/v1/jobs/${job.id}/results/clicks.json`)).images[0].clicks;
  const suspects = verdicts.filter((v) => v.suspect);
  const residuals = verdicts.map((v) => v.residual_px);
  check(verdicts[k].index === k && verdicts[k].suspect, `clicks.json flags the wrong click (${JSON.stringify(verdicts[k])})`);
  check(residuals[k] === Math.max(...residuals), `the wrong click is the farthest off (${residuals[k].toFixed(1)} px)`);
  log(`robust: the wrong click is ${residuals[k].toFixed(0)} px off; ${suspects.length - 1} other suspects in ${image.id} (${suspects.filter((v) => v.index !== k).map((v) => `${v.index + 1}: ${v.residual_px.toFixed(0)} px`).join(', ')})`);

  log('robust: the suspect ring in Results');
  await page.click('#job-results');
  await page.waitForSelector(`#results-viewer[data-ready="${image.id}"]`);
  check((await page.textContent('#result-suspects')) === suspectCount(suspects.length), `Results counts ${suspectCount(suspects.length)}`);
  const rings = await redAround(page, 'faunaResults', verdicts);
  check(rings[k].red > 50, `the wrong click is ringed in red (${rings[k].red} red pixels)`);
  // A trusted click far from every suspect one shows no red.
  const far = (i) => suspects.every((v) => Math.hypot(rings[i].x - rings[v.index].x, rings[i].y - rings[v.index].y) > 45);
  const good = verdicts.findIndex((v, i) => !v.suspect && far(i));
  check(good >= 0 && rings[good].red === 0, `a trusted click has no red ring (${JSON.stringify(rings[good])})`);

  // A second prior under the first one's name: the server's 409, shown in its words, its code only in the tooltip.
  expected.push(409);
  await page.fill('#prior-name', 'e2e');
  const [refused] = await Promise.all([
    page.waitForResponse((r) => r.request().method() === 'POST' && new URL(r.url()).pathname === '/v1/priors'),
    page.press('#prior-name', 'Enter'), // Enter in the name stores
  ]);
  const { error } = await refused.json();
  const shown = page.locator(`.toast.error[title="409 ${error.code}"]`);
  await shown.waitFor();
  const said = await shown.textContent();
  check(refused.status() === 409 && said === error.message && !said.includes('409') && !said.includes(error.code), `the refusal is shown in words (${said})`);
  check(!expected.length, 'the store was refused with 409');
  check(!(await page.isDisabled('#store-prior')), 'a refused store leaves the button usable');
  await shown.click();
  log(`robust: a second prior named e2e: "${said}"`);

  log('robust: fix it in Annotate and save a new set');
  await page.click('#fix-suspects');
  await page.waitForSelector(`#annotate-photo[data-photo="${image.id}"]`);
  check((await page.inputValue('#open-set')) === String(set.id), 'Annotate opened the job\'s set');
  check((await page.locator('#photo-tabs button').count()) === wrong.images.length, 'with all its photos');
  const rows = page.locator('#pair-list tbody tr');
  check((await rows.count()) === image.clicks.length, `with all ${image.clicks.length} clicks of ${image.id}`);
  check((await page.locator('#pair-list .suspect').count()) === suspects.length, 'the pair table marks every suspect click');
  const cell = await rows.nth(k).locator('.suspect').textContent();
  check(cell === `suspect, ${Math.round(residuals[k])} px`, `the wrong click's row says so (${cell})`);
  check((await redAround(page, 'faunaAnnotate', [moved]))[0].red > 50, 'the wrong click is ringed in red on the photo');
  await rows.nth(k).locator('button').click();
  check((await rows.count()) === image.clicks.length - 1, 'the wrong click is deleted');
  // Opening another set now would drop that change: the page asks, and a No keeps it.
  const asked = new Promise((resolve) => page.once('dialog', async (d) => { resolve(d.message()); await d.dismiss(); }));
  await page.selectOption('#open-set', String(single.id));
  const question = await asked;
  check(/^Opening set #\d+ drops your unsaved work: 2 photos and \d+ pairs\. Drop it\?$/.test(question), `opening a set over unsaved work asks first (${question})`);
  check((await rows.count()) === image.clicks.length - 1 && (await page.inputValue('#open-set')) === String(set.id), 'saying no keeps the work and the set it came from');
  log(`robust: "${question}" — no`);
  await page.click('#save-set');
  await page.waitForSelector('#saved-set');
  const fixedId = Number(await page.getAttribute('#saved-set', 'data-set'));
  check(fixedId !== set.id, 'saving made a new set');

  const fixed = await api(`/v1/templates/${templateId}/annotations/${fixedId}`);
  const kept = before.annotations.images.map((im, i) => (i ? im.clicks : im.clicks.filter((_, j) => j !== k)));
  check(fixed.annotations.images.every((im, i) => im.clicks.length === kept[i].length), 'the new set has one click fewer in that image only');
  const same = fixed.annotations.images.every((im, i) => im.clicks.every((c, j) => Math.abs(c.x - kept[i][j].x) < 1e-9 && Math.abs(c.y - kept[i][j].y) < 1e-9));
  check(same, 'the other clicks keep their pixels');
  // The set's vertex clicks came back as the corner of a face holding that vertex.
  const corners = await page.evaluate((images) => {
    const { indices } = window.faunaAnnotate.viewer.layers.get('template').mesh;
    return images.flatMap((im) => im.clicks.map((c) => c.bary.filter((b) => b === 1).length === 1 && indices[3 * c.face + c.bary.indexOf(1)]));
  }, fixed.annotations.images);
  check(corners.every((v, i) => v === kept.flat()[i].vertex), 'vertex clicks were kept as the corner of a face');
  check(JSON.stringify([...fixed.photos].sort()) === JSON.stringify(wrong.images.map((im) => im.id).sort()), 'the new set has the photos');
  const after = await api(`/v1/templates/${templateId}/annotations/${set.id}`);
  check(JSON.stringify(after) === JSON.stringify(before), 'the old set is unchanged');

  // "Open saved set" loads the new one (face + barycentric clicks), with no suspects marked.
  await page.selectOption('#open-set', String(fixedId));
  await page.waitForSelector(`#editing-set:has-text("set #${fixedId}")`);
  check((await rows.count()) === kept[0].length && !(await page.locator('#pair-list .suspect').count()), 'the new set opens without suspect marks');
}

/**
 * Runs the flow, typing `token` into the page's token field when the server
 * needs one; `shot(page, name)` is called on each view (for screenshots).
 * Returns the number of console errors (0 on success); throws on a failed check.
 */
export async function walkthrough(url, synthDir, { token = '', shot = async () => {}, log = console.log } = {}) {
  const profile = mkdtempSync(join(tmpdir(), 'fauna-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    args: ARGS,
    viewport: { width: 1280, height: 800 },
    acceptDownloads: true,
  });
  const errors = [];
  const page = context.pages()[0] || (await context.newPage());
  try {
    // The failed requests the flow asks for (their HTTP statuses): the first
    // page without the token, and saving with a photo not yet annotated.
    const expected = [];
    page.on('console', (m) => {
      if (m.type() !== 'error') return;
      const status = Number((m.text().match(/status of (\d+)/) || [])[1]);
      if (expected.includes(status)) expected.splice(expected.indexOf(status), 1);
      else errors.push(`console: ${m.text()}`);
    });
    page.on('pageerror', (e) => errors.push(`page error: ${e.message}`));
    page.setDefaultTimeout(30000);
    const annotations = JSON.parse(readFileSync(join(synthDir, 'annotations.json'), 'utf8'));
    const images = annotations.images;
    /** A JSON answer of the API, called from here with the token. */
    const api = async (path, init = {}) => {
      const response = await fetch(`${url}${path}`, { ...init, headers: { ...init.headers, ...(token ? { Authorization: `Bearer ${token}` } : {}) } });
      if (!response.ok) throw new Error(`${init.method || 'GET'} ${path}: ${response.status} ${await response.text()}`);
      return response.json();
    };

    log('templates: upload the synthetic template');
    if (token) {
      expected.push(401);
      await page.goto(url);
      await page.waitForSelector('.toast.error:has-text("bearer token")');
      check(!expected.length, 'the page without its token was refused with 401');
      await page.fill('#token', token);
      await page.press('#token', 'Enter');
    } else await page.goto(url);
    await page.fill('#template-tets', '300');
    await page.fill('#template-species', 'synthcat');
    await page.setInputFiles('#mesh-file', join(synthDir, 'template.obj'));
    await page.waitForSelector('#upload-status[data-uploaded]');
    const templateId = await page.getAttribute('#upload-status', 'data-uploaded');
    await page.waitForSelector(`#template-viewer[data-ready="${templateId}"]`);
    check((await canvasStats(page, '#template-viewer canvas')).differ > 1000, 'the template view renders the mesh');
    // Every number of the report says what it means, and what a good value is.
    const reportHelp = await page.$$eval('#view .caption.help', (cs) => cs.map((c) => [c.closest('tr').querySelector('th').textContent, c.textContent]));
    check(reportHelp.length === 2 && reportHelp.every(([name, help]) => help.length > 30 && !help.includes(name)), `the report's numbers are explained (${JSON.stringify(reportHelp)})`);
    check((await page.textContent('#template-tets-help')).includes('1000 to 3000'), 'target tets says what a usual value is');
    await checkView(page, 'Templates', log);
    await shot(page, 'templates');

    log('annotate: photos and click pairs');
    await page.goto(`${url}/#/annotate?template=${templateId}`);
    await page.waitForSelector(`#annotate-viewer[data-ready="${templateId}"]`);
    check(await page.isVisible('#photo-placeholder'), 'before a photo is added the photo pane says how to add one');
    const regionNames = await checkRegions(page, synthDir);
    log(`annotate: regions ${JSON.stringify(regionNames)}`);
    const photos = await renderPhotos(page, synthDir, images);
    await page.setInputFiles('#photo-file', photos);
    await page.waitForFunction((n) => window.faunaAnnotate?.photos().length === n && document.querySelector('#annotate-photo').dataset.photo, images.length);
    check((await page.getAttribute('#annotate-photo', 'data-photo')) === images[0].id && !(await page.isVisible('#photo-placeholder')), 'adding photos opens the first of them');
    const cameras = {};
    for (const image of images) {
      await page.waitForSelector(`#annotate-photo[data-photo="${image.id}"]`);
      const status = await page.textContent('#preview-status');
      check(status === 'preview needs 6 pairs', `a photo without pairs has no preview (${status})`);
      // Template points the camera sees (a pick there lands next to the vertex), where they show now.
      const visible = (k) => page.evaluate(({ vertex }) => {
        const { viewer } = window.faunaAnnotate;
        const mesh = viewer.layers.get('template').mesh;
        const rect = viewer.canvas.getBoundingClientRect();
        const p = [0, 1, 2].map((a) => mesh.positions[3 * vertex + a]);
        const s = viewer.clientPoint(p);
        const inside = s.x > rect.left + 10 && s.x < rect.right - 10 && s.y > rect.top + 10 && s.y < rect.bottom - 10;
        // Not on an outline: picks half a pixel around it land there too.
        const near = (dx, dy) => {
          const hit = viewer.pick(s.x - rect.left + dx, s.y - rect.top + dy);
          return hit && Math.hypot(...hit.point.map((v, a) => v - p[a])) < 0.03;
        };
        return inside && [[0, 0], [0.5, 0], [-0.5, 0], [0, 0.5], [0, -0.5]].every(([dx, dy]) => near(dx, dy)) ? s : null;
      }, image.clicks[k]);
      if (image === images[0]) {
        // A click beside the animal: a note says so, and no pair is made.
        const box = await page.locator('#annotate-viewer').boundingBox();
        await page.mouse.click(box.x + 6, box.y + 6);
        const miss = await page.textContent('#template-miss');
        check(miss.startsWith('That click missed the template') && !(await page.locator('#pair-list tbody tr').count()), `a click beside the template says so (${miss})`);
      }
      let pairs = 0;
      const used = new Set();
      const placed = [];
      for (const side of [0, 1]) {
        // The viewer starts on the animal's left (+x); half a turn shows its right.
        if (side) await orbitHalfTurn(page);
        if (image === images[0]) check((await facingSides(page)) === (side ? 'right side' : 'left side'), `the template says which side is shown (${await facingSides(page)})`);
        for (const [k, c] of image.clicks.entries()) {
        if (pairs === PAIRS_PER_PHOTO) break;
        if (used.has(k) || !(await visible(k))) continue;
        used.add(k);
        placed.push({ x: c.x, y: c.y });
        // Either order: template first for even pairs, photo first for odd ones.
        const clickTemplate = async () => { const s = await visible(k); await page.mouse.click(s.x, s.y); };
        const clickPhoto = async () => {
          const s = await page.evaluate(({ x, y }) => window.faunaAnnotate.photoView.clientPoint(x, y), c);
          await page.mouse.click(s.x, s.y);
        };
        for (const click of pairs % 2 ? [clickPhoto, clickTemplate] : [clickTemplate, clickPhoto]) await click();
        pairs += 1;
        }
      }
      check(pairs === PAIRS_PER_PHOTO, `${image.id}: ${PAIRS_PER_PHOTO} synthetic clicks are visible in the template view`);
      await page.waitForFunction((n) => document.querySelector('#pair-counter').textContent.startsWith(`${n} pairs`), PAIRS_PER_PHOTO);
      check((await page.textContent('#template-miss')) === '', 'the note on a missed click goes with the next pick');
      // The pair table names each point's region, the key ticks the regions clicked.
      const cells = await page.$$eval('#pair-list tbody tr', (rows) => rows.map((r) => r.cells[1].textContent));
      const named = await page.evaluate(() => window.faunaAnnotate.regions().names);
      check(cells.length === PAIRS_PER_PHOTO && cells.every((c) => named.includes(c)), `the pair table names the regions (${cells.join(', ')})`);
      const key = await page.$$eval('#region-key li', (items) => items.map((li) => [li.className, li.textContent]));
      check(key.every(([done, text]) => (done === 'done') === text.endsWith(' ✓')) && key.filter(([done]) => done).length === new Set(cells).size, `the key ticks the regions with pairs (${JSON.stringify(key)})`);
      if (image === images[0]) {
        await previewFollowsClicks(page, placed, { log });
        await shot(page, 'annotate');
        // A template point without its pixel: Save lists it in words and sends nothing; once it is deleted, Save sends.
        const posts = countRequests(page, 'POST', `/v1/templates/${templateId}/annotations`);
        let spare = null;
        for (const k of image.clicks.keys()) if (!used.has(k) && (spare = await visible(k))) break;
        check(spare, 'a template point is left to click');
        await page.mouse.click(spare.x, spare.y);
        await page.waitForFunction((n) => document.querySelectorAll('#pair-list tbody tr').length === n, PAIRS_PER_PHOTO + 1);
        const open = await page.textContent(`#pair-list tbody tr:nth-child(${PAIRS_PER_PHOTO + 1}) td:nth-child(3)`);
        check(open === '— (click the photo)', `the half-finished pair says in words what it lacks (${open})`);
        await page.click('#save-set');
        const half = await page.textContent('#half-pairs');
        check(new RegExp(`${image.id}, pair ${PAIRS_PER_PHOTO + 1}: a template point \\([a-z0-9 ]+\\) without its photo pixel`).test(half) && posts.count() === 0, `the half-finished pair is listed and nothing sent (${half})`);
        check((await page.textContent('#save-set')) === 'Save, dropping 1 half-finished pair', 'Save says it would drop it');
        await page.keyboard.press('Delete');
        check((await page.textContent('#save-set')) === 'Save annotation set', 'once it is deleted, Save is plain again');
        // Saving now: the server's 422 names the photo without clicks, and the page shows it in words.
        expected.push(422);
        await page.click('#save-set');
        await page.waitForSelector('#save-result .error');
        check(!expected.length && posts.count() === 1, 'the save was refused with 422');
        posts.stop();
        const refusal = await page.textContent('#save-result .error');
        check(refusal.includes(`${images[1].id}: `) && !/\d+ problems/.test(refusal), `the refusal names the photo in words (${refusal})`);
        const tab = await page.textContent(`#photo-tabs button:nth-child(2)`);
        check(tab.includes('⚠'), `the photo without clicks is marked (${tab})`);
        log(`annotate: a half-finished pair: "${half}"; the refusal: "${refusal}"`);

        // Kept work: leaving Annotate and coming back, then reloading, keep the photos, pairs and template view.
        await page.evaluate(() => window.faunaAnnotate.kept());
        const kept = await annotateState(page);
        await page.click('nav a[data-view="jobs"]');
        await page.waitForSelector('#job-template');
        await page.click('nav a[data-view="annotate"]');
        await page.waitForFunction((n) => window.faunaAnnotate?.photos().length === n && document.querySelector('#annotate-viewer').dataset.ready, images.length);
        check((await annotateState(page)) === kept, `leaving Annotate and coming back keeps the work (${kept.slice(0, 200)}…)`);
        await page.evaluate(() => window.faunaAnnotate.kept());
        await page.reload();
        await page.waitForFunction((n) => window.faunaAnnotate?.photos().length === n && document.querySelector('#annotate-viewer').dataset.ready, images.length);
        check((await annotateState(page)) === kept, 'a reload keeps the work');
        await page.waitForSelector(`#annotate-photo[data-photo="${image.id}"]`);
        log(`annotate: the draft survived leaving the tab and a reload (${PAIRS_PER_PHOTO} pairs, the turned view)`);
      }
      cameras[image.id] = await page.evaluate(() => window.faunaAnnotate.viewer.camera());
      if (image !== images[images.length - 1]) await page.keyboard.press('n');
    }
    // Each photo shows the template as it was last seen with it.
    await page.keyboard.press('p');
    check(JSON.stringify(await page.evaluate(() => window.faunaAnnotate.viewer.camera())) === JSON.stringify(cameras[images[0].id]), 'the first photo brings back its template view');
    await page.keyboard.press('n');
    check(JSON.stringify(await page.evaluate(() => window.faunaAnnotate.viewer.camera())) === JSON.stringify(cameras[images[1].id]), 'the second photo brings back its own');
    check(JSON.stringify(cameras[images[0].id]) !== JSON.stringify(cameras[images[1].id]), 'the two views differ');
    // The keyboard: tab order through the side column with focus rings; Enter selects a pair, Escape lets it go.
    const order = await tabOrder(page, '#annotate-template', 3);
    check(order[0].id === 'open-set' && order[1].id === 'photo-file' && order[2].id.startsWith(images[0].id) && order.every((o) => o.ring), `Tab goes down the side column with a focus ring (${JSON.stringify(order)})`);
    await page.focus('#pair-list tbody tr:nth-child(2)');
    await page.keyboard.press('Enter');
    check((await page.getAttribute('#pair-list tbody tr:nth-child(2)', 'aria-selected')) === 'true', 'Enter selects the focused pair');
    await page.keyboard.press('Escape');
    check((await page.getAttribute('#pair-list tbody tr:nth-child(2)', 'aria-selected')) === 'false', 'Escape lets it go');
    await checkView(page, 'Annotate', log, ['#save-set']);
    await page.fill('#set-name', 'e2e');
    await page.press('#set-name', 'Enter'); // Enter in the name saves
    await page.waitForSelector('#saved-set');
    check(!(await page.textContent('#photo-tabs')).includes('⚠'), 'the saved set has no issues left');
    await checkLayout(page, 'Annotate, saved', ['#save-set', '#saved-set']);
    const setId = await page.getAttribute('#saved-set', 'data-set');

    log('jobs: a short proposed fit');
    await page.click('#save-result a');
    // The jobs view offers the new set.
    await page.waitForFunction((id) => document.querySelector('#job-set')?.value === id, setId);
    // Mode `prior` with no prior chosen: a note next to the field and no request; once valid, Start starts.
    const jobPosts = countRequests(page, 'POST', '/v1/jobs');
    await page.selectOption('#job-mode', 'prior');
    await page.click('#start-job');
    const priorNote = await page.textContent('#job-prior-note');
    check(priorNote.startsWith('Mode prior needs a prior') && (await page.getAttribute('#job-prior', 'aria-invalid')) === 'true', `mode prior without a prior says so next to the field (${priorNote})`);
    await page.selectOption('#job-mode', 'proposed');
    check((await page.textContent('#job-prior-note')) === '', 'the note goes once the mode needs no prior');
    // Each parameter and mode says in a line what it does (not its name again).
    const help = await page.$$eval('#view .param', (ps) => ps.map((p) => [p.querySelector('label').textContent, p.querySelector('.caption').textContent]));
    check(help.length === 8 && help.every(([name, line]) => line.length > 30 && !line.startsWith(name)), `every parameter is explained (${JSON.stringify(help)})`);
    const modes = [];
    for (const m of ['unbounded', 'uniform', 'prior', 'proposed']) {
      await page.selectOption('#job-mode', m);
      modes.push(await page.textContent('#job-mode-help'));
    }
    check(new Set(modes).size === 4 && modes.every((m) => m.length > 30), `every mode is explained (${modes.join(' | ')})`);
    await page.fill('#param-steps', '3');
    await page.fill('#param-max_iter', '3');
    check(await page.isChecked('#param-robust'), 'robust clicks are on by default');
    await page.evaluate(WATCH_PROGRESS);
    const { sent, job } = await startJob(page);
    check(jobPosts.count() === 1, `only the valid form sent a request (${jobPosts.count()} POST /v1/jobs)`);
    jobPosts.stop();
    log(`jobs: mode prior without a prior: "${priorNote}", no request`);
    check(sent.params.robust === true, `the form sent params.robust (${JSON.stringify(sent.params)})`);
    check((await api(`/v1/jobs/${job.id}`)).params.robust === true, 'the job is robust');
    await page.waitForSelector('#job-detail[data-status="succeeded"]', { timeout: 60000 });
    check((await page.locator('#job-detail tbody tr').count()) === 3, 'one progress row per η step');
    check((await page.getAttribute('#job-progress', 'value')) === '3', 'the progress bar is full');
    check((await canvasStats(page, '#chart-energy')).differ > 200, 'the energy chart is drawn');
    check((await canvasStats(page, '#chart-distortion')).differ > 100, 'the distortion chart is drawn');
    log(`jobs: charts ${await checkCharts(page)}`);
    // The list and the detail said the same at every change.
    const seen = await page.evaluate(() => window.e2eProgress);
    const disagree = seen.filter((p) => p.detail !== p.list);
    check(seen.length && !disagree.length, `the job list and the detail agree on progress (${seen.length} changes, ${JSON.stringify(disagree.slice(0, 3))})`);
    // Stop reasons in words; the caption's time is the job's.
    const done = await api(`/v1/jobs/${job.id}`);
    const { records } = await api(`/v1/jobs/${job.id}/progress`);
    const reasons = await page.$$eval('#job-detail tbody tr', (rows) => rows.map((r) => r.cells[3].textContent));
    const words = records.map((r) => (r.stop_reason === 'max_iter' ? 'did not converge (iteration limit)' : r.stop_reason));
    check(JSON.stringify(reasons) === JSON.stringify(words), `the stop reasons are in words (${reasons.join('; ')})`);
    await page.waitForSelector('#job-step:has-text("the job took")');
    const caption = await page.textContent('#job-step');
    const took = Number((caption.match(/the job took ([\d.]+) s$/) || [])[1]);
    const wall = (Date.parse(done.finished_at) - Date.parse(done.started_at)) / 1000;
    const steps = records.reduce((sum, r) => sum + r.seconds, 0);
    check(Math.abs(took - wall) <= 0.006 * wall + 0.001 && took * 1.006 >= steps, `the caption gives the job's time (${caption}; ${wall} s from start to end, ${steps} s in the steps)`);
    check(caption.includes(words[words.length - 1]), `the caption says how the last step stopped (${caption})`);
    log(`jobs: ${seen.length} progress changes agreed; ${caption}`);
    const columns = await page.$$eval('#job-columns dt', (dts) => dts.map((dt) => [dt.textContent, dt.nextElementSibling.textContent]));
    const heads = await page.$$eval('#job-detail thead th', (ths) => ths.map((th) => th.textContent));
    check(JSON.stringify(columns.map(([name]) => name)) === JSON.stringify(heads) && columns.every(([, line]) => line.length > 10), `every column of the progress table is explained (${JSON.stringify(columns)})`);
    check(columns.find(([name]) => name === 'reproj. px')[1].includes('a few pixels is good'), 'the RMSE column says what a good value is');
    await checkView(page, 'Jobs', log);
    await shot(page, 'jobs');

    log('results: 3D view, overlay, toggles, prior');
    await page.click('#job-results');
    await page.waitForSelector(`#results-viewer[data-ready="${images[0].id}"]`);
    check((await canvasStats(page, '#results-viewer canvas')).differ > 1000, 'the fitted mesh renders');
    const overlay = await canvasStats(page, '#results-photo canvas');
    check(overlay.green > 20 && overlay.blue > 20, `the photo shows clicks and their fitted points (${JSON.stringify(overlay)})`);
    const resultClicks = await page.evaluate(() => window.faunaResults.photoView.markers.map(({ x, y }) => ({ x, y })));
    const fittedMesh = await overlayPixels(page, 'faunaResults', { points: resultClicks });
    log(`results: the fitted mesh over the photo, ${fittedMesh.drawn} of ${fittedMesh.total} pixels, ${fittedMesh.covered} of ${resultClicks.length} clicks on it`);
    check(fittedMesh.drawn > 0.03 * fittedMesh.total && fittedMesh.drawn > 3000, `Results lays the fitted mesh over the photo (${JSON.stringify(fittedMesh)})`);
    check(resultClicks.length === PAIRS_PER_PHOTO && fittedMesh.covered >= PAIRS_PER_PHOTO - 1, `the fitted mesh lies under the clicks (${fittedMesh.covered} of ${resultClicks.length})`);
    await page.uncheck('#toggle-surface');
    check((await overlayPixels(page, 'faunaResults')).drawn === 0, 'the fitted mesh can be hidden');
    await page.check('#toggle-surface');
    const flagged = (await api(`/v1/jobs/${job.id}/results/clicks.json`)).images[0].clicks.filter((v) => v.suspect).length;
    check((await page.textContent('#result-suspects')) === suspectCount(flagged), `Results counts the ${suspectCount(flagged)} of clicks.json`);
    await page.check('#toggle-tets');
    await page.check('#toggle-ghost');
    check((await canvasStats(page, '#results-viewer canvas')).differ > 1000, 'the mesh with tets and ghost renders');
    // The mesh is coloured by the legend's map, the server's (its COLOR_0 linearises the same sRGB).
    const colours = await page.evaluate(async (jobId) => {
      const [{ heatColors }, { getBytes }, { parseGlb }] = await Promise.all(['heat', 'api', 'glb'].map((m) => import(`/ui/${m}.js`)));
      const glb = parseGlb(await getBytes(`/v1/jobs/${jobId}/results/stiffness.glb`));
      const shown = window.faunaResults.viewer.layers.get('deformed').mesh.colors;
      const ours = heatColors(glb.stiffness);
      const linear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);
      let server = 0;
      let mesh = 0;
      ours.forEach((c, i) => { server = Math.max(server, Math.abs(linear(c) - glb.colors[i])); mesh = Math.max(mesh, Math.abs(c - shown[i])); });
      return { server, mesh, n: ours.length / 3 };
    }, job.id);
    check(colours.n > 100 && colours.server < 1e-3 && colours.mesh === 0, `Results colours the mesh with the server's map (${JSON.stringify(colours)})`);
    const resultsLegend = await legendOf(page);
    check(/^stiff \(rigid\) \| soft \(bends\) \|  \| 0 \| [\d.]+ \| [\d.]+ \| s per vertex, log scale$/.test(resultsLegend.text), `the legend says which end is stiff and which soft (${resultsLegend.text})`);
    const index = await api(`/v1/jobs/${job.id}/results`);
    const sizes = await page.$$eval('#downloads button', (bs) => bs.map((b) => b.textContent));
    check(sizes.length === index.files.length && index.files.every((f, i) => {
      const [, name, number, unit] = sizes[i].match(/^(\S+) \(([\d.]+) (bytes?|kB|MB)\)$/) || [];
      const [want, scale] = f.bytes < 1e3 ? [f.bytes === 1 ? 'byte' : 'bytes', 1] : f.bytes < 1e6 ? ['kB', 1e3] : ['MB', 1e6];
      return name === f.name && unit === want && Math.abs(Number(number) * scale - f.bytes) <= 0.005 * f.bytes;
    }), `the downloads say their sizes in kB and MB (${sizes.join(', ')})`);
    const described = await page.$$eval('#downloads tr', (rows) => rows.map((r) => r.cells[1].textContent));
    check(described.every((d) => d.length > 10), `every download says what it holds (${described.join('; ')})`);
    // "Download all": one ZIP holding every file as the index lists it.
    const [archive] = await Promise.all([page.waitForEvent('download'), page.click('#download-all')]);
    const entries = unzip(readFileSync(await archive.path()));
    const same = entries.length === index.files.length && index.files.every((f, i) => entries[i].name === f.name && entries[i].bytes.length === f.bytes
      && createHash('sha256').update(entries[i].bytes).digest('hex') === f.sha256 && entries[i].crc === crc32(entries[i].bytes));
    check(archive.suggestedFilename() === `fauna-job-${job.id}.zip` && same, `"Download all" saves one ZIP of every file (${archive.suggestedFilename()}: ${entries.map((e) => `${e.name} ${e.bytes.length}`).join(', ')})`);
    const rmseLine = await page.textContent('#result-rmse');
    check(/^reprojection RMSE [\d.]+ px: .*A few pixels is a close fit/.test(rmseLine), `the RMSE says what a good value is (${rmseLine})`);
    await checkView(page, 'Results', log);
    await shot(page, 'results');
    await page.uncheck('#toggle-tets');
    await page.uncheck('#toggle-ghost');
    // Store as prior: the species comes from the template; without one, a note and no request;
    // a double click stores it once, and the button says so.
    check((await page.inputValue('#prior-species')) === 'synthcat', 'the species is prefilled from the template');
    const priorPosts = countRequests(page, 'POST', '/v1/priors');
    await page.fill('#prior-species', ' ');
    await page.fill('#prior-name', 'e2e');
    await page.click('#store-prior');
    const speciesNote = await page.textContent('#prior-species-note');
    check(speciesNote === 'Say which species this prior is for.' && (await page.getAttribute('#prior-species', 'aria-invalid')) === 'true', `an empty species says so next to the field (${speciesNote})`);
    await page.fill('#prior-species', 'synthcat');
    await page.dblclick('#store-prior');
    await page.waitForSelector('#stored-prior');
    check((await page.textContent('#prior-species-note')) === '', 'the note goes once the species is given');
    check(await page.isDisabled('#store-prior') && (await page.textContent('#store-prior')) === 'Stored', 'the button is disabled and says stored');
    check(priorPosts.count() === 1, `a double click stored the prior once, the empty species sent nothing (${priorPosts.count()} POST /v1/priors)`);
    // Another name is another prior: the button is back; the stored name again, and it is not.
    await page.fill('#prior-name', 'e2e-2');
    check(!(await page.isDisabled('#store-prior')) && (await page.textContent('#store-prior')) === 'Store as prior', 'a new name re-enables the button');
    await page.fill('#prior-name', 'e2e');
    check(await page.isDisabled('#store-prior') && (await page.textContent('#store-prior')) === 'Stored', 'the stored name disables it again');
    priorPosts.stop();
    log(`results: an empty species: "${speciesNote}", no request; a double click stored one prior`);

    log('priors: list and inspect');
    await page.click('#prior-result a');
    await page.waitForSelector('#prior-viewer[data-ready]');
    check((await page.locator('#prior-list tbody tr').count()) === 1, 'the prior is listed');
    check((await canvasStats(page, '#prior-viewer canvas')).differ > 1000, 'the prior renders on the template');
    const priorsLegend = await legendOf(page);
    check(JSON.stringify(priorsLegend) === JSON.stringify(resultsLegend), `Priors' legend is Results' (${JSON.stringify({ priorsLegend, resultsLegend })})`);
    const priorHelp = await page.$$eval('#view .caption.help', (cs) => cs.map((c) => [c.closest('tr').querySelector('th').textContent, c.textContent]));
    check(priorHelp.map(([name]) => name).join() === 'ε,s per tet' && priorHelp.every(([, help]) => help.length > 30), `the prior's numbers are explained (${JSON.stringify(priorHelp)})`);
    await checkView(page, 'Priors', log);
    await shot(page, 'priors');

    await fixWrongClick(page, { url, api, templateId, annotations, photos, expected, log });
  } catch (e) {
    // A picture of the page as it failed, when asked for.
    if (process.env.FAUNA_E2E_FAILURE_SCREENSHOT) await page.screenshot({ path: process.env.FAUNA_E2E_FAILURE_SCREENSHOT });
    for (const error of errors) log(error);
    throw e;
  } finally {
    await context.close();
    rmSync(profile, { recursive: true, force: true });
  }
  for (const e of errors) log(e);
  return errors.length;
}
