// Job page, a textured scan's job: the styled texture on the scan's UVs
// (GET /jobs/{id}/texture.glb, the page config's `texture`) in the result view's place while
// "Show the styled texture" is ticked, moving with the other views. The texture is fetched on
// first use (an atlas can be tens of MB). Fading categories and the Before colours are vertex
// colours (job_page.js), so while either is chosen the vertex-coloured result is shown instead
// and the page says so.
import { createViewer, linkViews } from '/app/lib/viewer.js';
import { copyCameraPose } from '/app/lib/shared/camera_pose.js';

const cfg = JSON.parse(document.getElementById('page-config').textContent);
const page = window.appViewer; // job_page.js's state: its views, group, shows and highlight
const box = document.getElementById('textured');
const figure = document.getElementById('view-texture');
const resultFigure = document.getElementById('view-result');
const note = document.getElementById('texture-status');
const texture = { view: null, loading: null, shown: false };
window.appTexture = texture; // read by the browser test

function whenPageReady() {
  return new Promise((resolve) => {
    const check = () => (page.ready ? resolve() : setTimeout(check, 100));
    check();
  });
}

async function load() {
  const [original] = page.views;
  const view = await createViewer(figure.querySelector('canvas'), { url: cfg.texture });
  if (!view.textured) throw new Error('the styled texture file holds no texture');
  // Linking frames every view afresh; keep the pose the user has.
  const pose = { camera: original.camera.clone(), controls: { target: original.controls.target.clone() } };
  const atHome = original.atHome;
  const sync = document.getElementById('sync');
  page.group = linkViews([...page.views, view], { enabled: () => sync.checked });
  copyCameraPose(original, pose);
  original.atHome = atHome;
  page.group.follow(original);
  original.render();
  return view;
}

async function update() {
  const wanted = box.checked;
  if (wanted && !texture.view) {
    note.textContent = 'Loading the styled texture…';
    try {
      texture.view = await (texture.loading ||= load());
    } catch (err) {
      note.textContent = `Could not load the styled texture: ${err.message}`;
      box.checked = false;
      return;
    }
  }
  const show = box.checked && page.shows === 'after' && !page.highlight;
  figure.hidden = !show;
  resultFigure.hidden = show;
  texture.shown = show;
  if (show) {
    texture.view.resize();
    page.group.follow(page.views[0]);
  } else {
    page.views[1].resize();
    page.group.follow(page.views[0]);
  }
  if (!box.checked) note.textContent = '';
  else if (page.highlight) note.textContent = 'The highlight fades vertex colours: the result view shows the vertex-coloured result while it is on.';
  else if (page.shows === 'before') note.textContent = 'Before shows the scan’s colours per vertex (the result view’s Before); choose After to see the styled texture again.';
  else note.textContent = 'The result view shows the styled texture on the scan’s own UVs, at full detail.';
  document.body.dataset.texture = show ? 'shown' : 'hidden';
}

await whenPageReady();
box.addEventListener('change', update);
for (const input of document.querySelectorAll('input[name="shows"], #highlight')) {
  // after job_page.js's own listener has stored the choice
  input.addEventListener('change', () => setTimeout(update, 0));
}
