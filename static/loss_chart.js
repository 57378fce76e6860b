// A job's loss curve as an SVG line chart, with no dependency: any page can import it.
//
//   import { drawLossChart } from '/app/lib/loss_chart.js';
//   drawLossChart(container, await (await fetch(`/jobs/${id}/losses`)).json(),
//                 { terms: ['semantic', 'forbidden', 'regularization'] });
//
// `losses` is the answer of GET /jobs/{id}/losses ({categories: [{name, iterations, semantic,
// forbidden, regularization, total}]}) or one of its categories. The categories are drawn one
// after another along the x axis (as the run did them), separated by a dashed line and named
// above it; one line per term, one legend entry per term. Options: terms (default the three
// loss terms), category (a name: draw only that one), width (default the container's width,
// and then the chart is drawn again whenever that width changes) and height, title (the
// accessible name). The x axis numbers each category's iterations at nice steps, never two
// labels touching (``iterationTicks``).
// Calling it again on the same container redraws it (a live page calls it at every poll).
// Returns {svg, points} where points[term] is the number of values drawn for that term.

const SVG = 'http://www.w3.org/2000/svg';
export const TERM_COLORS = {
  semantic: '#1f6fb4',
  forbidden: '#c0392b',
  regularization: '#2e8b3e',
  total: '#555555',
};
export const TERM_NAMES = {
  semantic: 'semantic',
  forbidden: 'forbidden',
  regularization: 'regularisation',
  total: 'total',
};
const DEFAULT_TERMS = ['semantic', 'forbidden', 'regularization'];

function el(name, attrs = {}, text = null) {
  const node = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (text !== null) node.textContent = text;
  return node;
}

// The smallest of 1, 2, 2.5 and 5 times a power of ten that is at least `raw`.
export function niceStep(raw) {
  if (!(raw > 0) || !Number.isFinite(raw)) return 1;
  const mag = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 2.5, 5, 10].map((m) => Number((m * mag).toPrecision(12))).find((s) => s >= raw * (1 - 1e-9)) || raw;
}

// Ticks at integer multiples of a nice step that cover [lo, hi] in about `count` steps.
export function niceTicks(lo, hi, count) {
  if (!(hi > lo)) { const pad = Math.abs(lo) * 0.1 || 1; lo -= pad; hi += pad; }
  const step = niceStep((hi - lo) / Math.max(1, count));
  // integer multiples of the step: no 5.6e-17 where 0 is meant
  const first = Math.floor(lo / step + 1e-9);
  const last = Math.ceil(hi / step - 1e-9);
  const ticks = [];
  for (let k = first; k <= last; k++) ticks.push(Number((k * step).toPrecision(12)) + 0);
  return ticks;
}

// Pixels a tick label of `text` takes at the charts' 11 px font, and the room kept between two.
export const CHAR_PX = 7;
export const TICK_GAP_PX = 10;

// The x ticks of categories drawn one after another, each numbering its own iterations:
// `spans` are [{start, length}] in iterations along the axis, `plotPx` the axis' width in pixels.
// Each category gets ticks at multiples of one nice step (a whole number of iterations) as dense
// as its width allows, then its first iteration where there is room; a label that would come
// closer than `gapPx` to another (such as a category's 1 against the previous one's last tick,
// read together as "3001") is left out. Returns [{at, text}] left to right, `at` the position
// along the axis in iterations.
export function iterationTicks(spans, plotPx, { charPx = CHAR_PX, gapPx = TICK_GAP_PX } = {}) {
  const total = spans.reduce((n, s) => Math.max(n, s.start + s.length), 0) || 1;
  const kept = [];
  const add = (at) => {
    const text = String(at.it);
    const x = ((at.start + at.it) / total) * plotPx;
    const half = (text.length * charPx) / 2;
    if (kept.every((k) => x + half + gapPx <= k.x - k.half || x - half >= k.x + k.half + gapPx)) {
      kept.push({ at: at.start + at.it, text, x, half });
    }
  };
  for (const s of spans) {
    const length = Math.max(1, Math.floor(s.length));
    const labelPx = String(length).length * charPx + gapPx;
    const fit = Math.max(1, Math.floor(((length / total) * plotPx) / labelPx));
    const step = Math.max(1, Math.ceil(niceStep(length / fit)));
    for (let it = step; it <= length; it += step) add({ start: s.start, it });
  }
  for (const s of spans) add({ start: s.start, it: 1 });
  return kept.sort((p, q) => p.at - q.at).map(({ at, text }) => ({ at, text }));
}

