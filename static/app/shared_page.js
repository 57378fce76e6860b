// The page a share link opens (a job's or an experiment's), read-only. Everything it fetches
// goes through the link's own routes (/shared/{token}/...): the 3D views of the original and the
// results, the loss curves, and, while the job or the experiment runs, its state; once it ends,
// the page loads again to show the outcome. A link revoked or expired meanwhile says so and
// stops asking.
import { drawLosses, startViews } from './compare_views.js';

const POLL_MS = 2000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const state = { ready: false, views: [], group: null, lossDraws: 0, closed: false };
window.sharedPage = state; // read by the browser test

function closed() {
  state.closed = true;
  const note = document.getElementById('shared-note');
  note.textContent = 'This share link was revoked or has expired.';
  note.className = 'warning';
}

async function poll() {
  try {
    const res = await fetch(cfg.poll, { cache: 'no-store' });
    if (res.status === 404) { closed(); return; }
    if (res.ok) {
      const s = await res.json();
      if (['succeeded', 'failed', 'cancelled'].includes(s.status)) { window.location.reload(); return; }
      await drawLosses(cfg.losses, state, { onGone: closed });
    }
  } catch (err) {
    console.warn('shared page poll failed', err);
  }
  if (!state.closed) setTimeout(poll, POLL_MS);
}

drawLosses(cfg.losses, state, { onGone: closed });
startViews(cfg.views, state);
if (cfg.poll) setTimeout(poll, POLL_MS);
