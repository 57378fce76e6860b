// An experiment's page: polls its status JSON, updates the counts, the bars and every grid cell
// in place; when the experiment finishes, reloads once so Table 2 and its picture appear.
const POLL_MS = 1000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const box = document.getElementById('experiment-status');

function update(s) {
  const status = box.querySelector('[data-role="status"]');
  status.textContent = s.status_text;
  status.className = `status status-${s.status}`;
  box.querySelector('[data-role="counts"]').textContent = s.counts_text;
  box.querySelector('[data-role="eta"]').textContent = s.eta_text;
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
}

async function poll() {
  try {
    const res = await fetch(cfg.status, { credentials: 'same-origin', cache: 'no-store' });
    if (res.status === 401) { window.location.assign('/app/login'); return; }
    if (res.ok) {
      const s = await res.json();
      update(s);
      if (s.terminal) { window.location.reload(); return; }
    }
  } catch (err) {
    console.warn('experiment poll failed', err);
  }
  setTimeout(poll, POLL_MS);
}

if (box.dataset.terminal !== '1') setTimeout(poll, POLL_MS);
