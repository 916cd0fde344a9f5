// The fauna HTTP API (openapi.yaml): every request carries the session's token.

const TOKEN_KEY = 'fauna.token';

export const token = () => sessionStorage.getItem(TOKEN_KEY) || '';

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

/** A non-2xx answer: `{error: {code, message, details}}`; its `message` is the server's, in words. */
export class ApiError extends Error {
  constructor(status, error) {
    super(error.message);
    this.status = status;
    this.code = error.code;
    this.details = error.details;
  }
}

export async function request(method, path, { json, body, type, signal } = {}) {
  const headers = new Headers();
  if (token()) headers.set('Authorization', `Bearer ${token()}`);
  if (json !== undefined) {
    body = JSON.stringify(json);
    type = 'application/json';
  }
  if (type) headers.set('Content-Type', type);
  const response = await fetch(path, { method, headers, body, signal });
  if (!response.ok) {
    let error;
    try {
      error = (await response.json()).error;
    } catch {
      error = { code: `http_${response.status}`, message: response.statusText, details: null };
    }
    throw new ApiError(response.status, error);
  }
  return response;
}

export const get = async (path) => (await request('GET', path)).json();
export const getBytes = async (path) => (await request('GET', path)).arrayBuffer();
export const post = async (path, json) => (await request('POST', path, { json })).json();
export const remove = (path) => request('DELETE', path);

/** Every item of a paginated list (`items`, `next_after`). */
export async function all(path) {
  const items = [];
  let after = null;
  do {
    const sep = path.includes('?') ? '&' : '?';
    const page = await get(after === null ? path : `${path}${sep}after=${after}`);
    items.push(...page.items);
    after = page.next_after;
  } while (after !== null);
  return items;
}

/** Saves a file fetched with the token (a plain link could not send it). */
export async function download(path, name) {
  saveBlob(await (await request('GET', path)).blob(), name);
}

/** Offers `blob` to the user as a file `name`. */
export function saveBlob(blob, name) {
  const url = URL.createObjectURL(blob);
  const a = Object.assign(document.createElement('a'), { href: url, download: name });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/**
 * Follows a job's Server-Sent Events (read with fetch so the token header is
 * sent): calls `onEvent(name, data)` per event until the stream ends (after
 * the final state) or `signal` aborts; resumes after dropped connections.
 */
export async function followEvents(jobId, onEvent, signal) {
  let last = null;
  for (;;) {
    const query = last === null ? '' : `?after=${last}`;
    let finished = false;
    try {
      const response = await request('GET', `/v1/jobs/${jobId}/events${query}`, { signal });
      const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
      let buffer = '';
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value.replace(/\r\n/g, '\n');
        let end;
        while ((end = buffer.indexOf('\n\n')) >= 0) {
          const block = buffer.slice(0, end);
          buffer = buffer.slice(end + 2);
          const event = { name: 'message', data: '' };
          for (const line of block.split('\n')) {
            const colon = line.indexOf(':');
            if (colon <= 0) continue; // comments (keep-alives) and blank lines
            const field = line.slice(0, colon);
            const text = line.slice(colon + 1).replace(/^ /, '');
            if (field === 'event') event.name = text;
            else if (field === 'data') event.data += text;
            else if (field === 'id') event.id = Number(text);
          }
          if (event.id !== undefined) last = event.id;
          if (event.data) {
            const data = JSON.parse(event.data);
            onEvent(event.name, data);
            if (event.name === 'state' && ['succeeded', 'failed', 'cancelled'].includes(data.status)) {
              finished = true;
            }
          }
        }
      }
    } catch (e) {
      if (signal.aborted || e instanceof ApiError) return;
    }
    if (finished || signal.aborted) return;
    await new Promise((resolve) => setTimeout(resolve, 1000));
  }
}
