// Reads the web app's binary meshes (layout documented in webapp/geometry.py).
const MESH_MAGIC = 'LSM1';
const COLORS_MAGIC = 'LSC1';

function magic(view) {
  return String.fromCharCode(view.getUint8(0), view.getUint8(1), view.getUint8(2), view.getUint8(3));
}

const pad4 = (n) => n + ((4 - (n % 4)) % 4);

async function fetchBuffer(url) {
  const res = await fetch(url, { credentials: 'same-origin' });
  if (!res.ok) {
    let detail = `HTTP ${res.status}`;
    try { detail = (await res.json()).detail || detail; } catch (_) { /* not JSON */ }
    throw new Error(detail);
  }
  return res.arrayBuffer();
}

export async function fetchMesh(url) {
  const buf = await fetchBuffer(url);
  const view = new DataView(buf);
  if (magic(view) !== MESH_MAGIC) throw new Error('not a mesh block');
  const n = view.getUint32(4, true);
  const m = view.getUint32(8, true);
  const hasLabels = (view.getUint32(12, true) & 1) === 1;
  let off = 16;
  const positions = new Float32Array(buf, off, n * 3); off += n * 12;
  const colors = new Uint8Array(buf, off, n * 3); off += pad4(n * 3);
  let labels = null;
  if (hasLabels) { labels = new Uint16Array(buf, off, n); off += pad4(n * 2); }
  const faces = new Uint32Array(buf, off, m * 3);
  return { n, m, positions, colors, labels, faces };
}

export async function fetchColors(url) {
  const buf = await fetchBuffer(url);
  const view = new DataView(buf);
  if (magic(view) !== COLORS_MAGIC) throw new Error('not a colour block');
  const n = view.getUint32(4, true);
  return new Uint8Array(buf, 8, n * 3);
}
