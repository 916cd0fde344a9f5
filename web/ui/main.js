// The page: the token field, the navigation and the hash router
// (`#/view?param=value`); each view module exports `mount(root, params)`,
// which may return a function that tears the view down. A view follows its
// own parameters' changes; the router only switches views.

import { setToken, token } from './api.js';
import { hashParams, toastError } from './dom.js';

const VIEWS = {
  templates: () => import('./view-templates.js'),
  annotate: () => import('./view-annotate.js'),
  jobs: () => import('./view-jobs.js'),
  results: () => import('./view-results.js'),
  priors: () => import('./view-priors.js'),
};

let unmount = null;
let current = null;

async function route() {
  const name = (location.hash.match(/^#\/(\w+)/) || [])[1] || 'templates';
  const view = VIEWS[name] ? name : 'templates';
  if (view === current) return;
  current = view;
  for (const a of document.querySelectorAll('nav a')) a.classList.toggle('active', a.dataset.view === view);
  if (unmount) unmount();
  unmount = null;
  const root = document.getElementById('view');
  root.replaceChildren();
  root.className = `view-${view}`;
  const module = await VIEWS[view]();
  try {
    unmount = (await module.mount(root, hashParams())) || null;
  } catch (e) {
    toastError(e);
    if (e.status === 401) input.focus();
  }
}

const input = document.getElementById('token');
input.value = token();
input.addEventListener('change', () => {
  setToken(input.value.trim());
  current = null;
  route();
});
window.addEventListener('hashchange', route);
route();
