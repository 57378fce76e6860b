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

import { CHAR_PX, TICK_GAP_PX, iterationTicks, niceStep, niceTicks } from './loss_chart.js';

// The labels' pixel extents as drawChart places them (centred on their tick).
function extents(ticks, spans, plotPx) {
  const total = Math.max(...spans.map((s) => s.start + s.length));
  return ticks.map((t) => {
    const x = (t.at / total) * plotPx;
    const half = (t.text.length * CHAR_PX) / 2;
    return [x - half, x + half];
  });
}

function assertNoOverlap(ticks, spans, plotPx) {
  const ext = extents(ticks, spans, plotPx);
  for (let i = 1; i < ext.length; i++) {
    assert.ok(ext[i][0] >= ext[i - 1][1] + TICK_GAP_PX,
      `labels ${ticks[i - 1].text} and ${ticks[i].text} touch: ${JSON.stringify(ext)}`);
  }
}

test('nice steps are 1, 2, 2.5 or 5 times a power of ten, never below what is asked', () => {
  assert.equal(niceStep(1), 1);
  assert.equal(niceStep(1.2), 2);
  assert.equal(niceStep(33.3), 50);
  assert.equal(niceStep(0.23), 0.25);
  assert.equal(niceStep(700), 1000);
  assert.equal(niceStep(0), 1);
  assert.deepEqual(niceTicks(0, 1, 4), [0, 0.25, 0.5, 0.75, 1]);
  assert.deepEqual(niceTicks(-0.75, 0.21, 4), [-0.75, -0.5, -0.25, 0, 0.25]);
});

test("two long categories side by side: nice steps, and no '3001' where one ends and the next starts", () => {
  const spans = [{ start: 0, length: 300 }, { start: 300, length: 300 }];
  const ticks = iterationTicks(spans, 570);
  const texts = ticks.map((t) => t.text);
  assertNoOverlap(ticks, spans, 570);
  // each category's own iterations at one step of 1, 2, 2.5 or 5 times ten to a power
  const first = ticks.filter((t) => t.at <= 300).map((t) => Number(t.text)).filter((n) => n > 1);
  const step = first[0];
  assert.ok([25, 50, 100].includes(step), texts.join(' '));
  first.forEach((n, i) => assert.equal(n, step * (i + 1), texts.join(' ')));
  assert.ok(texts.includes('300'), texts.join(' '));
  // the second category's "1" would sit against the first's "300": it is left out
  assert.equal(ticks.filter((t) => t.at === 301).length, 0, texts.join(' '));
  assert.ok(ticks.some((t) => t.at > 300), 'the second category has ticks');
});

test('a narrow chart keeps few ticks, a wide one more; every width keeps them apart', () => {
  const spans = [{ start: 0, length: 80 }, { start: 80, length: 80 }, { start: 160, length: 80 }];
  let before = 0;
  for (const px of [120, 250, 500, 1000, 1800]) {
    const ticks = iterationTicks(spans, px);
    assertNoOverlap(ticks, spans, px);
    assert.ok(ticks.length >= before, `${px} px: ${ticks.length} ticks, fewer than at a narrower width`);
    before = ticks.length;
    for (const t of ticks) assert.ok(Number.isInteger(Number(t.text)) && Number(t.text) >= 1);
  }
  assert.ok(before >= 12, `1800 px: only ${before} ticks`);
});

test('a short run numbers every iteration; one iteration is still labelled', () => {
  assert.deepEqual(iterationTicks([{ start: 0, length: 4 }], 500).map((t) => t.text), ['1', '2', '3', '4']);
  assert.deepEqual(iterationTicks([{ start: 0, length: 1 }], 500).map((t) => t.text), ['1']);
  const two = [{ start: 0, length: 1 }, { start: 1, length: 1 }];
  assert.deepEqual(iterationTicks(two, 500).map((t) => [t.at, t.text]), [[1, '1'], [2, '1']]);
});
