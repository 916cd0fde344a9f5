// Annotate's drafts, kept in the browser's IndexedDB so that leaving the tab
// or reloading the page loses nothing: one draft per template (its photos'
// pairs, template views, the set it was opened from, the set name) and the
// photos' files beside it, each written once.

const DB = 'fauna-annotate';

let opened = null;
function db() {
  opened ??= new Promise((resolve, reject) => {
    const request = indexedDB.open(DB, 1);
    request.onupgradeneeded = () => {
      request.result.createObjectStore('drafts');
      request.result.createObjectStore('photos');
    };
    request.onsuccess = () => resolve(request.result);
    request.onerror = () => reject(request.error);
  });
  return opened;
}

/** Runs `work(stores)` in one transaction over `names`; resolves with its result once committed. */
async function transact(names, mode, work) {
  const tx = (await db()).transaction(names, mode);
  const stores = names.map((n) => tx.objectStore(n));
  const request = work(...stores);
  return new Promise((resolve, reject) => {
    tx.oncomplete = () => resolve(request?.result);
    tx.onerror = () => reject(tx.error);
    tx.onabort = () => reject(tx.error);
  });
}

const range = (templateId) => IDBKeyRange.bound(`${templateId}/`, `${templateId}/\uffff`);

/** Template `templateId`'s draft, each photo with its `file` (a Blob, or null), or null. */
export async function loadDraft(templateId) {
  const files = new Map();
  const draft = await transact(['drafts', 'photos'], 'readonly', (drafts, photos) => {
    photos.openCursor(range(templateId)).onsuccess = (e) => {
      const cursor = e.target.result;
      if (!cursor) return;
      files.set(cursor.key.slice(`${templateId}/`.length), cursor.value);
      cursor.continue();
    };
    return drafts.get(String(templateId));
  });
  return draft ? { ...draft, photos: draft.photos.map((p) => ({ ...p, file: files.get(p.id) ?? null })) } : null;
}

/** Keeps the files of `photos` (`[{id, file}]`) as template `templateId`'s, in place of the ones kept before. */
export function keepPhotos(templateId, photos) {
  return transact(['photos'], 'readwrite', (store) => {
    store.delete(range(templateId));
    for (const p of photos) if (p.file) store.put(p.file, `${templateId}/${p.id}`);
  });
}

/** Keeps `draft` (plain data: its photos without their files) as template `templateId`'s. */
export function saveDraft(templateId, draft) {
  return transact(['drafts'], 'readwrite', (drafts) => drafts.put(draft, String(templateId)));
}
