"""What the pages show, computed from the service's stored rows (no HTTP, no templates here)."""
from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lasst.categories import category_color as palette_color
from lasst.report import unchanged_text

from server.core.models import TERMINAL_STATUSES
from server.jobs.progress import run_estimate

STATUS_TEXT = {"queued": "Queued", "running": "Running", "succeeded": "Done",
               "failed": "Failed", "cancelled": "Cancelled"}


# --- the method's switches -----------------------------------------------------------------------
@dataclass(frozen=True)
class Choice:
    name: str
    label: str
    help: str
    choices: tuple[str, ...]
    default: str


def method_choices() -> list[Choice]:
    """The new-job form's selects: names, choices, defaults and help text from lasst.settings."""
    from dataclasses import fields

    from lasst.settings import StylizeSettings

    labels = {"sampling": "View sampling", "mask": "Semantic mask",
              "regularization": "Colour regulariser"}
    out = []
    for f in fields(StylizeSettings):
        if f.name in labels:
            out.append(Choice(f.name, labels[f.name], f.metadata["help"],
                              tuple(f.metadata["choices"]), f.default))
    return out


def default_iterations() -> int:
    from lasst.settings import StylizeSettings

    return StylizeSettings().iterations


def default_seed() -> int:
    from lasst.settings import StylizeSettings

    return StylizeSettings().seed


def parse_options(text: str) -> dict[str, Any]:
    """``name = value`` lines (values as JSON where they parse, text otherwise); ValueError."""
    out: dict[str, Any] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if "=" not in line:
            raise ValueError(f"other settings, line {number}: expected 'name = value', got {line!r}")
        name, value = (s.strip() for s in line.split("=", 1))
        if not name:
            raise ValueError(f"other settings, line {number}: the setting's name is empty")
        try:
            out[name] = json.loads(value)
        except ValueError:
            out[name] = value
    return out


# --- scenes --------------------------------------------------------------------------------------
def category_color(category_id: int) -> str:
    """The category's display colour, ``#rrggbb`` (``lasst.categories.category_color``: no two
    commonly present categories look alike)."""
    return palette_color(category_id)


def legend(categories) -> list[dict[str, Any]]:
    rows = []
    for c in categories:
        cid, name, n = (c.id, c.name, c.vertices) if hasattr(c, "id") else (c["id"], c["name"], c["vertices"])
        rows.append({"id": int(cid), "name": str(name), "vertices": int(n),
                     "color": category_color(int(cid))})
    return sorted(rows, key=lambda r: -r["vertices"])


def labels_provenance_text(provenance: dict[str, Any] | None) -> str | None:
    """One sentence on how predicted labels were made (the label sidecar), None for uploaded ones."""
    if not provenance:
        return None
    st = provenance.get("structure") or {}
    parts = [f"up axis {st.get('up_axis')} ({st.get('up_how')})"]
    if st.get("floor_height") is not None:
        parts.append(f"floor at {st['floor_height']:.3g}")
    if st.get("ceiling_height") is not None:
        parts.append(f"ceiling at {st['ceiling_height']:.3g}")
    walls = st.get("walls")
    if walls is not None:
        parts.append(f"{walls} wall{'' if walls == 1 else 's'}")
    how = "floor, walls and ceiling from the geometry"
    if provenance.get("objects"):
        how += " and objects by text-prompted segmentation"
    return f"Labels predicted on upload: {how}; " + ", ".join(parts) + "."


def scene_row(scene) -> dict[str, Any]:
    return {"id": scene.id, "name": scene.name or scene.id[:8], "dataset": scene.dataset,
            "vertices": scene.num_vertices, "faces": scene.num_faces,
            "categories": len(scene.categories),
            "has_predicted": scene.predicted_labels_path is not None,
            "labels_predicted": labels_provenance_text(scene.labels_provenance),
            "created": scene.created_at.strftime("%Y-%m-%d %H:%M")}


# --- jobs ----------------------------------------------------------------------------------------
def duration_text(seconds: float | None) -> str:
    if seconds is None:
        return ""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


PHASE_TEXT = {"loading": "loading the scene and the model",
              "compiling": "compiling CLIP for this machine (once)", "exporting": "exporting",
              "baking": "baking the texture"}


def _running_caption(job, n: int, per: int, index: int | None, it: int) -> list[str]:
    phase = getattr(job, "phase", None)
    name = job.category_name or "the room"
    if phase == "searching views":
        return [phase_caption(phase, index, n, name)]
    if phase == "optimising" and index:
        parts = [f"{phase_caption(phase, index, n, name)}: iteration {it} of {per}"]
        if job.loss is not None:
            parts.append(f"loss {job.loss:.4f}")
        return parts
    if phase in PHASE_TEXT:
        return [PHASE_TEXT[phase]]
    # a row written by a worker that reports no phase
    if not index:
        return ["preparing"]
    parts = [f"category {index} of {n}" + (f" ({job.category_name})" if job.category_name else ""),
             f"iteration {it} of {per}"]
    if job.loss is not None:
        parts.append(f"loss {job.loss:.4f}")
    return parts


