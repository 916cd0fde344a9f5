// Annotate: photos on one side (zoom/pan), the template in 3D on the other;
// click a template point (ray–triangle picking → face + barycentric) and the
// matching photo pixel, in either order, to make a numbered pair. Once a
// photo has enough pairs, each change asks the server for a preview fit
// (debounced; a newer one aborts the one in flight) and lays its surface and
// fitted points over the photo.
// A saved set can be opened for editing (`?set=`), with the suspect clicks
// of a job on it ringed (`&job=`). Saving posts annotations.json to the
// template as a new set, then the photos into it. The work is kept as the
// template's draft in the browser (drafts.js) at every change, each photo
// with its template view; opening a set over unsaved work asks first, and
// pairs a save would drop are listed before it does.

import { ApiError, all, get, getBytes, request } from './api.js';
import { fmt, guard, h, hashParams, options, plural, replaceKeepingFocus, setLabel, toast } from './dom.js';
import { keepPhotos, loadDraft, saveDraft } from './drafts.js';
import { parseGlb } from './glb.js';
import { PhotoView } from './photo.js';
import { bodyRegions, regionColors, regionTints } from './regions.js';
import { Viewer, clickPoint } from './viewer.js';

/** The server's minimum (annotations::MIN_CLICKS): the camera has up to 8 unknowns. */
const MIN_PAIRS = 6;
const REGIONS = 8;
/** How long the pairs must rest before a preview is asked for. */
const PREVIEW_DELAY_MS = 250;
/** While they rest on, the preview is refined (sent again with its token) this many times at most, after this pause each. */
const MAX_REFINEMENTS = 8;
const REFINE_DELAY_MS = 100;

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
  const fileInput = h('input', { type: 'file', accept: 'image/png,image/jpeg,image/webp', multiple: true, id: 'photo-file', 'aria-label': 'Add photos' });
  const drop = h('div', { class: 'drop', id: 'photo-drop' }, 'Drop photos here or ', fileInput);
  const tabs = h('div', { class: 'tabs', id: 'photo-tabs' });
  const counter = h('div', { id: 'pair-counter' });
  const previewStatus = h('span', { id: 'preview-status', dataset: { state: 'idle', count: '0' } });
  const showSurface = h('input', { type: 'checkbox', id: 'preview-surface', checked: true });
  const hint = h('div', { class: 'caption', id: 'region-hint' });
  const regionKey = h('ul', { class: 'region-key', id: 'region-key', 'aria-label': 'body regions: colour on the template, and whether a pair is on it' });
  const pairRows = h('tbody');
  const setName = h('input', { id: 'set-name', placeholder: 'set name', size: 16 });
  const saveButton = h('button', { class: 'primary', id: 'save-set' }, 'Save annotation set');
  const saved = h('div', { id: 'save-result' });
  const templatePane = h('div', { id: 'annotate-viewer' });
  const photoPane = h('div', { id: 'annotate-photo' });
  const templateCaption = h('div', { class: 'caption' }, 'Template: drag to orbit, right/shift-drag to pan, wheel to zoom, click to place a point. "left side" and "right side" are the animal\'s own.');
  const missNote = h('div', { class: 'caption warn', id: 'template-miss', role: 'status' });
  const photoCaption = h('div', { class: 'caption' }, 'Photo: drag to pan, wheel to zoom, click to place a pixel, drag a marker to move it.');
  root.append(h('div', { class: 'columns' },
    h('div', { class: 'side' },
      h('h2', {}, 'Annotate'),
      h('div', { class: 'panel' }, h('label', {}, 'Template', templateSelect), h('label', {}, 'Set', setSelect), editing, drop, tabs, counter, hint, regionKey),
      h('table', { class: 'pairs', id: 'pair-list' }, h('thead', {}, h('tr', {}, h('th', {}, '#'), h('th', {}, 'template region'), h('th', {}, 'photo pixel'), h('th', {}, h('span', { class: 'sr-only' }, 'delete')))), pairRows),
      h('p', { class: 'caption' },
        h('span', { class: 'kbd' }, 'n'), '/', h('span', { class: 'kbd' }, 'p'), ' next/previous photo, ',
        h('span', { class: 'kbd' }, 'u'), ' or ', h('span', { class: 'kbd' }, 'Ctrl+Z'), ' undo, ',
        h('span', { class: 'kbd' }, 'Delete'), ' delete the selected (or last) pair, ',
        h('span', { class: 'kbd' }, 'Esc'), ' deselect. Select a pair (click it, or Tab to it and press ', h('span', { class: 'kbd' }, 'Enter'), '), then click to move its point.'),
      h('div', { class: 'panel save' }, h('label', {}, 'Set name', setName), ' ', saveButton, saved)),
    h('div', { class: 'stage' },
      h('div', {}, templateCaption, missNote, templatePane),
      h('div', {}, photoCaption, h('div', { class: 'caption preview' }, h('label', {}, showSurface, 'surface'), previewStatus), photoPane))));

  const viewer = new Viewer(templatePane);
  const photoView = new PhotoView(photoPane);
  const placeholder = h('div', { class: 'placeholder', id: 'photo-placeholder' }, 'No photo yet: drop photos here, or choose them on the left (PNG, JPEG or WebP).');
  photoPane.append(placeholder);
  let template = null;
  let mesh = null;
  let regions = null;
  const photos = [];
  let current = -1;
  let selected = null;
  const undo = [];
  /** The id of the saved set the photos and pairs were opened from (or last saved as). */
  let openSet = null;
  /** Whether there are changes since the set was opened or saved. */
  let dirty = false;
  /** The draft's last write, how many are under way, and what was last written. */
  let writing = Promise.resolve();
  let writes = 0;
  let written = null;
  /** The half-finished pairs the user agreed to drop (a key of them), by pressing Save again. */
  let dropAgreed = null;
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

  /** The pairs a save would drop, in words: `{key, lines}`. */
  function halfFinished() {
    const lines = photos.flatMap((p) => p.pairs.flatMap((q, k) => (complete(q) ? [] : [
      `${p.id}, pair ${k + 1}: ${q.target ? `a template point (${regions.names[regionOf(q.target)]}) without its photo pixel` : 'a photo pixel without its template point'}`,
    ])));
    return { key: lines.join('\n'), lines };
  }

  /** The work as plain data, for the draft. */
  function draft() {
    if (photo()) photo().view = viewer.camera();
    return {
      dirty, openSet, setName: setName.value, current,
      photos: photos.map((p) => ({
        id: p.id, width: p.width, height: p.height, view: p.view ?? null,
        pairs: p.pairs.map((q) => ({ target: q.target && { face: q.target.face, bary: q.target.bary }, pixel: q.pixel, suspect: q.suspect ?? null })),
      })),
    };
  }

  /** `work` (a promise of drafts.js) with its failure told once: the page goes on without a draft. */
  let warned = false;
  const quietly = (work) => work.catch((e) => {
    if (!warned) toast(`This browser could not keep a draft of your work (${e.message || e}): save it to keep it.`, 'error');
    warned = true;
  });

  /** Writes the draft if it changed (after the write before it). */
  function keep() {
    if (!template) return writing;
    const id = template.id;
    const data = draft();
    const key = JSON.stringify([id, data]);
    if (key === written) return writing;
    written = key;
    writes += 1;
    writing = writing.then(() => quietly(saveDraft(id, data))).finally(() => { writes -= 1; });
    return writing;
  }

  /** After a change of the pairs or photos. */
  function changed() {
    dirty = true;
    render();
  }

  function render() {
    schedulePreview();
    keep();
    const p = photo();
    placeholder.hidden = Boolean(p);
    replaceKeepingFocus(tabs, photos.map((q, i) => {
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
    if (regions) {
      const clicked = new Set(pairs.filter((q) => q.target).map((q) => regionOf(q.target)));
      const tints = regionTints(regions.names.length);
      regionKey.replaceChildren(...regions.names.map((name, r) => h('li', { class: clicked.has(r) ? 'done' : '' },
        h('span', { class: 'swatch', style: `background: rgb(${tints[r].map((c) => Math.round(255 * c)).join(', ')})` }),
        name, clicked.has(r) ? ' ✓' : '')));
    }
    if (dropAgreed !== null && dropAgreed !== halfFinished().key) {
      dropAgreed = null;
      saveButton.textContent = 'Save annotation set';
    }
    const color = (q, i) => (q.error ? '#c62828' : complete(q) ? '#2e7d32' : i === selected ? '#1e88e5' : '#f57c00');
    replaceKeepingFocus(pairRows, pairs.map((q, i) => h('tr', {
      class: `clickable${i === selected ? ' selected' : ''}`, tabindex: '0', 'aria-selected': String(i === selected),
      onclick: () => { selected = selected === i ? null : i; render(); },
      onkeydown: (e) => { if (e.key === 'Enter' || e.key === ' ') { e.preventDefault(); e.stopPropagation(); selected = selected === i ? null : i; render(); } },
    },
    h('td', {}, String(i + 1)),
    h('td', { title: q.target ? `face ${q.target.face}` : undefined }, q.target ? regions.names[regionOf(q.target)] : '— (click the template)'),
    h('td', {}, q.pixel ? `${q.pixel.x.toFixed(1)}, ${q.pixel.y.toFixed(1)}` : '— (click the photo)',
      isSuspect(q) ? h('div', { class: 'suspect' }, `suspect, ${Math.round(q.suspect)} px`) : null),
    h('td', {}, h('button', { title: 'delete', 'aria-label': `delete pair ${i + 1}`, onclick: (e) => { e.stopPropagation(); deletePair(i); } }, '×')),
    q.error ? h('td', { class: 'err' }, q.error) : null)));
    // Ringed if the job (`suspect`) or the last preview (`fit`) flagged it; moving the click clears both.
    const marker = (q, i) => ({ label: i + 1, color: color(q, i), ring: i === selected, suspect: q.suspect ?? q.fit?.suspect, fitted: q.fit });
    viewer.setMarkers(pairs.flatMap((q, i) => (q.target ? [{ ...marker(q, i), point: q.target.point }] : [])));
    photoView.setMarkers(pairs.flatMap((q, i) => (q.pixel ? [{ ...marker(q, i), ...q.pixel, draggable: true, pair: i }] : [])));
  }

  /** Shows photo `i`, with the template as it was last seen with it. */
  function select(i) {
    if (!photos.length) return;
    if (photo()) photo().view = viewer.camera();
    current = (i + photos.length) % photos.length;
    selected = null;
    const p = photo();
    if (p.view) viewer.setCamera(p.view);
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
    changed();
  }

  function deletePair(i) {
    snapshot();
    photo().pairs.splice(i, 1);
    selected = null;
    changed();
  }

  viewer.onPick = (hit) => {
    missNote.textContent = '';
    place('target', { face: hit.face, bary: hit.bary, point: hit.point });
  };
  viewer.onMiss = () => { missNote.textContent = 'That click missed the template: click on the animal itself (drag to turn it).'; };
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
    changed();
  };

  /** Adds photo files and shows the first of them. */
  async function addPhotos(files) {
    const first = photos.length;
    for (const file of files) {
      let id = imageId(file.name);
      while (photos.some((p) => p.id === id)) id += '-2';
      const image = await decode(file);
      photos.push({ id, file, image, width: image.naturalWidth, height: image.naturalHeight, pairs: [], error: null });
    }
    if (photos.length === first) return;
    await quietly(keepPhotos(template.id, photos));
    dirty = true;
    select(first);
  }
  fileInput.addEventListener('change', () => guard(() => addPhotos([...fileInput.files])));
  for (const target of [drop, photoPane]) {
    target.addEventListener('dragover', (e) => { e.preventDefault(); target.classList.add('over'); });
    target.addEventListener('dragleave', () => target.classList.remove('over'));
    target.addEventListener('drop', (e) => {
      e.preventDefault();
      target.classList.remove('over');
      guard(() => addPhotos([...e.dataTransfer.files].filter((f) => f.type.startsWith('image/'))));
    });
  }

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
      changed();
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
    const half = halfFinished();
    if (half.lines.length && dropAgreed !== half.key) {
      dropAgreed = half.key;
      saveButton.textContent = `Save, dropping ${plural(half.lines.length, 'half-finished pair')}`;
      saved.replaceChildren(h('div', { class: 'warn', id: 'half-pairs' },
        `Not saved yet: ${half.lines.length === 1 ? 'this pair is' : 'these pairs are'} half-finished and would be dropped. Finish or delete ${half.lines.length === 1 ? 'it' : 'them'}, or press Save again to drop ${half.lines.length === 1 ? 'it' : 'them'}.`,
        h('ul', {}, ...half.lines.map((line) => h('li', {}, line)))));
      return;
    }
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
        const lines = e.details.issues.map((issue) => {
          const i = photos.findIndex((p) => p.id === issue.image);
          if (i < 0) return issue.message;
          if (issue.click === null || issue.click === undefined) {
            photos[i].error = issue.message;
            return `${issue.image}: ${issue.message}`;
          }
          sent[i][issue.click].error = issue.message;
          return `${issue.image}, pair ${photos[i].pairs.indexOf(sent[i][issue.click]) + 1}: ${issue.message}`;
        });
        saved.replaceChildren(h('div', { class: 'error' }, 'Not saved:', h('ul', {}, ...lines.map((line) => h('li', {}, line)))));
        render();
        return;
      }
      throw e;
    }
    for (const p of photos.filter((q) => q.file)) {
      await request('POST', `/v1/templates/${template.id}/annotations/${set.id}/photos/${encodeURIComponent(p.id)}`, { body: p.file, type: p.file.type });
    }
    openSet = set.id;
    dirty = false;
    dropAgreed = null;
    saveButton.textContent = 'Save annotation set';
    for (const p of photos) p.pairs = p.pairs.filter(complete);
    editing.textContent = `Saved as set #${set.id}: saving again makes another set.`;
    await listSets();
    render();
    saved.replaceChildren(h('p', { class: 'ok', id: 'saved-set', dataset: { set: String(set.id) } },
      `Saved set #${set.id}: ${plural(set.images, 'image')}, ${plural(set.clicks, 'click')}. `,
      h('a', { href: `#/jobs?template=${template.id}&set=${set.id}` }, 'Start a job')));
  }
  saveButton.addEventListener('click', () => guard(save));
  setName.addEventListener('input', () => keep());
  setName.addEventListener('keydown', (e) => { if (e.key === 'Enter') saveButton.click(); });

  async function listSets() {
    const sets = await all(`/v1/templates/${template.id}/annotations`);
    options(setSelect, [['', 'Open saved set…'], ...sets.map((s) => [s.id, setLabel(s)])], openSet ?? '');
  }
  setSelect.addEventListener('change', () => guard(async () => {
    if (!setSelect.value) return;
    if (!(await loadSet(setSelect.value))) setSelect.value = String(openSet ?? '');
  }));

  /** Whether unsaved work may be dropped: there is none, or the user says so. */
  function mayDrop(what) {
    const pairs = photos.reduce((sum, p) => sum + p.pairs.length, 0);
    return !dirty || !photos.length || window.confirm(`${what} drops your unsaved work: ${plural(photos.length, 'photo')} and ${plural(pairs, 'pair')}. Drop it?`);
  }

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

  /** Photos and pairs in place of the ones shown (whose object URLs are revoked), shown from photo `at`. */
  function replacePhotos(loaded, at) {
    for (const p of photos) if (p.image) URL.revokeObjectURL(p.image.src);
    photos.splice(0, photos.length, ...loaded);
    undo.length = 0;
    current = -1;
    saved.replaceChildren();
    if (photos.length) select(Math.min(Math.max(0, at), photos.length - 1));
    else render();
  }

  /**
   * Opens saved set `id` of the template for editing, unless that would drop
   * unsaved work the user wants kept; with `jobId`, marks that job's suspect
   * clicks. Whether it did.
   */
  async function loadSet(id, jobId) {
    if (!mayDrop(`Opening set #${id}`)) return false;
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
    await quietly(keepPhotos(template.id, loaded));
    openSet = set.id;
    dirty = false;
    setSelect.value = String(set.id);
    editing.textContent = `Editing a copy of set #${set.id}: saving makes a new set and leaves #${set.id} as it is.`;
    setName.value = `${set.name ?? `set ${set.id}`}, edited`;
    replacePhotos(loaded, loaded.findIndex((p) => p.pairs.some(isSuspect)));
    return true;
  }

  /** The template's draft, if it has one, in place of the photos shown. */
  async function restoreDraft() {
    const kept = await quietly(loadDraft(template.id));
    const loaded = await Promise.all((kept?.photos ?? []).map(async (p) => ({
      ...p, image: p.file && (await decode(p.file)), error: null,
      pairs: p.pairs.map((q) => ({ ...q, target: q.target && { ...q.target, point: clickPoint(mesh, q.target) } })),
    })));
    openSet = kept?.openSet ?? null;
    dirty = kept?.dirty ?? false;
    setName.value = kept?.setName ?? '';
    editing.textContent = openSet === null ? '' : `Editing a copy of set #${openSet}: saving makes a new set and leaves #${openSet} as it is.`;
    replacePhotos(loaded, kept?.current ?? 0);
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
    const note = v?.state === 'refining' ? ' (refining…)' : '';
    previewStatus.textContent = busy ? (v?.surface ? `${v.status} (updating…)` : 'preview: fitting…') : `${v?.status ?? ''}${note}`;
    previewStatus.title = v?.detail ?? '';
    previewStatus.className = v?.failed && !busy ? 'error' : '';
    // For the e2e test: `due` (waiting for the pairs to rest), `busy`, `refining`, `done`, `failed` or `idle`; the clicks it had, its refinements.
    previewStatus.dataset.state = due === photo() ? 'due' : busy ? 'busy' : v?.state ?? 'idle';
    previewStatus.dataset.clicks = String(v?.clicks ?? 0);
    previewStatus.dataset.refinements = String(v?.refinements ?? 0);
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
   * While the pairs are those of the preview shown, it is refined.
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
        if (inFlight?.photo === p && inFlight.key !== key) stopPreview();
        if (p.preview.state === 'refining' && !inFlight) {
          previewTimer = setTimeout(() => runPreview(p, pairs, image, key, p.preview), REFINE_DELAY_MS);
        }
      } else if (key !== inFlight?.key) {
        due = p;
        previewTimer = setTimeout(() => runPreview(p, pairs, image, key), PREVIEW_DELAY_MS);
      }
    }
    showPreview();
  }

  /**
   * Asks for the preview of photo `p` (`image`, its complete `pairs`), or for
   * a refinement of `refined` (the preview shown, of the same pairs), aborting
   * the one in flight; shows it if `p` is still shown.
   */
  async function runPreview(p, pairs, image, key, refined = null) {
    due = null;
    inFlight?.abort.abort();
    const abort = new AbortController();
    inFlight = { photo: p, key, abort };
    if (p === photo()) showPreview();
    const path = `/v1/templates/${template.id}/preview`;
    let preview;
    try {
      const json = refined ? { image, token: refined.token } : { image };
      const answer = await (await request('POST', path, { json, signal: abort.signal })).json();
      const surface = decodeSurface(answer.surface);
      if (surface.length !== mesh.positions.length) throw new Error(`the preview's surface has ${answer.surface.vertices} vertices, the template ${mesh.positions.length / 3}`);
      const suspects = answer.clicks.filter((c) => c.suspect).length;
      // Counted here too: a server that no longer holds the fit answers one from rest.
      const asked = refined ? refined.asked + 1 : 0;
      const more = !answer.converged && asked < MAX_REFINEMENTS;
      preview = {
        key, surface, camera: answer.camera, state: more ? 'refining' : 'done', clicks: answer.clicks.length,
        token: answer.token, refinements: answer.refinements, asked,
        status: `preview: ${fmt(answer.seconds, 2)} s, RMSE ${fmt(answer.reprojection_rmse_px, 2)} px, ${plural(suspects, 'suspect')}`
          + (answer.refinements ? `, refined ${answer.refinements}×` : ''),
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
      if (refined) {
        // The preview shown stays; it is not refined further.
        preview = { ...refined, state: 'done', detail: `${refined.detail}; refining failed: ${inWords(e, pairs, p.pairs)}` };
      } else {
        for (const q of pairs) q.fit = null;
        preview = { key, state: 'failed', failed: true, clicks: pairs.length, status: `preview failed: ${inWords(e, pairs, p.pairs)}` };
      }
    }
    inFlight = null;
    preview.count = ++previewCount;
    p.preview = preview;
    previewStatus.dataset.count = String(previewCount);
    if (p === photo()) render();
  }

  /** Words on the template's left and right sides (+x is the animal's left), each shown while its side faces the camera. */
  function sideLabels() {
    const p = mesh.positions;
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < p.length; i++) {
      lo[i % 3] = Math.min(lo[i % 3], p[i]);
      hi[i % 3] = Math.max(hi[i % 3], p[i]);
    }
    const y = hi[1] + 0.08 * (hi[1] - lo[1]);
    const z = (lo[2] + hi[2]) / 2;
    return [
      { text: 'left side', point: [hi[0], y, z], normal: [1, 0, 0] },
      { text: 'right side', point: [lo[0], y, z], normal: [-1, 0, 0] },
    ];
  }

  /** Shows template `id` with its draft (the one shown before is kept as its own). */
  async function loadTemplate(id) {
    await keep();
    template = await get(`/v1/templates/${id}`);
    mesh = parseGlb(await getBytes(`/v1/templates/${id}/mesh.glb`));
    regions = bodyRegions(mesh.positions, REGIONS);
    viewer.set('template', { ...mesh, colors: regionColors(regions.label, regions.names.length) }, { pickable: true });
    viewer.labels = sideLabels();
    viewer.frame('template');
    stopPreview();
    await restoreDraft();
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

  // A reload while the draft is being written: the browser asks first.
  const onUnload = (e) => { if (writes) e.preventDefault(); };
  window.addEventListener('beforeunload', onUnload);
  // The e2e test and the screenshot script place clicks through these.
  window.faunaAnnotate = { viewer, photoView, photos: () => photos, photo, regions: () => regions, kept: () => writing };
  return () => {
    keep();
    stopPreview();
    window.removeEventListener('beforeunload', onUnload);
    document.removeEventListener('keydown', onKey);
    viewer.dispose();
    photoView.dispose();
    for (const p of photos) if (p.image) URL.revokeObjectURL(p.image.src);
    delete window.faunaAnnotate;
  };
}
