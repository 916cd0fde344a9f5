// Jobs: start a fit (mode, solver, prior, the main parameters with their
// defaults, robust clicks), watch it live over SSE (η step, iterations,
// energy terms, max distortion and suspect clicks per step), cancel it.

import { all, followEvents, get, post } from './api.js';
import { lineChart } from './chart.js';
import { fieldNote, fmt, guard, h, hashParams, options, plural, setLabel, toast } from './dom.js';

/**
 * The fit parameters of openapi.yaml's ParamsInput: name, `fauna fit`'s
 * default, label, the limits of FitParams::validate that an input can state
 * (the server checks them all; tests/service keeps these equal), and what
 * it does in a line (docs/design.md §3.3–3.5).
 */
const PARAMS = [
  ['steps', 10, 'η steps', { min: 1, max: 1000, step: 1 }, 'Stages of the fit, each a little stricter than the last; more is slower and steadier.'],
  ['max_iter', 10, 'iterations per step', { min: 1, max: 100000, step: 1 }, 'The most rounds within a stage; a stage that uses them all did not converge.'],
  ['eps', 0.01, 'ε', {}, 'How far even the stiffest part may stretch (1% by default).'],
  ['lambda', 30, 'λ', {}, 'How strongly the clicks pull the mesh: higher follows them more closely.'],
  ['eta_max', 0.5, 'η max', {}, 'The first stage\'s price of softness: high keeps most of the animal stiff.'],
  ['eta_min', 0.05, 'η min', {}, 'The last stage\'s price of softness: lower lets more parts bend.'],
  ['tolerance', 0.001, 'tolerance', { min: 0 }, 'A stage ends early once the fit changes by less than this fraction.'],
  ['uniform_max', 2, 'uniform bound', {}, 'Mode uniform only: the most any tet may stretch at the end (2 = twice).'],
];

/** What each mode does, in a line. */
const MODES = {
  proposed: 'Learns where the animal is stiff and where it bends while fitting; the mode whose result can be stored as a prior.',
  unbounded: 'No stiffness at all: the mesh bends wherever the clicks pull it. Quick; a baseline.',
  uniform: 'The same stretch limit for every part, raised step by step up to the uniform bound.',
  prior: 'Fits with the stiffness of a stored prior (learned by a proposed job on this template).',
};
const FINAL = ['succeeded', 'failed', 'cancelled'];

/** The progress table's columns, with what each says. */
const COLUMNS = [
  ['step', 'the stage of the fit'], ['η', 'the price of softness in this stage (proposed)'],
  ['iterations', 'rounds the stage took'], ['stop', 'why the stage ended'],
  ['energy', 'what the fit minimises: lower is a better fit'],
  ['reproj. px', 'RMSE: how far, in pixels, the fitted points lie from the clicks; a few pixels is good'],
  ['max distortion', 'the most any tet is stretched (1 = not at all)'], ['bound', 'the stretch limit of this stage'],
  ['flipped', 'tets turned inside out: should be 0'], ['suspect', 'clicks that disagree with the rest'],
  ['s̄', 'the mean learned softness (0 = stiff everywhere)'],
];

/** What a progress record's `stop_reason` means. */
const STOP_REASONS = { converged: 'converged', max_iter: 'did not converge (iteration limit)' };
const stopReason = (r) => STOP_REASONS[r] ?? r;

/** A number of a progress record, or a dash when it has none (η, bound of unbounded fits; suspect clicks of older jobs). */
const optional = (x) => (x === undefined || x === null ? '—' : fmt(x));