def phase_caption(phase: str, index: int | None, n: int, name: str | None) -> str:
    """What a phase is called on the page ("searching views for floor (2 of 3)")."""
    if phase == "searching views":
        return f"searching views for {name or 'the room'}" + (f" ({index} of {n})" if index else "")
    if phase == "optimising":
        return f"optimising {name or 'the room'}" + (f" ({index} of {n})" if index and n > 1 else "")
    return PHASE_TEXT.get(phase, phase)


def _phase_seconds(secs: Any) -> str:
    if not isinstance(secs, (int, float)):
        return ""
    return f"{secs:.1f} s" if secs < 10 else duration_text(secs)


def timeline(clock: dict[str, Any] | None, n: int) -> list[dict[str, Any]]:
    """The phases so far, each with its caption and seconds (None for the current one)."""
    out = []
    for entry in (clock or {}).get("phases") or []:
        try:
            phase, index, name, secs = entry
        except (TypeError, ValueError):
            continue
        out.append({"phase": phase, "caption": phase_caption(str(phase), index, n, name),
                    "seconds": secs, "duration": _phase_seconds(secs)})
    return out


def ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def queue_caption(forecast) -> str:
    """A queued job's place and expected start ("2nd in line (3 jobs ahead) · starts in about
    40 s · runs about 1 min 10 s")."""
    place = "next to start" if forecast.position == 1 else f"{ordinal(forecast.position)} in line"
    if forecast.ahead:
        place += f" ({forecast.ahead} job{'' if forecast.ahead == 1 else 's'} ahead)"
    start = ("starts as soon as a worker is free" if forecast.start_in_s < 1 else
             f"starts in about {duration_text(forecast.start_in_s)}")
    return (f"waiting for a worker: {place} · {start} · runs about "
            f"{duration_text(forecast.estimate.seconds)}")


def progress(job, now: dt.datetime | None = None,
             clock: dict[str, Any] | None = None, forecast=None) -> dict[str, Any]:
    """A job's progress as the bar and its caption show it.

    The rate and the time left are ``server.jobs.progress.run_estimate``'s, from the worker's
    clock (``clock``); a queued job's place and start are ``forecast``'s
    (``server.jobs.estimate.queue_forecast``). ``basis`` says what the estimate shown rests on.
    """
    now = now or dt.datetime.now(dt.timezone.utc)
    n = job.category_count or len(job.prompts) or 1
    per = job.iterations or int(job.settings.get("iterations", 0)) or 1
    total = n * per
    index = job.category_index
    it = job.iteration or 0
    done = 0
    if job.status == "succeeded":
        done = total
    elif index:
        done = min(total, (index - 1) * per + it)
    running = job.status == "running"
    phase = getattr(job, "phase", None)
    rate, eta_s = run_estimate(job, clock, n, total, done, now)
    parts: list[str] = []
    basis = ""
    if running and eta_s is not None and rate:
        basis = (f"this run's own clock: {total - done} iterations left at {rate:.2f} per second"
                 " of optimisation, plus the mean of its view searches so far for each one to come")
    if running:
        parts.extend(_running_caption(job, n, per, index, it))
        if job.cancel_requested:
            parts.append("cancelling: stops at the next iteration")
        elif eta_s is not None:
            parts.append(f"about {duration_text(eta_s)} left")
        elif phase in ("loading", "searching views", "optimising"):
            parts.append("estimating the time left")
    elif job.status == "queued":
        if forecast is not None:
            parts.append(queue_caption(forecast))
            basis = forecast.basis
        else:
            parts.append("waiting for a worker")
    elif job.status == "succeeded":
        total_s = (job.timings or {}).get("total_s")
        parts.append(f"{n} categor{'y' if n == 1 else 'ies'} × {per} iterations"
                     + (f" in {duration_text(total_s)}" if total_s is not None else ""))
    elif job.status == "failed":
        parts.append(job.error or "failed")
    elif job.status == "cancelled":
        parts.append("cancelled" + (f" at category {index} of {n}, iteration {it}" if index else ""))
    return {
        "id": job.id, "status": job.status, "status_text": STATUS_TEXT[job.status],
        "phase": phase if running else None,
        "terminal": job.status in TERMINAL_STATUSES, "done": done, "total": total,
        "percent": round(100.0 * done / total, 1) if total else 0.0,
        "category_index": index, "category_count": n, "category_name": job.category_name,
        "iteration": job.iteration, "iterations": per, "loss": job.loss,
        "rate_per_s": round(rate, 3) if rate else None,
        "eta_s": round(eta_s, 1) if eta_s is not None else None,
        "caption": " · ".join(parts), "cancel_requested": job.cancel_requested,
        "can_cancel": job.status in ("queued", "running") and not job.cancel_requested,
        "error": job.error,
        "timeline": timeline(clock, n), "basis": basis,
        "queue_position": forecast.position if forecast is not None and job.status == "queued"
        else None,
        "start_in_s": round(forecast.start_in_s, 1) if forecast is not None
        and job.status == "queued" else None,
    }


