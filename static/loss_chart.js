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
// loss terms), category (a name: draw only that one), width and height (the viewBox; the SVG
// itself scales to the container's width), title (the accessible name).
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

function niceTicks(lo, hi, count) {
  if (!(hi > lo)) { const pad = Math.abs(lo) * 0.1 || 1; lo -= pad; hi += pad; }
  const raw = (hi - lo) / Math.max(1, count);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  // integer multiples of the step: no 5.6e-17 where 0 is meant
  const first = Math.floor(lo / step);
  const last = Math.ceil(hi / step);
  const ticks = [];
  for (let k = first; k <= last; k++) ticks.push(Number((k * step).toPrecision(12)) + 0);
  return ticks;
}

function label(v) {
  const a = Math.abs(v);
  if (a < 1e-12) return '0';
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(1);
  return String(Number(v.toPrecision(4)));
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
  const width = options.width || 640;
  const height = options.height || 240;
  const m = { left: 56, right: 12, top: 22, bottom: 52 };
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
  const yTicks = niceTicks(lo, hi, 4);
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
  svg.style.maxWidth = `${width}px`;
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
    axes.appendChild(el('text', { x: x + 4, y: m.top - 8, class: 'category' }, s.cat.name || ''));
    for (const it of [1, s.length]) {
      if (it === 1 && s.length === 1 && s.start > 0) continue;
      axes.appendChild(el('text', { x: sx(s.start + it), y: m.top + ph + 14, 'text-anchor': it === 1 ? 'start' : 'end' }, String(it)));
    }
  }
  axes.appendChild(el('text', { x: m.left + pw / 2, y: m.top + ph + 28, 'text-anchor': 'middle' }, 'iteration'));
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
  let lx = m.left;
  for (const t of terms) {
    const ly = height - 10;
    legend.appendChild(el('line', { x1: lx, x2: lx + 18, y1: ly - 4, y2: ly - 4, stroke: TERM_COLORS[t], 'stroke-width': 3 }));
    legend.appendChild(el('text', { x: lx + 22, y: ly, 'data-term': t }, TERM_NAMES[t]));
    lx += 34 + TERM_NAMES[t].length * 7;
  }
  svg.appendChild(legend);
  svg.dataset.points = JSON.stringify(points);

  container.replaceChildren(svg);
  return { svg, points };
}
