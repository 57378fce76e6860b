// An experiment's page, updated in place from its status JSON (no reload): the counts, the time
// left (the service's one estimator, its basis on hover), the bars, every grid cell, the
// failures, and, as jobs succeed, Table 2 with the spread over seeds (fetched as the server
// renders it) and the gallery. The gallery shows, for the run and seed picked, the original
// (GET /scenes/{id}/mesh.glb) and each variant's result (GET /jobs/{id}/result.glb) in the
// service's one viewer, all moving together while the box is ticked; a variant whose job has
// not finished shows its status until its result arrives. Under each result its loss curve
// (GET /jobs/{id}/losses, drawn by loss_chart.js).
import { createViewer, linkViews } from '/app/lib/viewer.js';
import { drawLossChart } from '/app/lib/loss_chart.js';
import { copyCameraPose } from '/app/lib/shared/camera_pose.js';

const POLL_MS = 1000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const box = document.getElementById('experiment-status');
const state = { ready: false, views: [], group: null, builds: 0, polls: 0, cells: cfg.cells || [] };
window.appGallery = state; // read by the browser tests (readiness, what is shown)

// --- status: counts, time left, bars, cells, failures ----------------------------------------
function showFailures(failures) {
  const holder = document.getElementById('failures-box');
  if (!failures.length) {
    const p = document.createElement('p');
    p.id = 'failures';
    p.textContent = 'No job has failed.';
    holder.replaceChildren(p);
    return;
  }
  const ul = document.createElement('ul');
  ul.id = 'failures';
  for (const f of failures) {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = `/app/jobs/${encodeURIComponent(f.job_id)}`;
    a.textContent = `Run ${f.run}, ${f.variant}, seed ${f.seed}`;
    li.append(a, `: ${f.reason}`);
    ul.append(li);
  }
  holder.replaceChildren(ul);
}

function update(s) {
  const status = box.querySelector('[data-role="status"]');
  status.textContent = s.status_text;
  status.className = `status status-${s.status}`;
  box.querySelector('[data-role="counts"]').textContent = s.counts_text;
  const eta = box.querySelector('[data-role="eta"]');
  eta.textContent = s.eta_text;
  eta.title = s.eta_basis || '';
  if (s.eta_seconds === null || s.eta_seconds === undefined) delete eta.dataset.seconds;
  else eta.dataset.seconds = String(s.eta_seconds);
  box.querySelector('[data-role="bar"]').value = s.percent;
  for (const v of s.variants) {
    const row = document.querySelector(`#variant-progress tr[data-variant="${CSS.escape(v.variant)}"]`);
    if (!row) continue;
    row.querySelector('[data-role="bar"]').value = v.percent;
    row.querySelector('[data-role="caption"]').textContent = v.text;
  }
  for (const c of s.cells) {
    const sel = `#matrix a[data-run="${c.run}"][data-variant="${CSS.escape(c.variant)}"][data-seed="${c.seed}"]`;
    const a = document.querySelector(sel);
    if (!a) continue;
    a.querySelector('[data-role="status"]').textContent = c.status_text;
    a.className = `cell status-${c.status}`;
    a.setAttribute('aria-label', `Run ${c.run}, ${c.variant}, seed ${c.seed}: ${c.status_text}`);
  }
  showFailures(s.failures || []);
  if (s.terminal) {
    box.dataset.terminal = '1';
    for (const f of box.querySelectorAll('form[data-role="cancel"]')) f.remove();
  }
}

// --- Table 2 and the spread over seeds, as the server renders them ---------------------------
let tablesShown = cfg.succeeded;
async function refreshTables(succeeded) {
  if (succeeded === tablesShown) return;
  const res = await fetch(cfg.tables, { credentials: 'same-origin', cache: 'no-store' });
  if (!res.ok) return;
  document.getElementById('experiment-tables').innerHTML = await res.text();
  tablesShown = succeeded;
  document.body.dataset.tablesShown = String(succeeded);
}

