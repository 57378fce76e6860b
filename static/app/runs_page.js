// The runs view: the compared jobs' loss curves (GET /jobs/{id}/losses) and results in 3D
// (GET /jobs/{id}/result.glb), moving together; a box hides the settings that do not differ.
import { drawLosses, startViews } from './compare_views.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const state = { ready: false, views: [], group: null, lossDraws: 0 };
window.runsView = state; // read by the browser test

const only = document.getElementById('only-differing');
if (only) {
  only.addEventListener('change', () => {
    for (const tr of document.querySelectorAll('#settings-diff tr[data-differs="0"]')) tr.hidden = only.checked;
  });
}
drawLosses(cfg.losses, state);
startViews(cfg.views, state);
