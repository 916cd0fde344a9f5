// Templates: upload a mesh (drag and drop or a file picker), list them, see
// one in 3D with its tet count and prepare report.

import { all, get, getBytes, remove, request } from './api.js';
import { factRows, fmt, guard, h, hashParams, plural, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { Viewer } from './viewer.js';

export async function mount(root) {
  let viewer = null;
  const file = h('input', { type: 'file', accept: '.obj,.off,.ply,.gltf,.glb', id: 'mesh-file', 'aria-label': 'Upload a mesh' });
  const name = h('input', { id: 'template-name', placeholder: 'from the file name', size: 14 });
  const species = h('input', { id: 'template-species', placeholder: 'e.g. cat', size: 10 });
  const tets = h('input', { id: 'template-tets', type: 'number', value: '1500', min: '50', max: '200000', style: 'width:80px', 'aria-describedby': 'template-tets-help' });
  const status = h('div', { class: 'caption', id: 'upload-status' });
  const drop = h('div', { class: 'drop', id: 'mesh-drop' }, 'Drop a mesh here (OBJ, OFF, PLY, glTF, GLB) or ', file);
  const list = h('tbody');
  const detail = h('div', { class: 'panel' }, h('p', { class: 'muted' }, 'Select a template.'));
  const stage = h('div', { id: 'template-viewer', style: 'height: 520px' });

  async function upload(mesh) {
    const form = new FormData();
    form.append('mesh', mesh, mesh.name);
    form.append('name', name.value.trim() || mesh.name.replace(/\.[^.]+$/, ''));
    if (species.value.trim()) form.append('species', species.value.trim());
    form.append('target_tets', tets.value);
    status.textContent = `Preparing ${mesh.name} (tetrahedralising)…`;
    await guard(async () => {
      try {
        const t = await (await request('POST', '/v1/templates', { body: form })).json();
        status.textContent = `Template ${t.id}: ${plural(t.tets, 'tet')}.`;
        status.dataset.uploaded = String(t.id);
        toast(`Uploaded template ${t.id}`);
        await refresh(false);
        location.hash = `#/templates?template=${t.id}`;
      } catch (e) {
        status.textContent = '';
        throw e;
      }
    });
  }

  file.addEventListener('change', () => file.files[0] && upload(file.files[0]));
  drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    if (e.dataTransfer.files[0]) upload(e.dataTransfer.files[0]);
  });

  async function show(id) {
    const t = await get(`/v1/templates/${id}`);
    for (const row of list.children) row.classList.toggle('selected', row.dataset.id === String(id));
    const r = t.report;
    const confirmDelete = h('button', { class: 'danger', onclick: async () => {
      if (confirmDelete.dataset.armed !== 'yes') {
        confirmDelete.dataset.armed = 'yes';
        confirmDelete.textContent = 'Really delete?';
        return;
      }
      await guard(async () => {
        await remove(`/v1/templates/${id}`);
        toast(`Deleted template ${id}`);
        await refresh(false);
        location.hash = '#/templates';
      });
    } }, 'Delete');
    detail.replaceChildren(
      h('h3', {}, `${t.name} (#${t.id})`),
      h('table', {}, h('tbody', {}, ...factRows([
        ['species', t.species ?? '—'],
        ['surface', `${plural(t.surface_vertices, 'vertex', 'vertices')}, ${plural(t.surface_faces, 'face')}`],
        ['tet mesh', `${plural(t.tets, 'tet')}, ${plural(t.tet_vertices, 'vertex', 'vertices')} (target ${t.target_tets})`],
        ['max rest condition', fmt(r.max_rest_condition), 'How misshapen the worst tetrahedron is: a regular one scores 2, and the lower the better; very large values mean flat sliver tets.'],
        ['embedding affine error', fmt(r.embedding_affine_error), 'How faithfully the surface follows the tets: near 0 is good (0.01 is a 1% error).'],
        ['warnings', r.warnings.length ? r.warnings.join('; ') : 'none'],
      ]))),
      h('details', {}, h('summary', {}, 'prepare report'), h('pre', {}, JSON.stringify(r, null, 2))),
      h('p', {},
        h('a', { href: `#/annotate?template=${id}` }, h('button', { class: 'primary' }, 'Annotate photos')), ' ',
        confirmDelete),
    );
    const mesh = parseGlb(await getBytes(`/v1/templates/${id}/mesh.glb`));
    viewer ??= new Viewer(stage);
    viewer.set('template', mesh);
    viewer.frame('template');
    stage.dataset.ready = String(id);
  }

  async function refresh(showSelected = true) {
    const templates = await all('/v1/templates');
    list.replaceChildren(...templates.map((t) => h('tr', {
      class: 'clickable', dataset: { id: String(t.id) },
      onclick: () => { location.hash = `#/templates?template=${t.id}`; },
    }, h('td', {}, `#${t.id}`), h('td', {}, t.name), h('td', {}, t.species ?? ''), h('td', {}, plural(t.tets, 'tet')))));
    const selected = hashParams().template || templates[templates.length - 1]?.id;
    if (selected && showSelected) await guard(() => show(selected));
  }

  root.append(h('div', { class: 'columns' },
    h('div', { class: 'side' },
      h('h2', {}, 'Templates'),
      h('div', { class: 'panel' }, h('div', {}, h('label', {}, 'Name', name), h('label', {}, 'Species', species), h('label', {}, 'Target tets', tets)),
        h('div', { class: 'caption', id: 'template-tets-help' }, 'How many tetrahedra fill the animal: more follow thin legs and tails better but fit slower; 1000 to 3000 suit most animals.'),
        drop, status),
      h('table', { id: 'template-list' }, list),
      detail),
    stage));
  const onHash = () => { const id = hashParams().template; if (id) guard(() => show(id)); };
  window.addEventListener('hashchange', onHash);
  await refresh();
  return () => { window.removeEventListener('hashchange', onHash); viewer?.dispose(); };
}
