// The new-job form: add and remove category rows, keeping every control labelled; no more rows
// than the scene has categories to offer (`data-max` of the add button), since a category
// chosen twice is refused.
export function initPromptRows() {
  const rows = document.getElementById('prompt-rows');
  const template = document.getElementById('row-template');
  const add = document.getElementById('add-row');
  if (!rows || !template || !add) return;

  const max = Number(add.dataset.max || Infinity);

  function renumber() {
    add.hidden = rows.querySelectorAll('.prompt-row').length >= max;
    Array.from(rows.querySelectorAll('.prompt-row')).forEach((row, i) => {
      const n = i + 1;
      const [catLabel, promptLabel] = row.querySelectorAll('label');
      const select = row.querySelector('select');
      const input = row.querySelector('input');
      select.id = `category-${n}`; catLabel.htmlFor = select.id; catLabel.textContent = `Category ${n}`;
      input.id = `prompt-${n}`; promptLabel.htmlFor = input.id; promptLabel.textContent = `Prompt ${n}`;
      row.querySelector('.remove-row').setAttribute('aria-label', `Remove row ${n}`);
    });
  }

  rows.addEventListener('click', (e) => {
    const btn = e.target.closest('.remove-row');
    if (!btn) return;
    const all = rows.querySelectorAll('.prompt-row');
    const row = btn.closest('.prompt-row');
    if (all.length === 1) {
      row.querySelector('select').value = '';
      row.querySelector('input').value = '';
    } else {
      row.remove();
    }
    renumber();
    (add.hidden ? rows.querySelector('.prompt-row select') : add).focus();
  });
  add.addEventListener('click', () => {
    if (rows.querySelectorAll('.prompt-row').length >= max) return;
    rows.appendChild(template.content.cloneNode(true));
    renumber();
    rows.querySelector('.prompt-row:last-child select').focus();
  });
  renumber();
}
