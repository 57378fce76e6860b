// The scene upload form over XMLHttpRequest: a progress bar while the bytes go up, the API's
// one-sentence error inline, and on success the new scene's page.
const form = document.getElementById('upload-form');
const wrap = document.getElementById('upload-progress-wrap');
const bar = document.getElementById('upload-progress');
const label = document.getElementById('upload-progress-label');
const errorEl = document.getElementById('upload-error');
const button = document.getElementById('upload-button');
const csrf = document.querySelector('meta[name="csrf-token"]').content;

// Where the labels come from follows the labels file input: a file chosen means that file,
// none means the prediction (a scan without labels is never left without any).
const labelsInput = document.getElementById('labels');
labelsInput.addEventListener('change', () => {
  const want = labelsInput.files.length ? 'file' : 'auto';
  form.querySelector(`input[name="labels_source"][value="${want}"]`).checked = true;
});

function showError(text) {
  errorEl.textContent = text;
  errorEl.hidden = false;
  wrap.hidden = true;
  button.disabled = false;
}

form.addEventListener('submit', (e) => {
  e.preventDefault();
  errorEl.hidden = true;
  const data = new FormData(form);
  // Empty optional file inputs would arrive as empty files: leave them out.
  for (const name of ['labels', 'predicted_labels', 'files']) {
    const chosen = data.getAll(name).filter((f) => f.size > 0 || f.name);
    data.delete(name);
    for (const f of chosen) data.append(name, f);
  }
  const xhr = new XMLHttpRequest();
  xhr.open('POST', form.action);
  xhr.setRequestHeader('Accept', 'application/json');
  xhr.setRequestHeader('X-CSRF-Token', csrf);
  xhr.upload.addEventListener('progress', (ev) => {
    if (!ev.lengthComputable) return;
    const pct = Math.round((100 * ev.loaded) / ev.total);
    bar.value = pct;
    label.textContent = pct < 100 ? `Uploading… ${pct}%` : 'Checking the scene…';
  });
  xhr.addEventListener('load', () => {
    let body = {};
    try { body = JSON.parse(xhr.responseText); } catch (_) { /* not JSON */ }
    if (xhr.status === 201 && body.url) {
      bar.value = 100;
      label.textContent = 'Uploaded.';
      window.location.assign(body.url);
    } else {
      showError(body.detail || `The upload failed (HTTP ${xhr.status}).`);
    }
  });
  xhr.addEventListener('error', () => showError('The upload failed: the server could not be reached.'));
  wrap.hidden = false;
  bar.value = 0;
  label.textContent = 'Uploading… 0%';
  button.disabled = true;
  xhr.send(data);
});
