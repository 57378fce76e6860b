// A study's page: polls its status JSON for participants, choices per pair and Table 1, and
// reloads Table 1's picture whenever the number of choices changes.
const POLL_MS = 2000;
const cfg = JSON.parse(document.getElementById('page-config').textContent);
let choices = Number(document.querySelector('#study-counts [data-role="choices"]').textContent);

function cell(text, num) {
  const td = document.createElement('td');
  td.textContent = text;
  if (num) td.className = 'num';
  return td;
}

function update(s) {
  for (const k of ['started', 'finished', 'choices']) {
    document.querySelector(`#study-counts [data-role="${k}"]`).textContent = s[k];
  }
  for (const p of s.pairs) {
    const row = document.querySelector(`#pairs tr[data-pair="${p.id}"]`);
    if (!row) continue;
    row.querySelector('[data-role="assigned"]').textContent = p.assigned;
    row.querySelector('[data-role="judged"]').textContent = p.judged;
  }
  const body = document.querySelector('#table1 tbody');
  body.replaceChildren(...s.table1.map((r) => {
    const tr = document.createElement('tr');
    tr.append(cell(r.comparison), cell(r.dataset), cell(r.n, true), cell(r.k, true),
      cell(r.rate, true), cell(r.ci), cell(r.p, true));
    return tr;
  }));
  if (s.choices !== choices) {
    choices = s.choices;
    document.getElementById('table1-picture').src = `${cfg.picture}?choices=${choices}`;
  }
}

async function poll() {
  try {
    const res = await fetch(cfg.status, { credentials: 'same-origin', cache: 'no-store' });
    if (res.status === 401) { window.location.assign('/app/login'); return; }
    if (res.ok) update(await res.json());
  } catch (err) {
    console.warn('study poll failed', err);
  }
  setTimeout(poll, POLL_MS);
}

setTimeout(poll, POLL_MS);
