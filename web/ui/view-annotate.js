// Annotate: photos on one side (zoom/pan), the template in 3D on the other;
// click a template point (ray–triangle picking → face + barycentric) and the
// matching photo pixel, in either order, to make a numbered pair. Saving
// posts annotations.json to the template, then the photos into the new set.

import { ApiError, all, get, getBytes, request } from './api.js';
import { guard, h, hashParams, options, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { PhotoView } from './photo.js';
import { kmeans, regionColors, regionNames } from './regions.js';
import { Viewer } from './viewer.js';

/** The server's minimum (annotations::MIN_CLICKS): the camera has up to 8 unknowns. */
const MIN_PAIRS = 6;
const REGIONS = 8;

const imageId = (fileName) => fileName.replace(/\.[^.]+$/, '').replace(/[^A-Za-z0-9._-]+/g, '-') || 'photo';

export async function mount(root) {
  const templateSelect = h('select', { id: 'annotate-template' });
  const fileInput = h('input', { type: 'file', accept: 'image/png,image/jpeg,image/webp', multiple: true, id: 'photo-file' });
  const drop = h('div', { class: 'drop', id: 'photo-drop' }, 'Drop photos here or ', fileInput);
  const tabs = h('div', { class: 'tabs', id: 'photo-tabs' });
  const counter = h('div', { id: 'pair-counter' });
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
      h('div', { class: 'panel' }, h('label', {}, 'Template', templateSelect), drop, tabs, counter, hint),
      h('table', { class: 'pairs', id: 'pair-list' }, h('thead', {}, h('tr', {}, h('th', {}, '#'), h('th', {}, 'template'), h('th', {}, 'pixel'), h('th', {}, 'region'), h('th', {}))), pairRows),
      h('p', { class: 'caption' },
        h('span', { class: 'kbd' }, 'n'), '/', h('span', { class: 'kbd' }, 'p'), ' next/previous photo, ',
        h('span', { class: 'kbd' }, 'u'), ' or ', h('span', { class: 'kbd' }, 'Ctrl+Z'), ' undo, ',
        h('span', { class: 'kbd' }, 'Delete'), ' delete the selected (or last) pair, ',
        h('span', { class: 'kbd' }, 'Esc'), ' deselect. Select a pair, then click to move its point.'),
      h('div', { class: 'panel' }, setName, ' ', saveButton, saved)),
    h('div', { class: 'stage' },
      h('div', {}, templateCaption, templatePane),
      h('div', {}, photoCaption, photoPane))));

  const viewer = new Viewer(templatePane);
  const photoView = new PhotoView(photoPane);
  let template = null;
  let mesh = null;
  let regions = null;
  const photos = [];
  let current = -1;
  let selected = null;
  const undo = [];

  const photo = () => photos[current];
  const complete = (p) => p.target && p.pixel;
  const snapshot = () => undo.push({ photo: current, pairs: photo().pairs.map((p) => ({ ...p })) });

  function regionOf(target) {
    const corner = target.bary.indexOf(Math.max(...target.bary));
    return regions.label[mesh.indices[3 * target.face + corner]];
  }

  function render() {
    const p = photo();
    tabs.replaceChildren(...photos.map((q, i) => h('button', {
      class: i === current ? 'active' : '', title: q.error || '', onclick: () => select(i),
    }, `${q.id} (${q.pairs.filter(complete).length})`, q.error ? ' ⚠' : '')));
    const pairs = p ? p.pairs : [];
    const done = pairs.filter(complete).length;
    counter.className = done < MIN_PAIRS ? 'warn' : 'ok';
    counter.textContent = p ? `${done} pairs${done < MIN_PAIRS ? ` — at least ${MIN_PAIRS} are needed` : ''}` : 'Add a photo to start.';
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
    h('td', {}, q.pixel ? `${q.pixel.x.toFixed(1)}, ${q.pixel.y.toFixed(1)}` : '—'),
    h('td', {}, q.target ? regions.names[regionOf(q.target)] : ''),
    h('td', {}, h('button', { title: 'delete', onclick: (e) => { e.stopPropagation(); deletePair(i); } }, '×')),
    q.error ? h('td', { class: 'err' }, q.error) : null)));
    viewer.setMarkers(pairs.flatMap((q, i) => (q.target ? [{ point: q.target.point, label: i + 1, color: color(q, i), ring: i === selected }] : [])));
    photoView.setMarkers(pairs.flatMap((q, i) => (q.pixel ? [{ ...q.pixel, label: i + 1, color: color(q, i), ring: i === selected, draggable: true, pair: i }] : [])));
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
    if (selected !== null) pairs[selected][key] = value;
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
    render();
  };

  async function addPhotos(files) {
    for (const file of files) {
      let id = imageId(file.name);
      while (photos.some((p) => p.id === id)) id += '-2';
      const image = new Image();
      image.src = URL.createObjectURL(file);
      await image.decode();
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
    const annotations = {
      version: 1,
      images: photos.map((p, i) => ({
        id: p.id, width: p.width, height: p.height,
        clicks: sent[i].map((q) => ({ face: q.target.face, bary: q.target.bary, x: q.pixel.x, y: q.pixel.y })),
      })),
    };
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
    for (const p of photos) {
      await request('POST', `/v1/templates/${template.id}/annotations/${set.id}/photos/${encodeURIComponent(p.id)}`, { body: p.file, type: p.file.type });
    }
    render();
    saved.replaceChildren(h('p', { class: 'ok', id: 'saved-set', dataset: { set: String(set.id) } },
      `Saved set #${set.id}: ${set.images} images, ${set.clicks} clicks. `,
      h('a', { href: `#/jobs?template=${template.id}&set=${set.id}` }, 'Start a job')));
  }
  saveButton.addEventListener('click', () => guard(save));

  async function loadTemplate(id) {
    template = await get(`/v1/templates/${id}`);
    mesh = parseGlb(await getBytes(`/v1/templates/${id}/mesh.glb`));
    const { label, centres } = kmeans(mesh.positions, REGIONS);
    regions = { label, names: regionNames(mesh.positions, centres) };
    viewer.set('template', { ...mesh, colors: regionColors(label, centres.length) }, { pickable: true });
    viewer.frame('template');
    for (const p of photos) p.pairs = [];
    undo.length = 0;
    templatePane.dataset.ready = String(id);
    render();
  }
  templateSelect.addEventListener('change', () => guard(() => loadTemplate(templateSelect.value)));

  const templates = await all('/v1/templates');
  const chosen = hashParams().template || templates[templates.length - 1]?.id;
  options(templateSelect, templates.map((t) => [t.id, `#${t.id} ${t.name}`]), chosen);
  if (chosen) await loadTemplate(chosen);
  else render();

  // The e2e test and the screenshot script place clicks through these.
  window.faunaAnnotate = { viewer, photoView, photos: () => photos };
  return () => {
    document.removeEventListener('keydown', onKey);
    viewer.dispose();
    photoView.dispose();
    for (const p of photos) URL.revokeObjectURL(p.image.src);
    delete window.faunaAnnotate;
  };
}