export async function mount(root) {
  const params = hashParams();
  const templateSelect = h('select', { id: 'job-template' });
  const setSelect = h('select', { id: 'job-set' });
  const mode = h('select', { id: 'job-mode' });
  options(mode, Object.keys(MODES).map((m) => [m, m]), 'proposed');
  const modeHelp = h('div', { class: 'caption', id: 'job-mode-help' });
  const solver = h('select', { id: 'job-solver' });
  options(solver, [['', 'server default (admm)'], ['admm', 'admm'], ['sdp', 'sdp']], '');
  const prior = h('select', { id: 'job-prior' });
  const priorNote = h('div', { class: 'error', id: 'job-prior-note' });
  const inputs = Object.fromEntries(PARAMS.map(([name, value, , limits]) => [name, h('input', { id: `param-${name}`, type: 'number', step: 'any', ...limits, value: String(value), style: 'width:80px', 'aria-describedby': `param-${name}-help` })]));
  const squarePixels = h('input', { type: 'checkbox', id: 'param-square_pixels' });
  const robust = h('input', { type: 'checkbox', id: 'param-robust', checked: true });
  const startButton = h('button', { class: 'primary', id: 'start-job' }, 'Start job');
  const jobRows = h('tbody');
  const detail = h('div', { id: 'job-detail' }, h('p', { class: 'muted' }, 'Select a job.'));
  root.append(h('div', { class: 'columns' },
    h('div', { class: 'side' },
      h('h2', {}, 'Jobs'),
      h('div', { class: 'panel' },
        h('label', {}, 'Template', templateSelect), h('label', {}, 'Annotation set', setSelect),
        h('label', {}, 'Mode', mode), modeHelp, h('label', {}, 'Solver', solver), h('label', {}, 'Prior', prior), priorNote,
        h('h3', {}, 'Parameters'),
        ...PARAMS.map(([name, , label, , help]) => h('div', { class: 'param' }, h('label', { title: name }, label, inputs[name]), h('div', { class: 'caption', id: `param-${name}-help` }, help))),
        h('label', {}, squarePixels, 'square pixels'),
        h('div', { class: 'caption' }, 'The camera scales width and height alike: for photos whose pixels are not stretched, when a fit comes out squashed.'),
        h('label', {}, robust, 'Robust clicks'),
        h('div', { class: 'caption' }, 'Finds clicks that disagree with the rest, leaves them out of the fit and flags them for you to fix.'),
        h('p', {}, startButton)),
      h('table', { id: 'job-list' }, jobRows)),
    detail));

  async function loadSets() {
    const tid = templateSelect.value;
    if (!tid) return;
    const sets = await all(`/v1/templates/${tid}/annotations`);
    options(setSelect, sets.map((s) => [s.id, setLabel(s)]), params.set || sets[sets.length - 1]?.id);
    const priors = (await all('/v1/priors')).filter((p) => String(p.template_id) === tid);
    options(prior, [['', '—'], ...priors.map((p) => [p.id, `${p.species}/${p.name}`])], '');
    checkPrior();
  }
  templateSelect.addEventListener('change', () => guard(loadSets));

  /** Mode `prior` needs a prior: says so next to the field; whether the form has one when it needs it. */
  function checkPrior() {
    const missing = mode.value === 'prior' && !prior.value;
    const none = prior.options.length < 2;
    return fieldNote(prior, priorNote, !missing ? ''
      : none ? 'Mode prior needs a prior of this template, and it has none yet: store one from the Results of a proposed job.'
        : 'Mode prior needs a prior: choose one.');
  }
  const showMode = () => { modeHelp.textContent = MODES[mode.value]; };
  showMode();
  mode.addEventListener('change', () => { showMode(); checkPrior(); });
  prior.addEventListener('change', checkPrior);

  startButton.addEventListener('click', () => guard(async () => {
    if (!checkPrior()) {
      prior.focus();
      return;
    }
    const body = { template_id: Number(templateSelect.value), annotation_set_id: Number(setSelect.value), mode: mode.value };
    if (solver.value) body.solver = solver.value;
    if (mode.value === 'prior') body.prior_id = Number(prior.value);
    // The numbers that differ from the defaults, and always `robust`.
    body.params = { robust: robust.checked };
    for (const [name, value] of PARAMS) {
      const v = Number(inputs[name].value);
      if (v !== value) body.params[name] = v;
    }
    if (squarePixels.checked) body.params.square_pixels = true;
    const job = await post('/v1/jobs', body);
    toast(`Queued job ${job.id}`);
    location.hash = `#/jobs?job=${job.id}`;
    await listJobs();
  }));

  /** The job of the detail view as it shows it (`{id, status, done, total}`, from its events): its row in the list says the same. */
  let shown = null;
  function syncRow() {
    // Not once the page has moved on to another job: what it last showed of this one may be old.
    const row = shown && shown.id === hashParams().job && jobRows.querySelector(`tr[data-id="${shown.id}"]`);
    if (!row) return;
    row.cells[2].className = `status-${shown.status}`;
    row.cells[2].textContent = shown.status;
    row.cells[3].textContent = `${shown.done}/${shown.total}`;
  }

  async function listJobs() {
    const jobs = (await all('/v1/jobs')).reverse();
    jobRows.replaceChildren(...jobs.map((j) => h('tr', {
      class: `clickable${String(j.id) === hashParams().job ? ' selected' : ''}`, dataset: { id: String(j.id) },
      onclick: () => { location.hash = `#/jobs?job=${j.id}`; },
    }, h('td', {}, `#${j.id}`), h('td', {}, j.mode), h('td', { class: `status-${j.status}` }, j.status), h('td', {}, `${j.progress.steps_done}/${j.progress.steps_total}`))));
    syncRow();
  }

  let following = null;
  async function showJob(id) {
    following?.abort();
    following = new AbortController();
    const signal = following.signal;
    let job = await get(`/v1/jobs/${id}`);
    let records = [];
    let attempt = job.attempt;
    const status = h('span', { id: 'job-status' });
    const bar = h('progress', { id: 'job-progress', max: '1', value: '0' });
    const step = h('div', { class: 'caption', id: 'job-step' });
    const energy = h('canvas', { id: 'chart-energy' });
    const distortion = h('canvas', { id: 'chart-distortion' });
    const table = h('tbody');
    const cancel = h('button', { class: 'danger', id: 'cancel-job', onclick: () => guard(async () => { job = await post(`/v1/jobs/${id}/cancel`, {}); update(); }) }, 'Cancel');
    const results = h('a', { href: `#/results?job=${id}`, id: 'job-results' }, h('button', { class: 'primary' }, 'Results'));
    const error = h('div', { class: 'error' });
    detail.replaceChildren(h('div', { class: 'panel' },
      h('h2', {}, `Job #${id} `, status),
      h('div', { class: 'caption' }, `template #${job.template_id}, set #${job.annotation_set_id}, mode ${job.mode}, solver ${job.solver}${job.prior_id ? `, prior #${job.prior_id}` : ''}, ${job.params.robust ? 'robust clicks' : 'every click trusted'}`),
      bar, step, error, h('p', {}, cancel, ' ', results)),
    h('div', { class: 'charts' }, energy, distortion),
    h('table', {}, h('thead', {}, h('tr', {}, ...COLUMNS.map(([t, help]) => h('th', { title: help }, t)))), table),
    h('details', { id: 'job-columns' }, h('summary', {}, 'What the columns mean'), h('dl', {}, ...COLUMNS.flatMap(([t, help]) => [h('dt', {}, t), h('dd', {}, help)]))));

    function update() {
      status.textContent = job.status;
      status.className = `status-${job.status}`;
      detail.dataset.status = job.status;
      const total = job.progress.steps_total || job.params.steps;
      const last = records[records.length - 1];
      const done = last ? last.step : 0;
      bar.max = String(total);
      bar.value = String(done);
      shown = { id: String(id), status: job.status, done, total };
      syncRow();
      // The job's own time once it has ended; until then its steps' time.
      const ended = FINAL.includes(job.status) && job.started_at && job.finished_at;
      const seconds = ended ? (Date.parse(job.finished_at) - Date.parse(job.started_at)) / 1000 : records.reduce((sum, r) => sum + r.seconds, 0);
      const time = ended ? `the job took ${fmt(seconds)} s` : `${fmt(seconds)} s so far`;
      step.textContent = last ? `η step ${last.step} of ${last.of} (η = ${optional(last.eta)}), ${plural(last.iterations, 'iteration')}, ${stopReason(last.stop_reason)}; ${time}` : 'waiting for the first η step…';
      error.textContent = job.error || '';
      cancel.disabled = FINAL.includes(job.status) || job.cancel_requested;
      results.hidden = job.status !== 'succeeded';
      const series = (name, color, f) => ({ name, color, values: records.map(f) });
      lineChart(energy, 'energy (log scale)', [
        series('total', '#222', (r) => r.energy.total), series('deform', '#1e88e5', (r) => r.energy.deform),
        series('position', '#43a047', (r) => r.energy.position), series('stiffness', '#e53935', (r) => r.energy.stiffness),
      ], { log: true });
      lineChart(distortion, 'max distortion', [series('max', '#8e24aa', (r) => r.max_distortion), ...(records.some((r) => r.bound) ? [series('bound', '#999', (r) => r.bound ?? NaN)] : [])]);
      table.replaceChildren(...records.map((r) => h('tr', {},
        ...[r.step, optional(r.eta), r.iterations, stopReason(r.stop_reason), fmt(r.energy.total), fmt(r.reprojection_rmse_px), fmt(r.max_distortion), optional(r.bound), r.flipped_tets, optional(r.suspect_clicks), fmt(r.stiffness.mean)]
          .map((v, k) => h('td', k === 3 && r.stop_reason === 'max_iter' ? { class: 'warn' } : {}, String(v))))));
    }
    update();
    followEvents(id, (name, data) => {
      if (data.attempt !== undefined && data.attempt !== attempt) {
        attempt = data.attempt;
        records = [];
      }
      if (name === 'progress') records.push(data);
      else if (name === 'state') {
        job = { ...job, status: data.status, error: data.error };
      }
      update();
      if (name === 'state' && FINAL.includes(data.status)) {
        guard(async () => { job = await get(`/v1/jobs/${id}`); update(); await listJobs(); });
      }
    }, signal);
  }

  const templates = await all('/v1/templates');
  options(templateSelect, templates.map((t) => [t.id, `#${t.id} ${t.name}`]), params.template || templates[templates.length - 1]?.id);
  await loadSets();
  await listJobs();
  if (params.job) await showJob(params.job);
  const onHash = () => { const id = hashParams().job; if (id) guard(async () => { await listJobs(); await showJob(id); }); };
  window.addEventListener('hashchange', onHash);
  return () => { window.removeEventListener('hashchange', onHash); following?.abort(); };
}
