// The one 3D viewer of the service's pages (the study's trials, the web app's scene and job
// pages): a room from a GLB (the project's one writer: vertex colours, optional `_LABEL` per
// vertex; or a base-colour texture on UVs, drawn as loaded), lit and drawn both-sided, with orbit / zoom / pan / reset, and views that move
// together.
//
// Needs an import map that names `three` and `three/addons/` (three.js's build and
// examples/jsm directories, as the pages serve them).
//
//   const view = await createViewer(canvasOrElement, {
//     url,                 // the GLB (or data: its bytes, an ArrayBuffer, fetched once)
//     fetchOptions,        // given to fetch(): {credentials: 'same-origin'}, {headers: {...}}
//     background,          // clear colour (default BACKGROUND)
//     keyboard,            // default true: arrows pan, Shift+arrows orbit, + and - zoom,
//                          // Home resets (the canvas becomes focusable)
//   });
//   view.render(); view.resize(); view.home(); view.dispose();
//   view.camera, view.controls, view.renderer, view.scene, view.mesh, view.box (world Box3)
//   view.labels            // Float32Array of the `_LABEL` attribute, or null
//   view.textured          // true when the mesh is drawn with its GLB's base-colour texture
//   view.originalColors()  // linear colours, 3 floats per vertex, as loaded
//   view.setColors(colours) // linear, 3 floats per vertex; null restores the loaded ones
//   view.setSrgbBytes(bytes) // 8-bit sRGB, 3 bytes per vertex (the study's colour payloads)
//   view.pick(x, y)        // vertex index nearest the surface under client point (x, y), or null
//   view.labelAt(x, y)     // that vertex's label (0: unlabelled), or null
//   view.onChange(fn)      // fn(view) after each camera move
//
//   // The service's GLBs: GET /scenes/{id}/mesh.glb (the scan's colours, `_LABEL`) and
//   // GET /jobs/{id}/result.glb (the result's colours, `_LABEL`), one geometry and frame, so
//   // they line up when linked. fetch() sends same-origin cookies by default; a bearer token
//   // goes in fetchOptions: {headers: {Authorization: `Bearer ${token}`}}.
//
//   // Scene page: colour by category, one legend entry highlighted (others faded):
//   view.setColors(categoryColors(view.labels, {2: '#8b5a2b', 1: '#c0c0c0'},
//                                 { highlight: 2, base: null }));   // base: originalColors()
//                                                                    // keeps the scan's colours
//   // Labels from the geometry: colour by each vertex's confidence, those below 0.5 marked magenta:
//   view.setColors(confidenceColors(confidence, 0.5));
//   // Job page / study trial: several views of one room, moving together while a box is ticked:
//   const group = linkViews([original, result], { enabled: () => sync.checked });
//   group.home();          // one start pose framing the room in the narrowest view
//
// Colours are linear light, as three.js works; palette entries are sRGB CSS hex, converted by
// three.js's own colour management (THREE.Color). The GLB is y-up (its node stands the room
// upright), so the camera's up is three.js's default +y.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { copyCameraPose } from './shared/camera_pose.js';

export const BACKGROUND = 0xe8e8e8; // keep in sync with --view-bg in the pages' CSS
export const UNLABELLED = '#9a9a9a';
const FOV = 50;
// Looking down into the open-top room from a corner, above the walls (y is up).
const HOME_DIRECTION = new THREE.Vector3(-0.55, 1.05, 0.85).normalize();
const FADE_TO = new THREE.Color(0xbebebe);
const SRGB_TO_LINEAR = Float32Array.from({ length: 256 },
  (_, i) => new THREE.Color().setRGB(i / 255, 0, 0, THREE.SRGBColorSpace).r);

export async function fetchGlb(url, fetchOptions) {
  const res = await fetch(url, { credentials: 'same-origin', ...(fetchOptions || {}) });
  if (!res.ok) {
    let detail = `HTTP ${res.status}`;
    try { detail = (await res.json()).detail || detail; } catch (_) { /* not JSON */ }
    throw new Error(detail);
  }
  return res.arrayBuffer();
}

// The start pose for a room whose world box is `box`, seen through a camera of `aspect`: its
// bounding sphere fits the narrower of the two fields of view (the vertical one on a wide
// canvas, the horizontal one on a tall phone canvas).
export function homePose(box, aspect) {
  const center = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-3);
  const halfV = THREE.MathUtils.degToRad(FOV) / 2;
  const halfH = Math.atan(Math.tan(halfV) * aspect);
  const distance = radius / Math.sin(Math.min(halfV, halfH));
  return { target: center, position: center.clone().addScaledVector(HOME_DIRECTION, distance), radius };
}