function label(v) {
  const a = Math.abs(v);
  if (a < 1e-12) return '0';
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(1);
  return String(Number(v.toPrecision(4)));
}

// The width inside the container's padding (what a 100 % wide SVG gets), 0 when not laid out.
function contentWidth(container) {
  if (typeof getComputedStyle !== 'function' || !container.clientWidth) return 0;
  const cs = getComputedStyle(container);
  return container.clientWidth - (parseFloat(cs.paddingLeft) || 0) - (parseFloat(cs.paddingRight) || 0);
}

function categoriesOf(losses, only) {
  if (!losses) return [];
  const cats = Array.isArray(losses.categories) ? losses.categories
    : (Array.isArray(losses.iterations) ? [losses] : []);
  return only ? cats.filter((c) => c.name === only) : cats;
}

export function drawLossChart(container, losses, options = {}) {
  if (!container || typeof container.appendChild !== 'function') {
    throw new TypeError('drawLossChart needs an element to draw into');
  }
  const terms = (options.terms && options.terms.length ? options.terms : DEFAULT_TERMS)
    .filter((t) => t in TERM_COLORS);
  // the container's own width, so the chart fills it and its 11 px text stays 11 px
  const width = Math.round(options.width || contentWidth(container) || 640);
  const height = options.height || 240;
  const m = { left: 56, right: 14, top: 22, bottom: 58 };
  // the legend's entries in rows that fit the width (a narrow chart gets a second row)
  const legendAt = [];
  let lx = m.left;
  let row = 0;
  for (const t of terms) {
    const w = 22 + TERM_NAMES[t].length * CHAR_PX;
    if (lx + w > width - m.right && lx > m.left) { row += 1; lx = m.left; }
    legendAt.push({ t, x: lx, row });
    lx += w + 12;
  }
  const legendRows = row + 1;
  m.bottom += (legendRows - 1) * 16;
  const cats = categoriesOf(losses, options.category);

  // x: the categories one after another; each keeps its own iteration numbers
  let offset = 0;
  const spans = cats.map((c) => {
    const its = c.iterations || [];
    const length = Math.max(its.length ? its[its.length - 1] : 0, 1);
    const span = { cat: c, start: offset, length };
    offset += length;
    return span;
  });
  const xMax = Math.max(offset, 1);
  let lo = Infinity;
  let hi = -Infinity;
  const points = {};
  for (const t of terms) {
    points[t] = 0;
    for (const c of cats) {
      for (const v of c[t] || []) {
        if (typeof v === 'number' && Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
      }
    }
  }
  const empty = !(hi >= lo);
  if (empty) { lo = 0; hi = 1; }
  const yTicks = niceTicks(lo, hi, Math.max(2, Math.min(6, Math.floor((height - 74) / 30))));
  const y0 = yTicks[0];
  const y1 = yTicks[yTicks.length - 1];
  const pw = width - m.left - m.right;
  const ph = height - m.top - m.bottom;
  const sx = (x) => m.left + (x / xMax) * pw;
  const sy = (v) => m.top + (1 - (v - y0) / (y1 - y0 || 1)) * ph;

  const svg = el('svg', {
    viewBox: `0 0 ${width} ${height}`, role: 'img', class: 'loss-chart',
    width: '100%', preserveAspectRatio: 'xMidYMid meet',
  });
  svg.style.height = 'auto';
  svg.style.display = 'block';
  const title = options.title || 'Loss per iteration';
  svg.setAttribute('aria-label', empty ? `${title}: no iteration yet` : title);
  svg.appendChild(el('title', {}, title));

  // axes, grid and tick labels
  const axes = el('g', { class: 'axes', 'font-size': 11, fill: '#444' });
  for (const v of yTicks) {
    axes.appendChild(el('line', { x1: m.left, x2: width - m.right, y1: sy(v), y2: sy(v), stroke: '#e3e3e3' }));
    axes.appendChild(el('text', { x: m.left - 6, y: sy(v) + 4, 'text-anchor': 'end' }, label(v)));
  }
  axes.appendChild(el('line', { x1: m.left, x2: m.left, y1: m.top, y2: m.top + ph, stroke: '#777' }));
  axes.appendChild(el('line', { x1: m.left, x2: width - m.right, y1: m.top + ph, y2: m.top + ph, stroke: '#777' }));
  for (const s of spans) {
    const x = sx(s.start);
    if (s.start > 0) {
      axes.appendChild(el('line', { x1: x, x2: x, y1: m.top, y2: m.top + ph, stroke: '#999', 'stroke-dasharray': '4 3' }));
    }
    // the category's name, cut to its part of the axis (whole in the tooltip)
    const name = s.cat.name || '';
    const room = Math.floor(((s.length / xMax) * pw - 8) / CHAR_PX);
    if (room >= 2) {
      const shown = name.length <= room ? name : `${name.slice(0, room - 1)}…`;
      const t = el('text', { x: x + 4, y: m.top - 8, class: 'category' }, shown);
      if (shown !== name) t.appendChild(el('title', {}, name));
      axes.appendChild(t);
    }
  }
  for (const t of iterationTicks(spans, pw)) {
    const x = sx(t.at);
    axes.appendChild(el('line', { x1: x, x2: x, y1: m.top + ph, y2: m.top + ph + 4, stroke: '#777' }));
    axes.appendChild(el('text', { x, y: m.top + ph + 16, 'text-anchor': 'middle', class: 'tick' }, t.text));
  }
  axes.appendChild(el('text', { x: m.left + pw / 2, y: m.top + ph + 31, 'text-anchor': 'middle' }, 'iteration'));
  svg.appendChild(axes);

  // one polyline per term and category (a gap where a value is missing)
  const lines = el('g', { class: 'lines', fill: 'none', 'stroke-width': 1.6 });
  for (const t of terms) {
    for (const s of spans) {
      const its = s.cat.iterations || [];
      const vals = s.cat[t] || [];
      let run = [];
      const flush = () => {
        if (run.length === 1) {
          const [px, py] = run[0].split(',');
          lines.appendChild(el('circle', { cx: px, cy: py, r: 1.8, fill: TERM_COLORS[t], 'data-term': t }));
        } else if (run.length > 1) {
          lines.appendChild(el('polyline', { points: run.join(' '), stroke: TERM_COLORS[t], 'data-term': t }));
        }
        run = [];
      };
      its.forEach((it, i) => {
        const v = vals[i];
        if (typeof v === 'number' && Number.isFinite(v)) {
          run.push(`${sx(s.start + it).toFixed(1)},${sy(v).toFixed(1)}`);
          points[t] += 1;
        } else {
          flush();
        }
      });
      flush();
    }
  }
  svg.appendChild(lines);

  // legend, under the axis title
  const legend = el('g', { class: 'legend', 'font-size': 11, fill: '#222' });
  for (const { t, x, row: r } of legendAt) {
    const ly = height - 8 - (legendRows - 1 - r) * 16;
    legend.appendChild(el('line', { x1: x, x2: x + 18, y1: ly - 4, y2: ly - 4, stroke: TERM_COLORS[t], 'stroke-width': 3 }));
    legend.appendChild(el('text', { x: x + 22, y: ly, 'data-term': t }, TERM_NAMES[t]));
  }
  svg.appendChild(legend);
  svg.dataset.points = JSON.stringify(points);

  container.replaceChildren(svg);
  redrawOnResize(container, losses, options, width);
  return { svg, points };
}

// Each chart is drawn again when its container's width changes (a window resized, a phone
// turned), with the data and options of its latest draw.
const drawn = new WeakMap();
function redrawOnResize(container, losses, options, width) {
  if (options.width || typeof ResizeObserver === 'undefined') return;
  let entry = drawn.get(container);
  if (!entry) {
    entry = { width };
    entry.observer = new ResizeObserver(() => {
      const w = Math.round(contentWidth(container));
      if (w > 0 && Math.abs(w - entry.width) >= 2) drawLossChart(container, entry.losses, entry.options);
    });
    entry.observer.observe(container);
    drawn.set(container, entry);
  }
  Object.assign(entry, { losses, options, width });
}