// --- the gallery ------------------------------------------------------------------------------
const gallery = cfg.gallery;
const tilesEl = document.getElementById('gallery-tiles');
const statusEl = document.getElementById('viewer-status');
const chosen = gallery ? { run: gallery.run, seed: gallery.seed } : null;

function tilesFor(cells) {
  const mine = cells.filter((c) => c.run === chosen.run && c.seed === chosen.seed);
  const byVariant = new Map(mine.map((c) => [c.variant, c]));
  const tiles = [{ key: 'original', label: 'Original', job: null, status: 'succeeded',
    url: gallery.originals[String(chosen.run)] }];
  gallery.variants.forEach((v, i) => {
    const c = byVariant.get(v);
    if (!c) return;
    tiles.push({ key: `v${i + 1}`, label: v, job: c.job_id, status: c.status, statusText: c.status_text,
      url: c.status === 'succeeded' ? `/jobs/${encodeURIComponent(c.job_id)}/result.glb` : null });
  });
  return tiles;
}

// What the gallery shows, to tell when a finished job adds a result.
const signature = (tiles) => tiles.map((t) => `${t.job}:${t.url ? 1 : 0}`).join(' ');

function figure(t) {
  const fig = document.createElement('figure');
  fig.className = 'view';
  fig.id = `view-${t.key}`;
  fig.dataset.variant = t.label;
  fig.dataset.status = t.status;
  if (t.job) fig.dataset.job = t.job;
  const cap = document.createElement('figcaption');
  if (t.job) {
    const a = document.createElement('a');
    a.href = `/app/jobs/${encodeURIComponent(t.job)}`;
    a.textContent = t.label;
    cap.append(a);
  } else {
    cap.textContent = t.label;
  }
  fig.append(cap);
  if (t.url) {
    const canvas = document.createElement('canvas');
    canvas.tabIndex = 0;
    canvas.setAttribute('aria-label', `3D view: ${t.label}; drag to orbit, scroll to zoom; keys: Shift+arrows orbit, arrows pan, + and - zoom, Home resets`);
    fig.append(canvas);
    if (t.job) {
      const loss = document.createElement('div');
      loss.className = 'loss-box';
      loss.dataset.job = t.job;
      loss.dataset.label = t.label;
      loss.innerHTML = '<small>Loading the loss curve…</small>';
      fig.append(loss);
    }
  } else {
    const wait = document.createElement('p');
    wait.className = 'pending';
    wait.dataset.role = 'pending';
    wait.textContent = `${t.statusText}: the result appears here when the job finishes.`;
    fig.append(wait);
  }
  return fig;
}

async function drawLosses(build) {
  const boxes = [...tilesEl.querySelectorAll('.loss-box[data-job]')];
  await Promise.all(boxes.map(async (el) => {
    try {
      const res = await fetch(`/jobs/${encodeURIComponent(el.dataset.job)}/losses`, { credentials: 'same-origin', cache: 'no-store' });
      if (!res.ok) throw new Error(`HTTP ${res.status}`);
      const losses = await res.json();
      if (build !== state.builds) return;
      el.replaceChildren();
      drawLossChart(el, losses, { title: `Loss per iteration of ${el.dataset.label}`, height: 200 });
    } catch (err) {
      el.textContent = `No loss curve: ${err.message}`;
    }
  }));
  if (build === state.builds) document.body.dataset.lossesReady = '1';
}

