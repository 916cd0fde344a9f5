// Annotate: photos on one side (zoom/pan), the template in 3D on the other;
// click a template point (ray–triangle picking → face + barycentric) and the
// matching photo pixel, in either order, to make a numbered pair. Once a
// photo has enough pairs, each change asks the server for a preview fit
// (debounced; a newer one aborts the one in flight) and lays its surface and
// fitted points over the photo.
// A saved set can be opened for editing (`?set=`), with the suspect clicks
// of a job on it ringed (`&job=`). Saving posts annotations.json to the
// template as a new set, then the photos into it.

import { ApiError, all, get, getBytes, request } from './api.js';
import { fmt, guard, h, hashParams, options, plural, setLabel, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { PhotoView } from './photo.js';
import { kmeans, regionColors, regionNames } from './regions.js';
import { Viewer, clickPoint } from './viewer.js';

/** The server's minimum (annotations::MIN_CLICKS): the camera has up to 8 unknowns. */
const MIN_PAIRS = 6;
const REGIONS = 8;
/** How long the pairs must rest before a preview is asked for. */
const PREVIEW_DELAY_MS = 250;

const imageId = (fileName) => fileName.replace(/\.[^.]+$/, '').replace(/[^A-Za-z0-9._-]+/g, '-') || 'photo';

/** A photo file or blob as a decoded image; the caller revokes its object URL. */
async function decode(blob) {
  const image = new Image();
  image.src = URL.createObjectURL(blob);
  await image.decode();
  return image;
}

/** Whether a pair is a click the fit flagged (`suspect`: its residual in pixels). */
const isSuspect = (pair) => typeof pair.suspect === 'number';

/** A preview's `surface` (base64 of little-endian float32 x, y, z per vertex) as positions. */
function decodeSurface({ vertices, positions }) {
  const bytes = Uint8Array.from(atob(positions), (c) => c.charCodeAt(0));
  if (bytes.length !== 12 * vertices) throw new Error(`the preview's surface has ${bytes.length} bytes for ${vertices} vertices`);
  const view = new DataView(bytes.buffer);
  return Float32Array.from({ length: 3 * vertices }, (_, i) => view.getFloat32(4 * i, true));
}

/** What went wrong with a preview, in words. */
function inWords(e, pairs, all) {
  if (!(e instanceof ApiError)) return e instanceof TypeError ? 'the server could not be reached' : e.message || String(e);
  const issue = e.details?.issues?.[0];
  if (!issue) return e.message;
  const at = Number.isInteger(issue.click) ? `pair ${all.indexOf(pairs[issue.click]) + 1}: ` : '';
  return `${at}${issue.message}`;
}

export async function mount(root) {
  const templateSelect = h('select', { id: 'annotate-template' });
  const setSelect = h('select', { id: 'open-set' });
  const editing = h('div', { class: 'caption', id: 'editing-set' });
  const fileInput = h('input', { type: 'file', accept: 'image/png,image/jpeg,image/webp', multiple: true, id: 'photo-file' });
  const drop = h('div', { class: 'drop', id: 'photo-drop' }, 'Drop photos here or ', fileInput);
  const tabs = h('div', { class: 'tabs', id: 'photo-tabs' });
  const counter = h('div', { id: 'pair-counter' });
  const previewStatus = h('span', { id: 'preview-status', dataset: { state: 'idle', count: '0' } });
  const showSurface = h('input', { type: 'checkbox', id: 'preview-surface', checked: true });
  const hint = h('div', { class: 'caption', id: 'region-hint' });
  const pairRows = h('tbody');
  const setName = h('input', { id: 'set-name', placeholder: 'set name', size: 16 });
  const saveButton = h('button', { class: 'primary', id: 'save-set' }, 'Save annotation set');
  const saved = h('div', { id: 'save-result' });
  const templatePane = h('div', { id: 'annotate-viewer' });
  const photoPane = h('div', { id: 'annotate-photo' });
  const templateCaption = h('div', { class: 'caption' }, 'Template: drag to orbit, right/shift-drag to pan, wheel to zoom, click to place a point.');
  const photoCaption = h('div', { class: 'caption' }, 'Photo: drag to pan, wheel to zoom, click to place a pixel, drag a marker to move it.');
  root.append(h('div', { class: 'columns' },
    h('div', { class: 'side' },
      h('h2', {}, 'Annotate'),
      h('div', { class: 'panel' }, h('label', {}, 'Template', templateSelect), h('label', {}, 'Set', setSelect), editing, drop, tabs, counter, hint),
      h('table', { class: 'pairs', id: 'pair-list' }, h('thead', {}, h('tr', {}, h('th', {}, '#'), h('th', {}, 'template'), h('th', {}, 'pixel'), h('th', {}, 'region'), h('th', {}))), pairRows),
      h('p', { class: 'caption' },
        h('span', { class: 'kbd' }, 'n'), '/', h('span', { class: 'kbd' }, 'p'), ' next/previous photo, ',
        h('span', { class: 'kbd' }, 'u'), ' or ', h('span', { class: 'kbd' }, 'Ctrl+Z'), ' undo, ',
        h('span', { class: 'kbd' }, 'Delete'), ' delete the selected (or last) pair, ',
        h('span', { class: 'kbd' }, 'Esc'), ' deselect. Select a pair, then click to move its point.'),
      h('div', { class: 'panel' }, setName, ' ', saveButton, saved)),
    h('div', { class: 'stage' },
      h('div', {}, templateCaption, templatePane),
      h('div', {}, photoCaption, h('div', { class: 'caption preview' }, h('label', {}, showSurface, 'surface'), previewStatus), photoPane))));

  const viewer = new Viewer(templatePane);
  const photoView = new PhotoView(photoPane);
  let template = null;
  let mesh = null;
  let regions = null;
  const photos = [];
  let current = -1;
  let selected = null;
  const undo = [];
  /** The id of the saved set the photos and pairs were opened from. */
  let openSet = null;
  /** The pending preview's timer (and its photo), the one in flight (`{photo, key, abort}`), the answers so far. */
  let previewTimer = null;
  let due = null;
  let inFlight = null;
  let previewCount = 0;

  const photo = () => photos[current];
  const complete = (p) => p.target && p.pixel;
  const snapshot = () => undo.push({ photo: current, pairs: photo().pairs.map((p) => ({ ...p })) });
  /** Photo `p` as an image of annotations.json: its complete pairs' clicks. */
  const imageOf = (p, pairs = p.pairs.filter(complete)) => ({
    id: p.id, width: p.width, height: p.height,
    clicks: pairs.map((q) => ({ face: q.target.face, bary: q.target.bary, x: q.pixel.x, y: q.pixel.y })),
  });

  function regionOf(target) {
    const corner = target.bary.indexOf(Math.max(...target.bary));
    return regions.label[mesh.indices[3 * target.face + corner]];
  }

  function render() {
    schedulePreview();
    const p = photo();
    tabs.replaceChildren(...photos.map((q, i) => {
      const suspects = q.pairs.filter(isSuspect).length;
      return h('button', {
        class: i === current ? 'active' : '', title: q.error || '', onclick: () => select(i),
      }, `${q.id} (${q.pairs.filter(complete).length})`, suspects ? `, ${suspects} suspect` : '', q.error ? ' ⚠' : '');
    }));
    const pairs = p ? p.pairs : [];
    const done = pairs.filter(complete).length;
    counter.className = done < MIN_PAIRS ? 'warn' : 'ok';
    counter.textContent = p ? `${plural(done, 'pair')}${done < MIN_PAIRS ? ` — at least ${MIN_PAIRS} are needed` : ''}` : 'Add a photo to start.';
    const suspects = pairs.filter(isSuspect).length;
    if (suspects) counter.append(h('div', { class: 'warn', id: 'suspect-count' }, `${plural(suspects, 'suspect click')} (red rings): move or delete them`));
    if (p?.error) counter.append(h('div', { class: 'error' }, p.error));
    if (regions && p) {
      const clicked = new Set(pairs.filter((q) => q.target).map((q) => regionOf(q.target)));
      const missing = regions.names.filter((_, r) => !clicked.has(r));
      hint.textContent = missing.length ? `No clicks yet on: ${missing.join(', ')}` : 'Every body region has a click.';
    } else hint.textContent = '';
    const color = (q, i) => (q.error ? '#c62828' : complete(q) ? '#2e7d32' : i === selected ? '#1e88e5' : '#f57c00');
    pairRows.replaceChildren(...pairs.map((q, i) => h('tr', {
      class: `clickable${i === selected ? ' selected' : ''}`,
      onclick: () => { selected = selected === i ? null : i; render(); },
    },
    h('td', {}, String(i + 1)),
    h('td', {}, q.target ? `face ${q.target.face}` : '—'),
    h('td', {}, q.pixel ? `${q.pixel.x.toFixed(1)}, ${q.pixel.y.toFixed(1)}` : '—',
      isSuspect(q) ? h('div', { class: 'suspect' }, `suspect, ${Math.round(q.suspect)} px`) : null),
    h('td', {}, q.target ? regions.names[regionOf(q.target)] : ''),
    h('td', {}, h('button', { title: 'delete', onclick: (e) => { e.stopPropagation(); deletePair(i); } }, '×')),
    q.error ? h('td', { class: 'err' }, q.error) : null)));
    // Ringed if the job (`suspect`) or the last preview (`fit`) flagged it; moving the click clears both.
    const marker = (q, i) => ({ label: i + 1, color: color(q, i), ring: i === selected, suspect: q.suspect ?? q.fit?.suspect, fitted: q.fit });
    viewer.setMarkers(pairs.flatMap((q, i) => (q.target ? [{ ...marker(q, i), point: q.target.point }] : [])));
    photoView.setMarkers(pairs.flatMap((q, i) => (q.pixel ? [{ ...marker(q, i), ...q.pixel, draggable: true, pair: i }] : [])));
  }

  function select(i) {
    if (!photos.length) return;
    current = (i + photos.length) % photos.length;
    selected = null;
    const p = photo();
    photoView.setImage(p.image, p.width, p.height);
    photoPane.dataset.photo = p.id;
    render();
  }

  /** Puts a template point or a photo pixel into the selected pair, the open pair, or a new one. */
  function place(key, value) {
    if (!photo()) {
      toast('Add a photo first', 'error');
      return;
    }
    snapshot();
    const pairs = photo().pairs;
    const open = pairs.findIndex((q) => !q[key]);
    // A moved click is no longer the one the fit judged.
    if (selected !== null) Object.assign(pairs[selected], { [key]: value, suspect: null, fit: null });
    else if (open >= 0) pairs[open][key] = value;
    else pairs.push({ target: null, pixel: null, [key]: value });
    for (const q of pairs) q.error = null;
    selected = null;
    render();
  }

  function deletePair(i) {
    snapshot();
    photo().pairs.splice(i, 1);
    selected = null;
    render();
  }

  viewer.onPick = (hit) => place('target', { face: hit.face, bary: hit.bary, point: hit.point });
  photoView.onClick = (pixel) => {
    const p = photo();
    if (p && (pixel.x < 0 || pixel.y < 0 || pixel.x > p.width || pixel.y > p.height)) return;
    place('pixel', pixel);
  };
  photoView.onMove = (marker, pixel) => {
    const p = photo();
    snapshot();
    const pair = p.pairs[marker.pair];
    pair.pixel = { x: Math.min(Math.max(pixel.x, 0), p.width), y: Math.min(Math.max(pixel.y, 0), p.height) };
    pair.error = null;
    pair.suspect = null;
    pair.fit = null;
    render();
  };

  async function addPhotos(files) {
    for (const file of files) {
      let id = imageId(file.name);
      while (photos.some((p) => p.id === id)) id += '-2';
      const image = await decode(file);
      photos.push({ id, file, image, width: image.naturalWidth, height: image.naturalHeight, pairs: [], error: null });
    }
    select(photos.length - 1);
  }
  fileInput.addEventListener('change', () => guard(() => addPhotos([...fileInput.files])));
  drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    guard(() => addPhotos([...e.dataTransfer.files].filter((f) => f.type.startsWith('image/'))));
  });

  function onKey(e) {
    if (e.target.closest('input, select, textarea') || !photo()) return;
    if (e.key === 'n' || e.key === 'ArrowRight') select(current + 1);
    else if (e.key === 'p' || e.key === 'ArrowLeft') select(current - 1);
    else if (e.key === 'u' || (e.key === 'z' && (e.ctrlKey || e.metaKey))) {
      const last = undo.pop();
      if (!last) return;
      photos[last.photo].pairs = last.pairs;
      if (last.photo !== current) select(last.photo);
      selected = null;
      render();
    } else if (e.key === 'Delete' || e.key === 'Backspace') {
      const i = selected ?? photo().pairs.length - 1;
      if (i >= 0) deletePair(i);
    } else if (e.key === 'Escape') {
      selected = null;
      render();
    } else return;
    e.preventDefault();
  }
  document.addEventListener('keydown', onKey);

  async function save() {
    if (!photos.length) throw new Error('no photos to save');
    for (const p of photos) { p.error = null; for (const q of p.pairs) q.error = null; }
    // The click index the server reports is the index among complete pairs.
    const sent = photos.map((p) => p.pairs.filter(complete));
    const annotations = { version: 1, images: photos.map((p, i) => imageOf(p, sent[i])) };
    const name = setName.value.trim();
    const path = `/v1/templates/${template.id}/annotations${name ? `?name=${encodeURIComponent(name)}` : ''}`;
    let set;
    try {
      set = await (await request('POST', path, { json: annotations })).json();
    } catch (e) {
      if (e instanceof ApiError && e.status === 422 && e.details?.issues) {
        for (const issue of e.details.issues) {
          const i = photos.findIndex((p) => p.id === issue.image);
          if (i < 0) continue;
          if (issue.click === null || issue.click === undefined) photos[i].error = issue.message;
          else sent[i][issue.click].error = issue.message;
        }
        saved.replaceChildren(h('p', { class: 'error' }, `Not saved: ${e.message}`));
        render();
        return;
      }
      throw e;
    }
    for (const p of photos.filter((q) => q.file)) {
      await request('POST', `/v1/templates/${template.id}/annotations/${set.id}/photos/${encodeURIComponent(p.id)}`, { body: p.file, type: p.file.type });
    }
    await listSets();
    render();
    saved.replaceChildren(h('p', { class: 'ok', id: 'saved-set', dataset: { set: String(set.id) } },
      `Saved set #${set.id}: ${plural(set.images, 'image')}, ${plural(set.clicks, 'click')}. `,
      h('a', { href: `#/jobs?template=${template.id}&set=${set.id}` }, 'Start a job')));
  }
  saveButton.addEventListener('click', () => guard(save));

  async function listSets() {
    const sets = await all(`/v1/templates/${template.id}/annotations`);
    options(setSelect, [['', 'Open saved set…'], ...sets.map((s) => [s.id, setLabel(s)])], openSet ?? '');
  }
  setSelect.addEventListener('change', () => guard(() => setSelect.value && loadSet(setSelect.value)));

  /** The annotator's target for a click of annotations.json: a `vertex` becomes a face with barycentric 1 at that corner. */
  function target(click) {
    let { face, bary } = click;
    if (click.vertex !== undefined) {
      const at = mesh.indices.indexOf(click.vertex);
      if (at < 0) throw new Error(`vertex ${click.vertex} is on no face of the template`);
      face = Math.floor(at / 3);
      bary = [0, 1, 2].map((k) => (k === at % 3 ? 1 : 0));
    }
    return { face, bary, point: clickPoint(mesh, { face, bary }) };
  }

  /** Opens saved set `id` of the template for editing; with `jobId`, marks that job's suspect clicks. */
  async function loadSet(id, jobId) {
    const base = `/v1/templates/${template.id}/annotations/${id}`;
    const [set, verdicts] = await Promise.all([get(base), jobId ? get(`/v1/jobs/${jobId}/results/clicks.json`) : null]);
    const loaded = await Promise.all(set.annotations.images.map(async (image) => {
      const file = set.photos.includes(image.id) ? await (await request('GET', `${base}/photos/${encodeURIComponent(image.id)}`)).blob() : null;
      const picture = file && (await decode(file));
      const fit = verdicts?.images.find((im) => im.id === image.id)?.clicks ?? [];
      return {
        id: image.id, file, image: picture, error: null,
        width: image.width ?? picture?.naturalWidth ?? 1000, height: image.height ?? picture?.naturalHeight ?? 1000,
        pairs: image.clicks.map((c, k) => {
          const verdict = fit.find((v) => v.index === k);
          return { target: target(c), pixel: { x: c.x, y: c.y }, suspect: verdict?.suspect ? verdict.residual_px : null };
        }),
      };
    }));
    for (const p of photos) if (p.image) URL.revokeObjectURL(p.image.src);
    photos.splice(0, photos.length, ...loaded);
    undo.length = 0;
    openSet = set.id;
    setSelect.value = String(set.id);
    editing.textContent = `Editing a copy of set #${set.id}: saving makes a new set and leaves #${set.id} as it is.`;
    setName.value = `${set.name ?? `set ${set.id}`}, edited`;
    saved.replaceChildren();
    select(Math.max(0, photos.findIndex((p) => p.pairs.some(isSuspect))));
  }

  /** The current photo's last preview over it (laid anew only when it changed), and its status line. */
  let shown = null;
  function showPreview() {
    const v = photo()?.preview;
    const surface = v?.surface && showSurface.checked ? v : null;
    if (surface !== shown) {
      shown = surface;
      photoView.setSurface(surface && { positions: v.surface, indices: mesh.indices, camera: v.camera });
    }
    const busy = inFlight?.photo === photo();
    previewStatus.textContent = busy ? (v?.surface ? `${v.status} (updating…)` : 'preview: fitting…') : v?.status ?? '';
    previewStatus.title = v?.detail ?? '';
    previewStatus.className = v?.failed && !busy ? 'error' : '';
    // For the e2e test: `due` (waiting for the pairs to rest), `busy`, `done`, `failed` or `idle`; the clicks it had.
    previewStatus.dataset.state = due === photo() ? 'due' : busy ? 'busy' : v?.state ?? 'idle';
    previewStatus.dataset.clicks = String(v?.clicks ?? 0);
  }
  showSurface.addEventListener('change', showPreview);

  function stopPreview() {
    clearTimeout(previewTimer);
    due = null;
    inFlight?.abort.abort();
    inFlight = null;
  }

  /**
   * After any change: a preview of the current photo in PREVIEW_DELAY_MS if
   * it has enough pairs and they are not the ones of its last preview (or of
   * the one in flight); with too few, none, and the last one put away. One
   * in flight goes on until a newer one is due, unless it is stale already.
   */
  function schedulePreview() {
    clearTimeout(previewTimer);
    due = null;
    const p = photo();
    if (!p || !mesh) return;
    const pairs = p.pairs.filter(complete);
    if (pairs.length < MIN_PAIRS) {
      if (inFlight?.photo === p) stopPreview();
      for (const q of p.pairs) q.fit = null;
      p.preview = { state: 'idle', status: `preview needs ${MIN_PAIRS} pairs` };
    } else {
      const image = imageOf(p, pairs);
      const key = JSON.stringify(image);
      if (key === p.preview?.key) {
        // Back to the pairs of the preview shown (an undo): the one in flight is stale.
        if (inFlight?.photo === p) stopPreview();
      } else if (key !== inFlight?.key) {
        due = p;
        previewTimer = setTimeout(() => runPreview(p, pairs, image, key), PREVIEW_DELAY_MS);
      }
    }
    showPreview();
  }

  /** Asks for the preview of photo `p` (`image`, its complete `pairs`), aborting the one in flight; shows it if `p` is still shown. */
  async function runPreview(p, pairs, image, key) {
    due = null;
    inFlight?.abort.abort();
    const abort = new AbortController();
    inFlight = { photo: p, key, abort };
    if (p === photo()) showPreview();
    const path = `/v1/templates/${template.id}/preview`;
    let preview;
    try {
      const answer = await (await request('POST', path, { json: { image }, signal: abort.signal })).json();
      const surface = decodeSurface(answer.surface);
      if (surface.length !== mesh.positions.length) throw new Error(`the preview's surface has ${answer.surface.vertices} vertices, the template ${mesh.positions.length / 3}`);
      const suspects = answer.clicks.filter((c) => c.suspect).length;
      preview = {
        key, surface, camera: answer.camera, state: 'done', clicks: answer.clicks.length,
        status: `preview: ${fmt(answer.seconds, 2)} s, RMSE ${fmt(answer.reprojection_rmse_px, 2)} px, ${plural(suspects, 'suspect')}`,
        detail: `${answer.tets} tets, ${answer.prior_id === null ? `bound ${answer.bound}` : `prior #${answer.prior_id}`}`,
      };
      if (abort.signal.aborted) return;
      // A click moved since it was sent waits for the next preview.
      answer.clicks.forEach((c, k) => {
        const q = pairs[k];
        if (q) q.fit = q.pixel.x === c.x && q.pixel.y === c.y ? { x: c.fitted_x, y: c.fitted_y, suspect: c.suspect ? c.residual_px : null } : null;
      });
    } catch (e) {
      if (abort.signal.aborted) return;
      for (const q of pairs) q.fit = null;
      preview = { key, state: 'failed', failed: true, clicks: pairs.length, status: `preview failed: ${inWords(e, pairs, p.pairs)}` };
    }
    inFlight = null;
    preview.count = ++previewCount;
    p.preview = preview;
    previewStatus.dataset.count = String(previewCount);
    if (p === photo()) render();
  }

  async function loadTemplate(id) {
    template = await get(`/v1/templates/${id}`);
    mesh = parseGlb(await getBytes(`/v1/templates/${id}/mesh.glb`));
    const { label, centres } = kmeans(mesh.positions, REGIONS);
    regions = { label, names: regionNames(mesh.positions, centres) };
    viewer.set('template', { ...mesh, colors: regionColors(label, centres.length) }, { pickable: true });
    viewer.frame('template');
    stopPreview();
    for (const p of photos) Object.assign(p, { pairs: [], preview: null });
    undo.length = 0;
    openSet = null;
    editing.textContent = '';
    await listSets();
    templatePane.dataset.ready = String(id);
    render();
  }
  templateSelect.addEventListener('change', () => guard(() => loadTemplate(templateSelect.value)));

  const params = hashParams();
  const templates = await all('/v1/templates');
  const chosen = params.template || templates[templates.length - 1]?.id;
  options(templateSelect, templates.map((t) => [t.id, `#${t.id} ${t.name}`]), chosen);
  if (chosen) {
    await loadTemplate(chosen);
    if (params.set) await loadSet(params.set, params.job);
  } else render();

  // The e2e test and the screenshot script place clicks through these.
  window.faunaAnnotate = { viewer, photoView, photos: () => photos, photo };
  return () => {
    stopPreview();
    document.removeEventListener('keydown', onKey);
    viewer.dispose();
    photoView.dispose();
    for (const p of photos) if (p.image) URL.revokeObjectURL(p.image.src);
    delete window.faunaAnnotate;
  };
}