// Linear colours (3 floats per vertex) from labels and a palette {id: '#rrggbb'} (ids missing from it get
// `fallback`). With `highlight` set, every other label is faded towards light grey; with `base`
// (linear, 3 floats per vertex, e.g. view.originalColors()) the colours are those, only faded.
export function categoryColors(labels, palette, { highlight = null, base = null, fallback = UNLABELLED } = {}) {
  if (!labels) throw new Error('this mesh has no labels');
  const lut = new Map();
  for (const [id, hex] of Object.entries(palette || {})) lut.set(Number(id), new THREE.Color(hex));
  const other = new THREE.Color(fallback);
  const out = new Float32Array(labels.length * 3);
  const c = new THREE.Color();
  for (let i = 0; i < labels.length; i++) {
    const id = labels[i];
    if (base) c.setRGB(base[3 * i], base[3 * i + 1], base[3 * i + 2], THREE.LinearSRGBColorSpace);
    else c.copy(lut.get(id) || other);
    if (highlight !== null && highlight !== undefined && id !== Number(highlight)) c.lerp(FADE_TO, 0.75);
    out[3 * i] = c.r; out[3 * i + 1] = c.g; out[3 * i + 2] = c.b;
  }
  return out;
}

// Linear colours (3 floats per vertex) for a confidence in [0, 1] per vertex: below `threshold`
// the `low` colour (unsure vertices stand out), above it from grey (just sure) to green (sure).
export function confidenceColors(confidence, threshold = 0.5, { low = '#e0218a' } = {}) {
  if (!confidence) throw new Error('these labels have no confidence');
  const lowColor = new THREE.Color(low);
  const unsure = new THREE.Color('#b4b4b4');
  const sure = new THREE.Color('#1f9d3a');
  const out = new Float32Array(confidence.length * 3);
  const c = new THREE.Color();
  const span = Math.max(1 - threshold, 1e-6);
  for (let i = 0; i < confidence.length; i++) {
    const v = confidence[i];
    if (v < threshold) c.copy(lowColor);
    else c.copy(unsure).lerp(sure, Math.min(1, (v - threshold) / span));
    out[3 * i] = c.r; out[3 * i + 1] = c.g; out[3 * i + 2] = c.b;
  }
  return out;
}

class Viewer {
  constructor(canvas, gltf, { background = BACKGROUND, keyboard = true } = {}) {
    this.canvas = canvas;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(background);
    this.camera = new THREE.PerspectiveCamera(FOV, 1, 0.01, 1000);
    const headlight = new THREE.DirectionalLight(0xffffff, 0.45 * Math.PI);
    headlight.position.set(0.3, 0.2, 0.6);
    this.camera.add(headlight);
    this.scene.add(this.camera);
    this.scene.add(new THREE.AmbientLight(0xffffff, 0.7 * Math.PI));

    let mesh = null;
    gltf.scene.traverse((o) => { if (o.isMesh && !mesh) mesh = o; });
    if (!mesh) throw new Error('the file holds no mesh');
    this.mesh = mesh;
    this.geometry = mesh.geometry;
    if (!this.geometry.getAttribute('normal')) this.geometry.computeVertexNormals();
    const n = this.geometry.getAttribute('position').count;
    const loaded = this.geometry.getAttribute('color');
    this.loadedColors = new Float32Array(n * 3);
    if (loaded) {
      for (let i = 0; i < n; i++) {
        this.loadedColors[3 * i] = loaded.getX(i);
        this.loadedColors[3 * i + 1] = loaded.getY(i);
        this.loadedColors[3 * i + 2] = loaded.getZ(i);
      }
    } else {
      this.loadedColors.fill(0.45);
    }
    this.geometry.setAttribute('color', new THREE.BufferAttribute(this.loadedColors.slice(), 3));
    const labels = this.geometry.getAttribute('_label');
    this.labels = labels ? Float32Array.from({ length: n }, (_, i) => labels.getX(i)) : null;
    // A base-colour texture on UVs (a textured scan's styled texture) is drawn as loaded; its
    // vertex colours, if any, are not drawn (setColors has no visible effect on it).
    const map = mesh.material && mesh.material.map && this.geometry.getAttribute('uv')
      ? mesh.material.map : null;
    this.textured = Boolean(map);
    // Scans are open, single-sided surfaces: both sides are drawn.
    mesh.material = map
      ? new THREE.MeshLambertMaterial({ map, side: THREE.DoubleSide })
      : new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
    this.scene.add(gltf.scene);
    gltf.scene.updateMatrixWorld(true);
    this.box = new THREE.Box3().setFromObject(gltf.scene);

    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.screenSpacePanning = true;
    this.listeners = [];
    this.atHome = true;
    this.homeFn = () => this.applyPose(homePose(this.box, this.camera.aspect));
    this.controls.addEventListener('start', () => { this.atHome = false; });
    this.controls.addEventListener('change', () => this.changed());
    if (keyboard) this.listenToKeys();
    this.resizeObserver = new ResizeObserver(() => {
      this.resize();
      if (this.atHome) this.home(); // a rotated phone still starts from the whole room
      this.render();
    });
    this.resizeObserver.observe(canvas);
    this.resize();
    this.home();
  }

