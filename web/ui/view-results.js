// Results of a succeeded job, per image: the deformed mesh coloured by
// stiffness (legend), toggles for the tets and the template ghost, the
// stiffness on the template at rest, and the photo with the fitted mesh laid
// over it by its camera (cameras.json), the clicked pixels, their fitted
// points (clicks.json; older jobs: the fitted mesh's keypoints reprojected
// with cameras.json) and the suspect clicks ringed; "fix suspect clicks" (in
// Annotate), downloads and "store as prior".

import { all, download, get, getBytes, post, request, saveBlob } from './api.js';
import { fieldNote, fileSize, fmt, guard, h, hashParams, options, plural, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { heatColors, heatLegend } from './heat.js';
import { PhotoView, project } from './photo.js';
import { Viewer, clickPoint, tetEdges } from './viewer.js';
import { zip } from './zip.js';

/** What a file of a fit's results holds (docs/design.md §2), in a line. */
const FILES = {
  'report.json': 'the fit in numbers: mode, parameters, energies, distortion, time',
  'stiffness.json': 'the learned stiffness per tet: what a prior keeps',
  'stiffness.glb': 'the template at rest coloured by stiffness (3D, glTF)',
  'cameras.json': 'each photo\'s fitted camera and its RMSE',
  'clicks.json': 'each click with where the fit puts it, and whether it is suspect',
  'progress.jsonl': 'one line per step of the fit, as in Jobs',
};
function describe(name) {
  if (FILES[name]) return FILES[name];
  const id = name.replace(/\.(glb|obj|tets\.json)$/, '');
  if (name.endsWith('.tets.json')) return `the fitted tet mesh of ${id}`;
  if (name.endsWith('.glb')) return `the fitted surface of ${id}, coloured by stiffness (3D, glTF)`;
  if (name.endsWith('.obj')) return `the fitted surface of ${id} (OBJ)`;
  return '';
}

export async function mount(root) {
  const jobSelect = h('select', { id: 'results-job' });
  const side = h('div', { class: 'side' }, h('h2', {}, 'Results'), h('label', {}, 'Job', jobSelect));
  const body = h('div', { id: 'results-body' });
  const meshPane = h('div', { id: 'results-viewer' });
  const photoPane = h('div', { id: 'results-photo' });
  const meshCaption = h('div', { class: 'caption' });
  const photoCaption = h('div', { class: 'caption' });
  side.append(body);
  root.append(h('div', { class: 'columns' }, side, h('div', { class: 'stage' }, h('div', {}, meshCaption, meshPane), h('div', {}, photoCaption, photoPane))));
  const viewer = new Viewer(meshPane);
  const photoView = new PhotoView(photoPane);
  // The e2e test finds the clicks on the photo and the mesh's colours through this.
  window.faunaResults = { photoView, viewer };

  async function showJob(id) {
    body.replaceChildren();
    const job = await get(`/v1/jobs/${id}`);
    if (job.status !== 'succeeded') {
      body.append(h('p', { class: 'muted' }, `Job #${id} is ${job.status}: results come when it succeeds.`));
      return;
    }
    const base = `/v1/jobs/${id}/results`;
    const index = await get(base);
    const [template, cameras, verdicts, set, tetmesh, ghost, rest] = await Promise.all([
      get(`/v1/templates/${job.template_id}`),
      get(`${base}/cameras.json`),
      // Fits from before clicks.json have none.
      index.files.some((f) => f.name === 'clicks.json') ? get(`${base}/clicks.json`) : null,
      get(`/v1/templates/${job.template_id}/annotations/${job.annotation_set_id}`),
      get(`/v1/templates/${job.template_id}/tetmesh`),
      getBytes(`/v1/templates/${job.template_id}/mesh.glb`).then(parseGlb),
      getBytes(`${base}/stiffness.glb`).then(parseGlb),
    ]);
    const edges = tetEdges(tetmesh.tets);
    const max = rest.stiffness.reduce((a, b) => Math.max(a, b), 0);
    // Coloured here, as Priors does, so that the mesh and the legend agree.
    const colors = heatColors(rest.stiffness);
    const tabs = h('div', { class: 'tabs', id: 'result-images' });
    const showTets = h('input', { type: 'checkbox', id: 'toggle-tets' });
    const showGhost = h('input', { type: 'checkbox', id: 'toggle-ghost' });
    const atRest = h('input', { type: 'checkbox', id: 'toggle-rest' });
    const onPhoto = h('input', { type: 'checkbox', id: 'toggle-surface', checked: true });
    const rmse = h('div', { class: 'caption', id: 'result-rmse' });
    const suspects = h('div', { id: 'result-suspects' });
    const suspectTotal = verdicts ? verdicts.images.flatMap((im) => im.clicks).filter((c) => c.suspect).length : 0;
    const fixSuspects = h('button', {
      id: 'fix-suspects', disabled: !suspectTotal,
      title: verdicts ? plural(suspectTotal, 'suspect click') : 'this fit predates clicks.json',
      onclick: () => { location.hash = `#/annotate?template=${job.template_id}&set=${job.annotation_set_id}&job=${job.id}`; },
    }, 'Fix suspect clicks');
    const legend = heatLegend(max);
    const species = h('input', { id: 'prior-species', placeholder: 'e.g. cat', size: 10, value: template.species ?? '' });
    const priorName = h('input', { id: 'prior-name', placeholder: 'e.g. adult', size: 12 });
    const speciesNote = h('div', { class: 'error', id: 'prior-species-note' });
    const nameNote = h('div', { class: 'error', id: 'prior-name-note' });
    const storePrior = h('button', { class: 'primary', id: 'store-prior' }, 'Store as prior');
    const priorResult = h('div', { id: 'prior-result' });
    /** The species and name last stored: the button is for another pair of them. */
    let stored = null;
    const sameAsStored = () => stored && stored.species === species.value.trim() && stored.name === priorName.value.trim();
    const onEdit = () => {
      if (!stored) return;
      storePrior.disabled = sameAsStored();
      storePrior.textContent = storePrior.disabled ? 'Stored' : 'Store as prior';
    };
    for (const field of [species, priorName]) {
      field.addEventListener('input', onEdit);
      field.addEventListener('keydown', (e) => { if (e.key === 'Enter') storePrior.click(); });
    }
    storePrior.addEventListener('click', () => guard(async () => {
      if (sameAsStored()) return;
      const body = { job_id: job.id, species: species.value.trim(), name: priorName.value.trim() };
      const speciesOk = fieldNote(species, speciesNote, body.species ? '' : 'Say which species this prior is for.');
      const nameOk = fieldNote(priorName, nameNote, body.name ? '' : 'Give the prior a name.');
      if (!speciesOk || !nameOk) return;
      // Disabled while the request runs, and once it succeeds until the species or name changes: a prior is stored once.
      storePrior.disabled = true;
      let prior;
      try {
        prior = await post('/v1/priors', body);
      } catch (e) {
        storePrior.disabled = false;
        throw e;
      }
      stored = { species: body.species, name: body.name };
      storePrior.textContent = 'Stored';
      toast(`Stored prior ${prior.species}/${prior.name}`);
      priorResult.replaceChildren(h('p', { class: 'ok', id: 'stored-prior' }, `Stored prior #${prior.id}. `, h('a', { href: `#/priors?species=${encodeURIComponent(prior.species)}` }, 'Priors')));
    }));
    const proposed = job.mode === 'proposed';
    body.append(
      h('div', { class: 'panel' },
        h('div', { class: 'caption' }, `mode ${job.mode}, solver ${job.solver}, ${plural(tetmesh.tets.length, 'tet')}, attempt ${index.attempt}`),
        tabs, rmse, suspects, legend,
        h('div', {}, h('label', {}, showTets, 'tets'), h('label', {}, showGhost, 'template ghost'), h('label', {}, atRest, 'stiffness on the template'), h('label', {}, onPhoto, 'fitted mesh on the photo')),
        h('p', {}, fixSuspects, ' ', h('span', { class: 'caption' }, 'opens the set in Annotate; saving there makes a new set'))),
      h('div', { class: 'panel' }, h('h3', {}, 'Downloads'),
        h('table', { id: 'downloads' }, h('tbody', {}, ...index.files.map((f) => h('tr', {},
          h('td', {}, h('button', { onclick: () => guard(() => download(`${base}/${f.name}`, f.name)) }, `${f.name} (${fileSize(f.bytes)})`)),
          h('td', { class: 'caption' }, describe(f.name)))))),
        h('p', {}, h('button', {
          id: 'download-all',
          onclick: () => guard(async () => {
            const files = await Promise.all(index.files.map(async (f) => ({ name: f.name, bytes: new Uint8Array(await getBytes(`${base}/${f.name}`)) })));
            saveBlob(zip(files), `fauna-job-${id}.zip`);
          }),
        }, `Download all as fauna-job-${id}.zip (${plural(index.files.length, 'file')}, ${fileSize(index.files.reduce((sum, f) => sum + f.bytes, 0))})`))),
      h('div', { class: 'panel' }, h('h3', {}, 'Store as prior'),
        proposed ? h('div', {}, h('label', {}, 'Species', species), speciesNote, h('label', {}, 'Name', priorName), nameNote, h('p', {}, storePrior), priorResult) : h('p', { class: 'muted' }, 'Only a proposed job learns a stiffness prior.')));

    viewer.set('ghost', ghost, { color: [0.3, 0.4, 0.55], alpha: 0.45, visible: false });
    viewer.set('rest', { ...rest, colors }, { visible: false });
    let framed = false;
    /** The image shown: its fitted surface over the photo. */
    let surface = null;
    const showSurface = () => photoView.setSurface(onPhoto.checked ? surface : null);

    async function showImage(i) {
      const camera = cameras[i];
      [...tabs.children].forEach((b, k) => b.classList.toggle('active', k === i));
      const [deformed, tets] = await Promise.all([
        getBytes(`${base}/${encodeURIComponent(camera.id)}.glb`).then(parseGlb),
        get(`${base}/${encodeURIComponent(camera.id)}.tets.json`),
      ]);
      viewer.set('deformed', { ...deformed, colors }, { visible: !atRest.checked });
      viewer.set('tets', { positions: Float32Array.from(tets.vertices.flat()), indices: edges }, { lines: true, color: [0.15, 0.2, 0.3], visible: showTets.checked });
      if (!framed) { viewer.frame('deformed'); framed = true; }
      meshCaption.textContent = `${camera.id}: the fitted mesh coloured by stiffness`;
      const image = set.annotations.images.find((im) => im.id === camera.id);
      let picture = null;
      if (set.photos.includes(camera.id)) {
        const blob = await (await request('GET', `/v1/templates/${job.template_id}/annotations/${job.annotation_set_id}/photos/${encodeURIComponent(camera.id)}`)).blob();
        picture = await createImageBitmap(blob);
      }
      const width = image.width ?? picture?.width ?? 1000;
      const height = image.height ?? picture?.height ?? 1000;
      photoView.setImage(picture, width, height);
      // The fitted mesh is in the template's vertex order, so the template's faces.
      surface = { positions: deformed.positions, indices: ghost.indices, camera };
      showSurface();
      // Per click: its pixel, its fitted pixel, and its residual if suspect.
      const fit = verdicts?.images.find((im) => im.id === camera.id)?.clicks;
      const rows = fit
        ? fit.map((v) => ({ k: v.index, click: { x: v.x, y: v.y }, fitted: { x: v.fitted_x, y: v.fitted_y }, suspect: v.suspect ? v.residual_px : null }))
        : image.clicks.map((c, k) => ({ k, click: { x: c.x, y: c.y }, fitted: project(camera, clickPoint(deformed, c)), suspect: null }));
      photoView.setMarkers(rows.map((r) => ({ ...r.click, label: r.k + 1, color: '#2e7d32', suspect: r.suspect, fitted: r.fitted })));
      photoCaption.textContent = `${picture ? 'photo' : 'no photo stored'}: the fitted mesh (violet), clicks (green, numbered), where the fit puts them (blue dots)${fit ? ', suspect clicks in red rings with how far off they are' : ''}`;
      rmse.textContent = `reprojection RMSE ${fmt(camera.reprojection_rmse_px)} px: the typical distance from a click to where the fit puts it. A few pixels is a close fit; tens mean the fit, or some clicks, are off.`;
      const flagged = rows.filter((r) => r.suspect !== null).length;
      suspects.textContent = fit ? plural(flagged, 'suspect click') : '';
      suspects.className = flagged ? 'warn' : 'caption';
      meshPane.dataset.ready = camera.id;
    }

    tabs.append(...cameras.map((c, i) => h('button', { onclick: () => guard(() => showImage(i)) }, c.id)));
    showTets.addEventListener('change', () => viewer.show('tets', showTets.checked));
    showGhost.addEventListener('change', () => viewer.show('ghost', showGhost.checked));
    atRest.addEventListener('change', () => { viewer.show('rest', atRest.checked); viewer.show('deformed', !atRest.checked); });
    onPhoto.addEventListener('change', showSurface);
    await showImage(0);
  }

  const jobs = (await all('/v1/jobs?status=succeeded')).reverse();
  const chosen = hashParams().job || jobs[0]?.id;
  options(jobSelect, jobs.map((j) => [j.id, `#${j.id} ${j.mode} (template #${j.template_id})`]), chosen);
  jobSelect.addEventListener('change', () => { location.hash = `#/results?job=${jobSelect.value}`; });
  const onHash = () => { const id = hashParams().job; if (id) guard(() => showJob(id)); };
  window.addEventListener('hashchange', onHash);
  if (chosen) await showJob(chosen);
  else body.append(h('p', { class: 'muted' }, 'No succeeded jobs yet.'));
  return () => {
    window.removeEventListener('hashchange', onHash);
    viewer.dispose();
    photoView.dispose();
    delete window.faunaResults;
  };
}