def job_row(job, scenes_by_id: dict[str, Any], forecast=None) -> dict[str, Any]:
    scene = scenes_by_id.get(job.scene_id)
    return {"id": job.id, "short": job.id[:8], "scene_id": job.scene_id,
            "scene_name": (scene.name or scene.id[:8]) if scene is not None else job.scene_id[:8],
            "prompts": job.prompts, "created": job.created_at.strftime("%Y-%m-%d %H:%M:%S"),
            "progress": progress(job, forecast=forecast)}


def _num(x: Any, digits: int = 4) -> str:
    if isinstance(x, bool) or x is None:
        return "–"
    if isinstance(x, (int, float)):
        return f"{x:.{digits}f}" if isinstance(x, float) else str(x)
    return str(x)


def signed_change(before: Any, after: Any) -> str:
    """after - before with its sign ("+0.0123"); more digits when four would show 0.0000."""
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (before, after)):
        return "–"
    d = float(after) - float(before)
    if d != d:
        return "–"
    return f"{d:+.4f}" if abs(d) >= 5e-4 or d == 0 else f"{d:+.6f}"


def report_rows(report: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Per category of a parsed ``report.json``: vertices, views, losses, CLIP scores
    before/after, seconds."""
    if report is None:
        return []
    rows = []
    for c in report.get("categories") or []:
        losses = c.get("final_losses") or {}
        rows.append({
            "name": c.get("name"), "prompt": c.get("prompt"), "vertices": c.get("vertices"),
            "views": c.get("views_found"), "candidates": c.get("view_candidates"),
            "iterations": c.get("iterations"),
            "loss": _num(losses.get("total")),
            "losses": ", ".join(f"{k} {_num(v)}" for k, v in losses.items() if k != "total"),
            "clip_before": _num(c.get("clip_score_before")), "clip_after": _num(c.get("clip_score")),
            "clip_change": signed_change(c.get("clip_score_before"), c.get("clip_score")),
            "unchanged": (unchanged_text(str(c.get("name")), float(c["color_change"]))
                          if c.get("unchanged") and c.get("color_change") is not None else None),
            "preprocess_s": _num(c.get("preprocess_seconds"), 2),
            "optimize_s": _num(c.get("optimize_seconds"), 2),
        })
    return rows


def settings_rows(job) -> list[tuple[str, str]]:
    keys = ("sampling", "mask", "regularization", "iterations", "seed", "image_size", "n_views",
            "lr")
    return [(k, str(job.settings.get(k))) for k in keys if k in job.settings] + [
        ("CLIP model", Path(job.clip_model).name or job.clip_model)]


# --- predicted labels ----------------------------------------------------------------------------
#: Below this confidence a predicted vertex is shown as unsure (the scene page's marking).
LOW_CONFIDENCE = 0.5


def confidence_summary(labels: list[int], confidence: list[float] | None,
                       threshold: float = LOW_CONFIDENCE) -> dict[str, Any] | None:
    """What the scene page's confidence legend says: the share of predicted vertices below
    ``threshold``, overall and per class (``{"below": 0.12, "classes": [{"name", "below",
    "vertices"}]}``), None without a confidence file."""
    if confidence is None or not len(labels):
        return None
    import numpy as np

    from lasst.categories import category_name

    lab = np.asarray(labels, dtype=np.int64)
    low = np.asarray(confidence, dtype=np.float64) < threshold
    ids, counts = np.unique(lab, return_counts=True)
    lows = np.bincount(np.searchsorted(ids, lab[low]), minlength=len(ids))
    classes = [{"id": int(i), "name": category_name(int(i)) if i else "unlabelled",
                "vertices": int(n), "below": float(k) / int(n), "color": category_color(int(i))}
               for i, n, k in sorted(zip(ids, counts, lows), key=lambda t: -t[1])]
    return {"below": float(low.mean()), "threshold": threshold, "classes": classes}


def percent(x: float) -> str:
    """A share as the page writes it: ``12.3 %``, ``0 %``, ``< 0.1 %``."""
    if x == 0:
        return "0 %"
    if x < 0.001:
        return "< 0.1 %"
    return f"{100 * x:.1f} %"
