// Unit tests of camera_pose.js, run by Node's built-in test runner (tests/test_js_units.py).
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { copyCameraPose } from './camera_pose.js';

// The parts of a three.js vector, quaternion, camera and OrbitControls that the pose touches.
class Triple {
  constructor(...values) { this.values = values; }
  copy(other) { this.values = [...other.values]; return this; }
}

function view({ position, quaternion, zoom, target, aspect }) {
  const calls = [];
  return {
    calls,
    camera: {
      position: new Triple(...position), quaternion: new Triple(...quaternion), zoom, aspect,
      updateProjectionMatrix() { calls.push(`projection at zoom ${this.zoom}`); },
    },
    controls: { target: new Triple(...target), update() { calls.push('controls'); } },
  };
}

test('a view takes the source pose and keeps its own aspect ratio', () => {
  const source = view({ position: [1, 2, 3], quaternion: [0, 0.6, 0, 0.8], zoom: 2.5,
    target: [0.5, 0, -1], aspect: 2 });
  const other = view({ position: [9, 9, 9], quaternion: [0, 0, 0, 1], zoom: 1,
    target: [0, 0, 0], aspect: 0.75 });
  copyCameraPose(other, source);
  assert.deepEqual(other.camera.position.values, [1, 2, 3]);
  assert.deepEqual(other.camera.quaternion.values, [0, 0.6, 0, 0.8]);
  assert.equal(other.camera.zoom, 2.5);
  assert.deepEqual(other.controls.target.values, [0.5, 0, -1]);
  assert.equal(other.camera.aspect, 0.75);
  // The projection is rebuilt for the new zoom before the controls settle on the target.
  assert.deepEqual(other.calls, ['projection at zoom 2.5', 'controls']);
});

test('the copy is a copy: moving the source afterwards leaves the view where it was', () => {
  const source = view({ position: [1, 1, 1], quaternion: [0, 0, 0, 1], zoom: 1,
    target: [0, 0, 0], aspect: 1 });
  const other = view({ position: [5, 5, 5], quaternion: [0, 0, 0, 1], zoom: 1,
    target: [2, 2, 2], aspect: 1 });
  copyCameraPose(other, source);
  source.camera.position.values[0] = 42;
  source.controls.target.values[1] = 42;
  assert.deepEqual(other.camera.position.values, [1, 1, 1]);
  assert.deepEqual(other.controls.target.values, [0, 0, 0]);
});
