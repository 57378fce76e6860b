// Unit tests of loss_chart.js, run by Node's built-in test runner (tests/test_js_units.py).
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { TERM_COLORS, TERM_NAMES } from './loss_chart.js';

test('every loss term the worker records has a colour and a name, each colour its own', () => {
  // The terms of lasst.pipeline.ProgressEvent, as GET /jobs/{id}/losses returns them.
  const terms = ['semantic', 'forbidden', 'regularization', 'total'];
  assert.deepEqual(Object.keys(TERM_COLORS).sort(), [...terms].sort());
  assert.deepEqual(Object.keys(TERM_NAMES).sort(), [...terms].sort());
  assert.equal(new Set(Object.values(TERM_COLORS)).size, terms.length);
  for (const colour of Object.values(TERM_COLORS)) assert.match(colour, /^#[0-9a-f]{6}$/);
});
