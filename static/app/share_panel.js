// The share panel of a job's or an experiment's page (signed in): makes a read-only link
// (POST /shares), shows it once, lists the links (GET /shares) and revokes one
// (POST /shares/{id}/revoke); each call carries the session's CSRF token.
const panel = document.getElementById('share-panel');
const csrf = document.querySelector('meta[name="csrf-token"]')?.content || '';
const statusEl = document.getElementById('share-status');
const list = document.getElementById('share-list');
const STATE_TEXT = { active: 'Active', revoked: 'Revoked', expired: 'Expired' };

async function call(method, url, body) {
  const res = await fetch(url, {
    method, credentials: 'same-origin', cache: 'no-store',
    headers: { 'X-CSRF-Token': csrf, ...(body ? { 'Content-Type': 'application/json' } : {}) },
    body: body ? JSON.stringify(body) : undefined,
  });
  const data = await res.json().catch(() => ({}));
  if (!res.ok) throw new Error(data.detail || `HTTP ${res.status}`);
  return data;
}

function when(iso) {
  return new Date(iso).toLocaleString(undefined, { dateStyle: 'medium', timeStyle: 'short' });
}

async function refresh() {
  const q = new URLSearchParams({ kind: panel.dataset.kind, target_id: panel.dataset.target });
  const { items } = await call('GET', `/shares?${q}`);
  list.hidden = !items.length;
  list.tBodies[0].replaceChildren(...items.map((s) => {
    const tr = document.createElement('tr');
    tr.dataset.share = s.id;
    tr.dataset.state = s.state;
    for (const text of [when(s.created_at), when(s.expires_at), STATE_TEXT[s.state] || s.state]) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
    }
    const td = document.createElement('td');
    if (s.state === 'active') {
      const b = document.createElement('button');
      b.type = 'button';
      b.textContent = 'Revoke';
      b.setAttribute('aria-label', `Revoke the link made ${when(s.created_at)}`);
      b.addEventListener('click', async () => {
        b.disabled = true;
        try {
          await call('POST', `/shares/${encodeURIComponent(s.id)}/revoke`);
          statusEl.textContent = 'The link is revoked: it opens nothing from now on.';
          await refresh();
        } catch (err) {
          statusEl.textContent = `Could not revoke the link: ${err.message}`;
          b.disabled = false;
        }
      });
      td.append(b);
    }
    tr.append(td);
    return tr;
  }));
}

document.getElementById('share-make').addEventListener('click', async () => {
  try {
    const made = await call('POST', '/shares', {
      kind: panel.dataset.kind, target_id: panel.dataset.target,
      lifetime_s: Number(document.getElementById('share-lifetime').value),
    });
    const input = document.getElementById('share-link');
    input.value = new URL(made.url, window.location.origin).href;
    document.getElementById('share-made').hidden = false;
    input.select();
    statusEl.textContent = `Link made; it works until ${when(made.expires_at)} unless you revoke it.`;
    await refresh();
  } catch (err) {
    statusEl.textContent = `Could not make the link: ${err.message}`;
  }
});

refresh().catch((err) => { statusEl.textContent = `Could not list the links: ${err.message}`; });
