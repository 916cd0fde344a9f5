// Priors: list by species, inspect one (its stiffness on the template it was
// learned on), delete.

import { all, get, getBytes, remove } from './api.js';
import { factRows, fmt, guard, h, hashParams, toast } from './dom.js';
import { parseGlb } from './glb.js';
import { heatColors, heatLegend } from './heat.js';
import { Viewer } from './viewer.js';

export async function mount(root) {
  const species = h('input', { id: 'prior-filter', placeholder: 'all species', size: 12, value: hashParams().species || '' });
  const rows = h('tbody');
  const detail = h('div', { class: 'panel', id: 'prior-detail' }, h('p', { class: 'muted' }, 'Select a prior.'));
  const stage = h('div', { id: 'prior-viewer', style: 'height: 520px' });
  root.append(h('div', { class: 'columns' },
    h('div', { class: 'side' }, h('h2', {}, 'Priors'), h('label', {}, 'Species', species),
      h('table', { id: 'prior-list' }, h('thead', {}, h('tr', {}, ...['#', 'species', 'name', 'template', 'tets'].map((t) => h('th', {}, t)))), rows),
      detail),
    stage));
  let viewer = null;

  async function inspect(id) {
    const [prior, stiffness] = await Promise.all([get(`/v1/priors/${id}`), get(`/v1/priors/${id}/stiffness.json`)]);
    for (const row of rows.children) row.classList.toggle('selected', row.dataset.id === String(id));
    const s = stiffness.s;
    const mean = s.reduce((a, b) => a + b, 0) / s.length;
    const max = stiffness.vertex_stiffness.reduce((a, b) => Math.max(a, b), 0);
    const deleteButton = h('button', { class: 'danger', id: 'delete-prior' }, 'Delete');
    deleteButton.addEventListener('click', () => guard(async () => {
      if (deleteButton.dataset.armed !== 'yes') {
        deleteButton.dataset.armed = 'yes';
        deleteButton.textContent = 'Really delete?';
        return;
      }
      await remove(`/v1/priors/${id}`);
      toast(`Deleted prior ${prior.species}/${prior.name}`);
      detail.replaceChildren(h('p', { class: 'muted' }, 'Deleted.'));
      viewer?.delete('prior');
      viewer?.render();
      await list();
    }));
    detail.replaceChildren(
      h('h3', {}, `${prior.species}/${prior.name} (#${prior.id})`),
      h('table', {}, h('tbody', {}, ...factRows([
        ['learned by', `job #${prior.job_id} on template #${prior.template_id}`],
        ['tets', prior.tets], ['ε', fmt(stiffness.eps), 'The stretch every part was allowed even where stiff (0.01 is 1%).'],
        ['s per tet', `min ${fmt(Math.min(...s))}, mean ${fmt(mean)}, max ${fmt(Math.max(...s))}`, 'How much each tetrahedron was learned to bend: 0 is rigid, larger is softer (the colours below).'],
        ['sha256', prior.sha256.slice(0, 16) + '…'], ['created', prior.created_at],
      ]))),
      heatLegend(max),
      h('p', {}, deleteButton));
    const mesh = parseGlb(await getBytes(`/v1/templates/${prior.template_id}/mesh.glb`));
    viewer ??= new Viewer(stage);
    viewer.set('prior', { ...mesh, colors: heatColors(stiffness.vertex_stiffness) });
    viewer.frame('prior');
    stage.dataset.ready = String(id);
  }

  async function list() {
    const filter = species.value.trim();
    const priors = await all(filter ? `/v1/priors?species=${encodeURIComponent(filter)}` : '/v1/priors');
    rows.replaceChildren(...priors.map((p) => h('tr', { class: 'clickable', dataset: { id: String(p.id) }, onclick: () => guard(() => inspect(p.id)) },
      h('td', {}, `#${p.id}`), h('td', {}, p.species), h('td', {}, p.name), h('td', {}, `#${p.template_id}`), h('td', {}, String(p.tets)))));
    return priors;
  }
  species.addEventListener('change', () => guard(list));
  const priors = await list();
  if (priors.length) await inspect(priors[priors.length - 1].id);
  return () => viewer?.dispose();
}
