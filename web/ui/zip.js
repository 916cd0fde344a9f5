// A ZIP archive of files stored as they are (no compression): Results'
// "Download all" as one file (a browser lets a page start only a few
// downloads at once).

const CRC_TABLE = Uint32Array.from({ length: 256 }, (_, n) => {
  let c = n;
  for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
  return c;
});

function crc32(bytes) {
  let c = 0xffffffff;
  for (const b of bytes) c = CRC_TABLE[(c ^ b) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

/** Little-endian fields (`[value, bytes]`, 2 or 4 bytes each) as bytes. */
function fields(list) {
  const out = new DataView(new ArrayBuffer(list.reduce((sum, [, n]) => sum + n, 0)));
  let at = 0;
  for (const [value, n] of list) {
    if (n === 2) out.setUint16(at, value, true);
    else out.setUint32(at, value, true);
    at += n;
  }
  return new Uint8Array(out.buffer);
}

/** `files` (`[{name, bytes: Uint8Array}]`) as a ZIP archive (a Blob). */
export function zip(files) {
  const parts = [];
  const directory = [];
  let offset = 0;
  for (const { name, bytes } of files) {
    const path = new TextEncoder().encode(name);
    const crc = crc32(bytes);
    // Version 2.0, flag 0x800 (UTF-8 names), stored, no date.
    const common = [[20, 2], [0x800, 2], [0, 2], [0, 2], [0x21, 2], [crc, 4], [bytes.length, 4], [bytes.length, 4], [path.length, 2], [0, 2]];
    const local = fields([[0x04034b50, 4], ...common]);
    parts.push(local, path, bytes);
    directory.push(fields([[0x02014b50, 4], [20, 2], ...common, [0, 2], [0, 2], [0, 2], [0, 4], [offset, 4]]), path);
    offset += local.length + path.length + bytes.length;
  }
  const size = directory.reduce((sum, p) => sum + p.length, 0);
  const end = fields([[0x06054b50, 4], [0, 2], [0, 2], [files.length, 2], [files.length, 2], [size, 4], [offset, 4], [0, 2]]);
  return new Blob([...parts, ...directory, end], { type: 'application/zip' });
}
