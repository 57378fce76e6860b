"""Pictures of the two tables, drawn with matplotlib's Agg canvas (no display, no global
backend switch) and written all or nothing.

- `plot_table2(rows, path)`: CLIP score per variant, one marker per dataset, bars = its standard
  deviation over jobs (Table 2's rows, `tables.table2`).
- `plot_results(rows, path)`: Table 1, the preference rate of A per comparison and dataset with
  its 95% interval and the 50% line; `rows` are plain mappings with `comparison`, `dataset`,
  `rate_a`, `ci_low`, `ci_high` (fractions in 0..1, None where nobody chose) and optionally `n`.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..atomic import atomic_open

_MARKERS = ("o", "s", "D", "^", "v")


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: str | Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())


def _distinct(rows: list[Mapping[str, Any]], key: str) -> list[str]:
    """The values of `key` in the rows, each once, in order of first appearance."""
    return list(dict.fromkeys(r[key] for r in rows))


def _datasets(rows: list[Mapping[str, Any]]) -> list[str]:
    seen = _distinct(rows, "dataset")
    # "all" last whatever the order of the rows
    return [d for d in seen if d != "all"] + (["all"] if "all" in seen else [])


def plot_table2(rows: Iterable[Mapping[str, Any]], path: str | Path,
                title: str = "CLIP score per variant") -> None:
    rows = [r for r in rows if r.get("clip_score_eval_mean") is not None]
    if not rows:
        raise ValueError("Table 2 has no row with a CLIP score to plot")
    variants = _distinct(rows, "variant")
    datasets = _datasets(rows)
    fig = _figure(max(6.0, 1.3 * len(variants) + 2), 4.2)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.7 / max(1, len(datasets))
    for di, dataset in enumerate(datasets):
        xs, ys, err = [], [], []
        for vi, variant in enumerate(variants):
            cell = next((r for r in rows if r["variant"] == variant
                         and r["dataset"] == dataset), None)
            if cell is None:
                continue
            xs.append(vi + (di - (len(datasets) - 1) / 2) * width)
            ys.append(cell["clip_score_eval_mean"])
            err.append(cell.get("clip_score_eval_sd") or 0.0)
        ax.errorbar(xs, ys, yerr=err, fmt=_MARKERS[di % len(_MARKERS)], capsize=4,
                    label=f"{dataset}", color=f"C{di}")
    ax.set_xticks(range(len(variants)))
    ax.set_xticklabels(variants, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("CLIP score (eval views), mean ± sd over runs")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_results(rows: Iterable[Mapping[str, Any]], path: str | Path,
                 title: str = "A/B preference rate (95% interval)") -> None:
    rows = list(rows)
    if not rows:
        raise ValueError("Table 1 has no row to plot")
    comparisons = _distinct(rows, "comparison")
    datasets = _datasets(rows)
    fig = _figure(7.0, max(3.0, 0.6 * len(comparisons) * max(1, len(datasets)) / 2 + 1.5))
    ax = fig.add_subplot(1, 1, 1)
    height = 0.8 / max(1, len(datasets))
    for di, dataset in enumerate(datasets):
        ys, xs, lo, hi = [], [], [], []
        for ci, comp in enumerate(comparisons):
            cell = next((r for r in rows if r["comparison"] == comp
                         and r["dataset"] == dataset), None)
            if cell is None or cell.get("rate_a") is None:
                continue
            rate = float(cell["rate_a"])
            ys.append(ci + (di - (len(datasets) - 1) / 2) * height)
            xs.append(100 * rate)
            lo.append(100 * (rate - float(cell["ci_low"])))
            hi.append(100 * (float(cell["ci_high"]) - rate))
        if ys:
            ax.barh(ys, xs, height=height * 0.9, xerr=[lo, hi], capsize=3, color=f"C{di}",
                    label=dataset, alpha=0.85)
    ax.axvline(50, color="black", linestyle="--", linewidth=1, label="50%")
    ax.set_yticks(range(len(comparisons)))
    ax.set_yticklabels(comparisons, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("% of choices preferring A")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    _save(fig, path)
