// Live job progress: polls /app/jobs/progress.json for every unfinished job on the page and
// updates its bar, caption, status and buttons in place.
const POLL_MS = 1000;

function update(el, p) {
  const status = el.querySelector('[data-role="status"]');
  status.textContent = p.status_text;
  status.className = `status status-${p.status}`;
  const bar = el.querySelector('[data-role="bar"]');
  bar.value = p.percent;
  bar.setAttribute('aria-valuetext', `${p.percent}%: ${p.caption}`);
  const caption = el.querySelector('[data-role="caption"]');
  caption.textContent = p.caption;
  caption.title = p.basis || ''; // what the estimate shown rests on
  caption.dataset.queuePosition = p.queue_position ? String(p.queue_position) : '';
  const cancel = el.querySelector('[data-role="cancel"]');
  if (cancel) cancel.hidden = !p.can_cancel;
  const open = el.querySelector('[data-role="open"]');
  if (open) open.hidden = p.status !== 'succeeded';
  el.dataset.terminal = p.terminal ? '1' : '0';
  el.dataset.status = p.status;
  el.dataset.phase = p.phase || '';
  el.dataset.eta = p.eta_s === null || p.eta_s === undefined ? '' : String(p.eta_s);
  el.dispatchEvent(new CustomEvent('job-progress', { detail: p }));
}

export function watchJobs(elements, { intervalMs = POLL_MS } = {}) {
  const byId = new Map(elements.map((el) => [el.dataset.job, el]));
  async function poll() {
    const ids = [...byId.entries()].filter(([, el]) => el.dataset.terminal !== '1').map(([id]) => id);
    if (!ids.length) return;
    try {
      const res = await fetch(`/app/jobs/progress.json?ids=${ids.join(',')}`, { credentials: 'same-origin', cache: 'no-store' });
      if (res.status === 401) { window.location.assign('/app/login'); return; }
      if (res.ok) {
        for (const p of (await res.json()).jobs) {
          if (!p.missing && byId.has(p.id)) update(byId.get(p.id), p);
        }
      }
    } catch (err) {
      console.warn('progress poll failed', err);
    }
    setTimeout(poll, intervalMs);
  }
  setTimeout(poll, intervalMs);
}
