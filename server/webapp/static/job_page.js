// Job page: live status, and for a finished job the original (GET /scenes/{id}/mesh.glb) and
// the result (GET /jobs/{id}/result.glb) side by side in the service's one viewer, moving
// together while the box is ticked. Both come from the JSON API, authorised by the session.
import { createViewer, linkViews } from '/app/lib/viewer.js';
import { watchJobs } from './progress.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const state = { ready: false, views: [], group: null };
window.appViewer = state; // read by the browser test (readiness only)

watchJobs([document.getElementById('job-status')]);

async function start() {
  if (!cfg.result) return;
  const statusEl = document.getElementById('viewer-status');
  try {
    state.views = await Promise.all([
      createViewer(document.querySelector('#view-original canvas'), { url: cfg.mesh }),
      createViewer(document.querySelector('#view-result canvas'), { url: cfg.result }),
    ]);
  } catch (err) {
    statusEl.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  const sync = document.getElementById('sync');
  state.group = linkViews(state.views, { enabled: () => sync.checked });
  sync.addEventListener('change', () => { if (sync.checked) state.group.follow(state.views[0]); });
  document.getElementById('reset-view').addEventListener('click', () => state.group.home());
  statusEl.textContent = 'Drag to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); both views move together unless you untick the box.';
  state.ready = true;
  document.body.dataset.ready = '1';
}

start();
