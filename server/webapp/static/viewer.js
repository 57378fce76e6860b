// A three.js view of one room (orbit, zoom, pan, keyboard), coloured per vertex; several views
// can share one camera pose. Scans are z-up; the mesh arrives in unit-ball coordinates.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { copyCameraPose } from '../shared/camera_pose.js';

export const BACKGROUND = 0xe8e8e8; // keep in sync with --view-bg in app.css (and the browser test)

// sRGB bytes -> linear floats (three.js works in linear light and converts on output).
const LINEAR = new Float32Array(256);
for (let i = 0; i < 256; i++) {
  const c = i / 255;
  LINEAR[i] = c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
}

export function linearColors(bytes) {
  const out = new Float32Array(bytes.length);
  for (let i = 0; i < bytes.length; i++) out[i] = LINEAR[bytes[i]];
  return out;
}

export function hexToBytes(hex) {
  const v = parseInt(hex.slice(1), 16);
  return [(v >> 16) & 255, (v >> 8) & 255, v & 255];
}

export class RoomView {
  constructor(canvas, mesh) {
    this.canvas = canvas;
    this.mesh = mesh;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    this.camera = new THREE.PerspectiveCamera(50, 1, 0.01, 100);
    this.camera.up.set(0, 0, 1);
    const light = new THREE.DirectionalLight(0xffffff, 0.45 * Math.PI);
    light.position.set(0.3, 0.6, 0.2);
    this.camera.add(light);
    this.scene.add(this.camera);
    this.scene.add(new THREE.AmbientLight(0xffffff, 0.7 * Math.PI));

    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(mesh.positions, 3));
    g.setAttribute('color', new THREE.BufferAttribute(linearColors(mesh.colors), 3));
    g.setIndex(new THREE.BufferAttribute(mesh.faces, 1));
    g.computeVertexNormals();
    g.computeBoundingSphere();
    this.geometry = g;
    // Scans are open, single-sided surfaces: draw both sides.
    this.object = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide }));
    this.scene.add(this.object);

    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.screenSpacePanning = true;
    this.controls.listenToKeyEvents(canvas);
    this.controls.keyPanSpeed = 20;
    this.listeners = [];
    // OrbitControls: arrow keys pan, Shift+arrow keys orbit; + and - zoom, Home resets.
    canvas.addEventListener('keydown', (e) => {
      if (e.key === '+' || e.key === '=' || e.key === '-') {
        const offset = this.camera.position.clone().sub(this.controls.target);
        offset.multiplyScalar(e.key === '-' ? 1.15 : 1 / 1.15);
        this.camera.position.copy(this.controls.target).add(offset);
        this.controls.update();
        e.preventDefault();
      } else if (e.key === 'Home') {
        this.home();
        for (const f of this.listeners) f(this);
        e.preventDefault();
      }
    });
    this.controls.addEventListener('change', () => { this.render(); for (const f of this.listeners) f(this); });
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
    this.home();
  }

  setColors(bytes) {
    this.geometry.getAttribute('color').array.set(linearColors(bytes));
    this.geometry.getAttribute('color').needsUpdate = true;
    this.render();
  }

  home() {
    // Looking down into the open-top room from a corner, above the walls.
    const dir = new THREE.Vector3(-0.55, -0.85, 1.05).normalize();
    const distance = 1 / Math.sin(THREE.MathUtils.degToRad(50) / 2);
    this.camera.position.copy(dir.multiplyScalar(distance));
    this.camera.zoom = 1;
    this.camera.updateProjectionMatrix();
    this.controls.target.set(0, 0, 0);
    this.controls.update();
    this.render();
  }

  copyPose(other) {
    copyCameraPose(this, other);
  }

  resize() {
    const w = Math.max(1, this.canvas.clientWidth);
    const h = Math.max(1, this.canvas.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  // The vertex nearest to the surface point under the pointer (or null).
  pick(clientX, clientY) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hit = ray.intersectObject(this.object, false)[0];
    if (!hit || !hit.face) return null;
    const p = this.mesh.positions;
    let best = hit.face.a;
    let bestD = Infinity;
    for (const v of [hit.face.a, hit.face.b, hit.face.c]) {
      const d = (p[3 * v] - hit.point.x) ** 2 + (p[3 * v + 1] - hit.point.y) ** 2 + (p[3 * v + 2] - hit.point.z) ** 2;
      if (d < bestD) { bestD = d; best = v; }
    }
    return best;
  }
}

// Keeps the camera poses of several views equal while `enabled()` is true.
export function linkViews(views, enabled) {
  let busy = false;
  for (const v of views) {
    v.listeners.push((source) => {
      if (busy || !enabled()) return;
      busy = true;
      for (const o of views) if (o !== source) { o.copyPose(source); o.render(); }
      busy = false;
    });
  }
}
