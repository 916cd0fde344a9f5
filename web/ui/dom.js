// Small DOM helpers shared by the views.

/** `h('div', {class: 'x', onclick}, child, ...)`: an element. */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key.startsWith('on')) el.addEventListener(key.slice(2), value);
    else if (key === 'dataset') Object.assign(el.dataset, value);
    else if (key in el && typeof value !== 'string') el[key] = value;
    else el.setAttribute(key, value === true ? '' : value);
  }
  el.append(...children.flat().filter((c) => c !== null && c !== undefined && c !== false));
  return el;
}

/** A message in the corner, with `title` as its tooltip; errors stay until clicked. */
/**
 * Replaces `parent`'s children with `children`; an element inside it that
 * had the focus hands it to the element at the same place among the new
 * ones, so a re-render (a preview's answer, say) does not drop a keyboard
 * user's place.
 */
export function replaceKeepingFocus(parent, children) {
  const path = [];
  const focused = document.activeElement;
  if (focused !== parent && parent.contains(focused)) {
    for (let el = focused; el !== parent; el = el.parentElement) path.unshift([...el.parentElement.children].indexOf(el));
  }
  parent.replaceChildren(...children);
  if (!path.length) return;
  let el = parent;
  for (const i of path) el = el?.children[i];
  el?.focus();
}

export function toast(message, kind = 'info', title = undefined) {
  const el = h('div', { class: `toast ${kind}`, title, onclick: () => el.remove() }, String(message));
  document.getElementById('toasts').append(el);
  if (kind !== 'error') setTimeout(() => el.remove(), 4000);
}

/** A failure as an error toast: the server's sentence, its status and code (an ApiError's) only in the tooltip. */
export const toastError = (e) => toast(e.message || e, 'error', e.code && `${e.status} ${e.code}`);

/** Runs `work`, showing its error as a toast. */
export async function guard(work) {
  try {
    return await work();
  } catch (e) {
    toastError(e);
    return undefined;
  }
}

/**
 * A form field's inline message, `note` (an element next to it): shows
 * `message` and marks `field` invalid, or with '' clears both; whether the
 * field is valid.
 */
export function fieldNote(field, note, message) {
  note.textContent = message;
  field.setAttribute('aria-invalid', String(Boolean(message)));
  return !message;
}

export const fmt = (x, digits = 3) =>
  typeof x !== 'number' ? String(x) : Math.abs(x) >= 1e4 || (x !== 0 && Math.abs(x) < 1e-3)
    ? x.toExponential(digits - 1) : Number(x.toPrecision(digits)).toString();

/** `x` in plain digits with `digits` significant ones, never in exponent notation: "15.8", "0.000631". */
export function plain(x, digits = 3) {
  if (!x) return '0';
  const places = Math.min(100, Math.max(0, digits - 1 - Math.floor(Math.log10(Math.abs(x)))));
  return x.toFixed(places).replace(/(\.\d*?)0+$/, '$1').replace(/\.$/, '');
}

/** `plural(3, 'suspect click')`: "3 suspect clicks"; `plural(1, 'vertex', 'vertices')`: "1 vertex". */
export const plural = (n, noun, many = `${noun}s`) => `${n} ${n === 1 ? noun : many}`;

/** A size in bytes as "512 bytes", "12.3 kB" or "4.56 MB". */
export const fileSize = (n) => (n < 1e3 ? plural(n, 'byte') : n < 1e6 ? `${fmt(n / 1e3)} kB` : `${fmt(n / 1e6)} MB`);

/** An annotation set in a list: "#3 cat (2 images, 20 clicks)". */
export const setLabel = (s) => `#${s.id} ${s.name ?? ''} (${plural(s.images, 'image')}, ${plural(s.clicks, 'click')})`;

/** Table rows of `[name, value, help?]`: the name as a header, the value with its line of help under it. */
export const factRows = (facts) => facts.map(([name, value, help]) => h('tr', {}, h('th', {}, name),
  h('td', {}, String(value), help ? h('div', { class: 'caption help' }, help) : null)));

/** The query parameters of the page's hash (`#/view?a=1`). */
export function hashParams() {
  const query = location.hash.split('?')[1] || '';
  return Object.fromEntries(new URLSearchParams(query));
}

/** `<select>` options from `[value, label]` pairs. */
export function options(select, pairs, selected) {
  select.replaceChildren(
    ...pairs.map(([value, label]) => h('option', { value: String(value), selected: String(value) === String(selected) }, label)),
  );
}
