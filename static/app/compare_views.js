// What the shared pages and the runs view have in common: several 3D views (the service's one
// viewer) moving together while the box is ticked, and loss curves (loss_chart.js), each from
// the address its page's config names.
import { createViewer, linkViews } from '/app/lib/viewer.js';
import { drawLossChart } from '/app/lib/loss_chart.js';

// cfg.losses: [{ id, url, title, terms?, height? }]; onGone() when an address answers 404.
export async function drawLosses(losses, state, { onGone = () => {} } = {}) {
  await Promise.all((losses || []).map(async (l) => {
    const el = document.getElementById(l.id);
    if (!el) return;
    try {
      const res = await fetch(l.url, { credentials: 'same-origin', cache: 'no-store' });
      if (res.status === 404) { onGone(); return; }
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      el.replaceChildren();
      const { points } = drawLossChart(el, await res.json(), { title: l.title, terms: l.terms, height: l.height });
      el.dataset.count = String(Math.max(0, ...Object.values(points)));
      state.lossDraws = (state.lossDraws || 0) + 1;
    } catch (err) {
      el.textContent = `No loss curve: ${err.message}`;
    }
  }));
  document.body.dataset.lossesReady = '1';
}

// views: [{ key, url }] drawn into #view-<key> canvas; the #sync box and #reset-view button.
export async function startViews(views, state) {
  if (!views || !views.length) return;
  const statusEl = document.getElementById('viewer-status');
  try {
    state.views = await Promise.all(views.map((v) => createViewer(
      document.querySelector(`#view-${CSS.escape(v.key)} canvas`), { url: v.url })));
  } catch (err) {
    statusEl.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  const sync = document.getElementById('sync');
  state.group = linkViews(state.views, { enabled: () => sync.checked });
  sync.addEventListener('change', () => { if (sync.checked) state.group.follow(state.views[0]); });
  document.getElementById('reset-view').addEventListener('click', () => state.group.home());
  statusEl.textContent = 'Drag any view to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); the views move together unless you untick the box.';
  state.ready = true;
  document.body.dataset.ready = '1';
}