let shownSignature = null;
async function showGallery(cells, { force = false } = {}) {
  if (!gallery) return;
  const tiles = tilesFor(cells);
  const sig = signature(tiles);
  if (!force && sig === shownSignature) {
    // same results: only the waiting tiles' status words change
    for (const t of tiles) {
      const p = tilesEl.querySelector(`#view-${CSS.escape(t.key)} [data-role="pending"]`);
      if (p) p.textContent = `${t.statusText}: the result appears here when the job finishes.`;
    }
    return;
  }
  shownSignature = sig;
  state.builds += 1;
  const build = state.builds;
  state.ready = false;
  document.body.dataset.galleryReady = '0';
  document.body.dataset.lossesReady = '0';
  // the pose the researcher left, kept when a new result joins the same room and seed
  const old = state.views.find((v) => !v.atHome) || null;
  const keepPose = old && !force;
  const pose = keepPose ? { camera: old.camera.clone(), controls: { target: old.controls.target.clone() } } : null;
  for (const v of state.views) {
    v.dispose();
    v.renderer.forceContextLoss();
  }
  state.views = [];
  state.group = null;
  tilesEl.replaceChildren(...tiles.map(figure));
  document.getElementById('gallery-caption').textContent = `Run ${chosen.run}, seed ${chosen.seed}: the original and each variant's result, one room seen from one camera; under each result, its loss per iteration (semantic, forbidden and regularisation terms, the categories one after another). Results appear as their jobs finish.`;
  document.body.dataset.gallerySeed = String(chosen.seed);
  document.body.dataset.galleryRun = String(chosen.run);
  const drawn = tiles.filter((t) => t.url);
  statusEl.textContent = 'Loading the meshes…';
  let views;
  try {
    views = await Promise.all(drawn.map((t) => createViewer(
      tilesEl.querySelector(`#view-${CSS.escape(t.key)} canvas`), { url: t.url })));
  } catch (err) {
    if (build === state.builds) statusEl.textContent = `Could not load the meshes: ${err.message}`;
    return;
  }
  if (build !== state.builds) { for (const v of views) v.dispose(); return; }
  state.views = views;
  const sync = document.getElementById('sync');
  state.group = linkViews(views, { enabled: () => sync.checked });
  if (pose) {
    for (const v of views) { copyCameraPose(v, pose); v.atHome = false; v.render(); }
  }
  const waiting = tiles.length - drawn.length;
  statusEl.textContent = `Drag any view to orbit and scroll to zoom (keyboard: Shift+arrows orbit, arrows pan, + and - zoom); all ${views.length} views move together unless you untick the box.`
    + (waiting ? ` ${waiting} result${waiting === 1 ? '' : 's'} still to come.` : '');
  state.ready = true;
  document.body.dataset.galleryReady = '1';
  drawLosses(build);
}

function choose() {
  const seedPicker = document.getElementById('seed-picker');
  const runPicker = document.getElementById('run-picker');
  chosen.seed = Number(seedPicker.value);
  if (runPicker) chosen.run = Number(runPicker.value);
  const url = new URL(window.location.href);
  url.searchParams.set('seed', String(chosen.seed));
  if (runPicker) url.searchParams.set('run', String(chosen.run));
  window.history.replaceState(null, '', url);
  showGallery(state.cells, { force: true });
}

if (gallery) {
  document.getElementById('seed-picker').addEventListener('change', choose);
  const runPicker = document.getElementById('run-picker');
  if (runPicker) runPicker.addEventListener('change', choose);
  const sync = document.getElementById('sync');
  sync.addEventListener('change', () => {
    if (sync.checked && state.group && state.views.length) state.group.follow(state.views[0]);
  });
  document.getElementById('reset-view').addEventListener('click', () => { if (state.group) state.group.home(); });
}

// --- polling ----------------------------------------------------------------------------------
async function poll() {
  let done = false;
  try {
    const res = await fetch(cfg.status, { credentials: 'same-origin', cache: 'no-store' });
    if (res.status === 401) { window.location.assign('/app/login'); return; }
    if (res.ok) {
      const s = await res.json();
      state.polls += 1;
      state.cells = s.cells;
      update(s);
      showGallery(s.cells);
      await refreshTables(s.succeeded);
      done = s.terminal;
    }
  } catch (err) {
    console.warn('experiment poll failed', err);
  }
  if (!done) setTimeout(poll, POLL_MS);
}

showGallery(state.cells);
if (!cfg.terminal) setTimeout(poll, POLL_MS);
