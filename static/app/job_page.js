// Job page: live status and loss curve (GET /jobs/{id}/losses, drawn by the shared
// loss_chart.js), and for a finished job the original (GET /scenes/{id}/mesh.glb) and the result
// (GET /jobs/{id}/result.glb) side by side in the service's one viewer, moving together while
// the box is ticked; the result view can show the room before or after, and both can fade every
// category but the restyled ones. Everything comes from the JSON API, authorised by the session.
import { categoryColors, createViewer, linkViews } from '/app/lib/viewer.js';
import { drawLossChart } from '/app/lib/loss_chart.js';
import { watchJobs } from './progress.js';

const LOSS_POLL_MS = 2000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const state = { ready: false, views: [], group: null, shows: 'after', highlight: false, lossDraws: 0 };
window.appViewer = state; // read by the browser test (readiness, what the views show)

const statusEl = document.getElementById('job-status');
watchJobs([statusEl], { intervalMs: 500 }); // one job: a caption per phase, even a short one

// --- the loss curve: polled while the job runs, drawn once more when it ends ---------------------
const chartEl = document.getElementById('loss-chart');
let lastLosses = '';
async function drawLosses() {
  try {
    const res = await fetch(cfg.losses, { credentials: 'same-origin', cache: 'no-store' });
    if (res.ok) {
      const text = await res.text();
      if (text !== lastLosses) {
        lastLosses = text;
        const losses = JSON.parse(text);
        const { points } = drawLossChart(chartEl, losses, {
          terms: ['semantic', 'forbidden', 'regularization'],
          title: 'Loss per iteration: semantic, forbidden and regularisation terms',
        });
        chartEl.dataset.count = String(Math.max(0, ...Object.values(points)));
        state.lossDraws += 1;
      }
    }
  } catch (err) {
    console.warn('loss curve poll failed', err);
  }
}
async function pollLosses() {
  await drawLosses();
  if (statusEl.dataset.terminal !== '1') setTimeout(pollLosses, LOSS_POLL_MS);
}
const phaseLog = document.getElementById('phase-log');
function showTimeline(items) {
  phaseLog.replaceChildren(...(items || []).map((t) => {
    const li = document.createElement('li');
    li.dataset.phase = t.phase;
    li.textContent = t.duration ? `${t.caption} · ${t.duration}` : t.caption;
    return li;
  }));
}
statusEl.addEventListener('job-progress', (e) => {
  showTimeline(e.detail.timeline);
  if (e.detail.terminal) {
    drawLosses();
    showOutcome();
  }
});

// --- the outcome in place: when the job ends, its result sections (3D views, pictures, report,
// downloads, "run again") come from the page as it is now, without reloading this one ---------
async function showOutcome() {
  const box = document.getElementById('job-result');
  if (!box || box.dataset.status === statusEl.dataset.status) return;
  try {
    const res = await fetch(window.location.pathname, { credentials: 'same-origin', cache: 'no-store' });
    if (!res.ok) return;
    const fresh = new DOMParser().parseFromString(await res.text(), 'text/html');
    const outcome = fresh.getElementById('job-result');
    if (!outcome) return;
    box.replaceWith(document.adoptNode(outcome));
    Object.assign(cfg, JSON.parse(fresh.getElementById('page-config').textContent));
    document.getElementById('loss-hint').textContent = fresh.getElementById('loss-hint').textContent;
    start();
  } catch (err) {
    console.warn('could not show the outcome', err);
  }
}
pollLosses();

// --- the 3D views ------------------------------------------------------------------------------
function faded(view, base) {
  // categoryColors fades all but one label; the restyled ones (several) keep `base` as is
  const restyled = new Set(cfg.restyled || []);
  const out = categoryColors(view.labels, {}, { highlight: -1, base });
  for (let i = 0; i < view.labels.length; i++) {
    if (restyled.has(Math.round(view.labels[i]))) {
      out[3 * i] = base[3 * i]; out[3 * i + 1] = base[3 * i + 1]; out[3 * i + 2] = base[3 * i + 2];
    }
  }
  return out;
}

function recolor() {
  const [original, result] = state.views;
  const before = original.originalColors();
  const resultBase = state.shows === 'before' ? before : result.originalColors();
  const canFade = Boolean(original.labels && result.labels);
  original.setColors(state.highlight && canFade ? faded(original, before) : null);
  if (state.highlight && canFade) result.setColors(faded(result, resultBase));
  else result.setColors(state.shows === 'before' ? before : null);
  document.querySelector('#view-result figcaption').textContent =
    state.shows === 'before' ? 'Result view: before (the original colours)' : 'Result';
}

async function start() {
  if (!cfg.result) return;
  const viewerStatus = document.getElementById('viewer-status');
  try {
    state.views = await Promise.all([
      createViewer(document.querySelector('#view-original canvas'), { url: cfg.mesh }),
      createViewer(document.querySelector('#view-result canvas'), { url: cfg.result }),
    ]);
  } catch (err) {
    viewerStatus.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  const sync = document.getElementById('sync');
  state.group = linkViews(state.views, { enabled: () => sync.checked });
  sync.addEventListener('change', () => { if (sync.checked) state.group.follow(state.views[0]); });
  document.getElementById('reset-view').addEventListener('click', () => state.group.home());
  for (const radio of document.querySelectorAll('input[name="shows"]')) {
    radio.addEventListener('change', () => { if (radio.checked) { state.shows = radio.value; recolor(); } });
  }
  const highlight = document.getElementById('highlight');
  highlight.disabled = !(state.views[0].labels && state.views[1].labels);
  highlight.addEventListener('change', () => { state.highlight = highlight.checked; recolor(); });
  viewerStatus.textContent = 'Drag to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); both views move together unless you untick the box.';
  state.ready = true;
  document.body.dataset.ready = '1';
}

start();
