// The new-experiment form: choosing a scene shows its categories (the scene form's GET), and
// the run-time estimate follows the form's values (GET estimate.json with the form's fields).
const cfg = JSON.parse(document.getElementById('page-config').textContent);
const sceneChoice = document.getElementById('scene-choice');
if (sceneChoice) {
  sceneChoice.addEventListener('change', () => sceneChoice.form.submit());
  document.getElementById('scene-go').hidden = true;
}

const form = document.getElementById('experiment-form');
const box = document.getElementById('estimate');
let timer = null;
let asked = 0;

function show(est) {
  const total = box.querySelector('[data-role="total"]');
  total.textContent = est.total_text;
  total.title = est.basis || '';
  const list = box.querySelector('[data-role="variants"]');
  list.replaceChildren(...est.variants.map((v) => {
    const li = document.createElement('li');
    li.dataset.variant = v.variant;
    li.dataset.seconds = String(v.seconds);
    li.textContent = v.text;
    li.title = v.basis || '';
    return li;
  }));
}

async function refresh() {
  const params = new URLSearchParams(new FormData(form));
  params.delete('csrf_token');      // the token stays out of addresses and logs
  params.delete('idempotency_key');
  const mine = ++asked;
  try {
    const res = await fetch(`${cfg.estimate}?${params}`, { credentials: 'same-origin', cache: 'no-store' });
    if (mine !== asked) return;     // a newer question is on its way
    if (res.status === 401) { window.location.assign('/app/login'); return; }
    const body = await res.json();
    if (res.ok) show(body);
    else {
      box.querySelector('[data-role="total"]').textContent = `No estimate yet: ${body.detail}`;
      box.querySelector('[data-role="variants"]').replaceChildren();
    }
    box.dataset.asked = String(mine);
  } catch (err) {
    console.warn('estimate failed', err);
  }
}

if (form && box) {
  const later = () => { clearTimeout(timer); timer = setTimeout(refresh, 250); };
  form.addEventListener('input', later);
  form.addEventListener('change', later);
}