  listenToKeys() {
    const canvas = this.canvas;
    if (!canvas.hasAttribute('tabindex')) canvas.tabIndex = 0;
    this.controls.listenToKeyEvents(canvas);
    this.controls.keyPanSpeed = 20;
    canvas.addEventListener('keydown', (e) => {
      if (e.key === '+' || e.key === '=' || e.key === '-') {
        const offset = this.camera.position.clone().sub(this.controls.target);
        offset.multiplyScalar(e.key === '-' ? 1.15 : 1 / 1.15);
        this.camera.position.copy(this.controls.target).add(offset);
        this.atHome = false;
        this.controls.update();
        e.preventDefault();
      } else if (e.key === 'Home') {
        this.home();
        this.changed();
        e.preventDefault();
      }
    });
  }

  changed() {
    this.render();
    for (const f of this.listeners) f(this);
  }

  onChange(fn) { this.listeners.push(fn); }

  applyPose(pose) {
    this.camera.position.copy(pose.position);
    this.camera.near = pose.radius / 100;
    this.camera.far = pose.radius * 100;
    this.camera.zoom = 1;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(pose.target);
    this.controls.update();
  }

  // Back to the start pose (the group's, once linked).
  home() {
    this.homeFn();
    this.atHome = true;
    this.render();
  }

  resize() {
    const w = Math.max(1, this.canvas.clientWidth);
    const h = Math.max(1, this.canvas.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  render() { this.renderer.render(this.scene, this.camera); }

  originalColors() { return this.loadedColors.slice(); }

  setColors(colours) {
    const attr = this.geometry.getAttribute('color');
    const src = colours || this.loadedColors;
    if (src.length !== attr.array.length) {
      throw new Error(`expected ${attr.array.length / 3} colours, got ${src.length / 3}`);
    }
    attr.array.set(src);
    attr.needsUpdate = true;
    this.render();
  }

  setSrgbBytes(bytes) {
    const linear = new Float32Array(bytes.length);
    for (let i = 0; i < bytes.length; i++) linear[i] = SRGB_TO_LINEAR[bytes[i]];
    this.setColors(linear);
  }

  pick(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hit = ray.intersectObject(this.mesh, false)[0];
    if (!hit || !hit.face) return null;
    const local = this.mesh.worldToLocal(hit.point.clone());
    const pos = this.geometry.getAttribute('position');
    const p = new THREE.Vector3();
    let best = null;
    let bestD = Infinity;
    for (const v of [hit.face.a, hit.face.b, hit.face.c]) {
      const d = p.fromBufferAttribute(pos, v).distanceToSquared(local);
      if (d < bestD) { bestD = d; best = v; }
    }
    return best;
  }

  labelAt(clientX, clientY) {
    const v = this.pick(clientX, clientY);
    return v === null ? null : (this.labels ? this.labels[v] : 0);
  }

  dispose() {
    this.resizeObserver.disconnect();
    this.controls.dispose();
    this.geometry.dispose();
    if (this.mesh.material.map) this.mesh.material.map.dispose();
    this.mesh.material.dispose();
    this.renderer.dispose();
  }
}

// A viewer in `container` (a canvas, or an element whose first canvas is used; one is added if
// it holds no canvas) showing the GLB at `options.url` (or the GLB bytes `options.data`, an
// ArrayBuffer: several views of one fetched room). Rejects with the server's sentence when the
// fetch fails.
export async function createViewer(container, options = {}) {
  if (!options.url && !options.data) throw new Error('createViewer needs options.url or options.data');
  let canvas = container instanceof HTMLCanvasElement ? container : container.querySelector('canvas');
  if (!canvas) {
    canvas = document.createElement('canvas');
    container.appendChild(canvas);
  }
  const data = options.data || await fetchGlb(options.url, options.fetchOptions);
  const gltf = await new GLTFLoader().parseAsync(data, '');
  return new Viewer(canvas, gltf, options);
}

// Views of one room that keep one camera pose while `enabled()` is true, and share one start
// pose: the union of their boxes framed in the narrowest of them.
export function linkViews(views, { enabled = () => true } = {}) {
  let busy = false;
  const group = {
    views,
    box() { return views.reduce((acc, v) => acc.union(v.box), new THREE.Box3()); },
    home() {
      const pose = homePose(group.box(), Math.min(...views.map((v) => v.camera.aspect)));
      busy = true;
      for (const v of views) { v.applyPose(pose); v.atHome = true; v.render(); }
      busy = false;
    },
    renderAll() { for (const v of views) v.render(); },
    // Give every view the pose of `source` (e.g. when moving together is switched back on).
    follow(source) {
      busy = true;
      for (const o of views) if (o !== source) { copyCameraPose(o, source); o.atHome = source.atHome; o.render(); }
      busy = false;
    },
  };
  for (const v of views) {
    v.homeFn = () => group.home();
    v.controls.addEventListener('start', () => { if (enabled()) for (const o of views) o.atHome = false; });
    v.onChange((source) => {
      if (busy || !enabled()) return;
      group.follow(source);
    });
  }
  group.home();
  return group;
}
