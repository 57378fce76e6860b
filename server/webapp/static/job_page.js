// Job page: live status, and for a finished job the original and the result side by side.
import { fetchColors, fetchMesh } from './mesh.js';
import { watchJobs } from './progress.js';
import { RoomView, linkViews } from './viewer.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const state = { ready: false, views: [] };
window.appViewer = state; // read by the browser test (readiness only)

watchJobs([document.getElementById('job-status')]);

async function start() {
  if (!cfg.colors) return;
  const statusEl = document.getElementById('viewer-status');
  let mesh;
  let colors;
  try {
    [mesh, colors] = await Promise.all([fetchMesh(cfg.mesh), fetchColors(cfg.colors)]);
  } catch (err) {
    statusEl.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  const original = new RoomView(document.querySelector('#view-original canvas'), mesh);
  const result = new RoomView(document.querySelector('#view-result canvas'), { ...mesh, colors });
  state.views = [original, result];
  const sync = document.getElementById('sync');
  linkViews(state.views, () => sync.checked);
  document.getElementById('reset-view').addEventListener('click', () => { for (const v of state.views) v.home(); });
  statusEl.textContent = 'Drag to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); both views move together unless you untick the box.';
  state.ready = true;
  document.body.dataset.ready = '1';
}

start();
