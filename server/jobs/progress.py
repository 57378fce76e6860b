"""What a running job's monitor keeps between its writes: the loss curve, thinned, and the clock
of the time estimate. Both are fed by the pipeline's progress events (every iteration, so no
I/O here) and read by the monitor when it writes the job's progress. The clock's one reading,
the time left, is here too (``run_estimate``): the job page shows it.
"""
from __future__ import annotations

import datetime as dt
import math
import time
from typing import Any

#: At most this many points per category are kept: a 700-iteration run keeps every iteration,
#: a longer one every second, fourth, ... (the page draws a few hundred pixels anyway).
MAX_POINTS = 500
TERMS = ("semantic", "forbidden", "regularization", "total")


def _finite(x: Any) -> float | None:
    if x is None:
        return None
    x = float(x)
    return round(x, 6) if math.isfinite(x) else None


class LossHistory:
    """Per category: the iterations kept and each loss term at them.

    Iteration 1 and every ``stride``-th after it are kept; when more than ``max_points`` are
    kept, every other one is dropped and the stride doubles, so the kept iterations stay evenly
    spaced. The latest iteration is always shown, kept or not.
    """

    def __init__(self, max_points: int = MAX_POINTS) -> None:
        if max_points < 2:
            raise ValueError(f"max_points must be at least 2, got {max_points}")
        self.max_points = max_points
        self.categories: list[dict[str, Any]] = []
        self.version = 0

    def _category(self, index: int, name: str) -> dict[str, Any]:
        while len(self.categories) <= index:
            self.categories.append({"name": "", "stride": 1, "iterations": [],
                                    **{t: [] for t in TERMS}, "last": None})
        cat = self.categories[index]
        if name and not cat["name"]:
            cat["name"] = name
        return cat

    def start(self, index: int, name: str) -> None:
        """A category's phase began (its curve is shown, empty, from now on)."""
        self._category(index, name)
        self.version += 1

    def add(self, index: int, name: str, iteration: int, terms: dict[str, Any]) -> None:
        cat = self._category(index, name)
        point = (int(iteration), *(_finite(terms.get(t)) for t in TERMS))
        cat["last"] = point
        self.version += 1
        if (point[0] - 1) % cat["stride"]:
            return
        cat["iterations"].append(point[0])
        for t, v in zip(TERMS, point[1:]):
            cat[t].append(v)
        if len(cat["iterations"]) > self.max_points:
            for key in ("iterations", *TERMS):
                cat[key] = cat[key][::2]
            cat["stride"] *= 2

    def snapshot(self) -> dict[str, Any]:
        """``{"categories": [{"name", "iterations", "semantic", ..., "total"}]}`` (JSON-able)."""
        out = []
        for cat in self.categories:
            entry = {"name": cat["name"], "iterations": list(cat["iterations"]),
                     **{t: list(cat[t]) for t in TERMS}}
            last = cat["last"]
            if last is not None and (not entry["iterations"] or entry["iterations"][-1] != last[0]):
                entry["iterations"].append(last[0])
                for t, v in zip(TERMS, last[1:]):
                    entry[t].append(v)
            out.append(entry)
        return {"categories": out}


class RunClock:
    """Where the run's time went, for an estimate that a view search cannot raise: seconds spent
    optimising and the iterations they ran (the rate), each finished view search's seconds, and
    when the current phase began."""

    def __init__(self) -> None:
        self.phase: str | None = None
        self.category_index = 0  # 1-based, as the job row has it
        self._phase_t = time.monotonic()
        self._phase_wall = dt.datetime.now(dt.timezone.utc)
        self.optimise_s = 0.0
        self.iterations_timed = 0
        self._optimise_open = 0.0  # this optimising phase's seconds up to its latest iteration
        self._phase_iterations = 0
        self.search_s: list[float] = []
        # every phase so far: [phase, category index (1-based), category name, seconds or None
        # for the current one]; the page lists them
        self.phases: list[list[Any]] = []
        self.version = 0

    def enter(self, phase: str, category_index: int, category_name: str = "") -> None:
        now = time.monotonic()
        if self.phase == "searching views":
            self.search_s.append(round(now - self._phase_t, 3))
        elif self.phase == "optimising":
            self._close_optimising()
        if self.phases:
            self.phases[-1][3] = round(now - self._phase_t, 3)
        self.phases.append([phase, category_index, category_name, None])
        self.phase, self.category_index = phase, category_index
        self._phase_t, self._phase_wall = now, dt.datetime.now(dt.timezone.utc)
        self.version += 1

    def iteration(self, category_index: int, category_name: str = "") -> None:
        if self.phase != "optimising" or category_index != self.category_index:
            self.enter("optimising", category_index, category_name)
        self._optimise_open = time.monotonic() - self._phase_t
        self._phase_iterations += 1
        self.version += 1

    def _close_optimising(self) -> None:
        self.optimise_s += self._optimise_open
        self.iterations_timed += self._phase_iterations
        self._optimise_open, self._phase_iterations = 0.0, 0

    def snapshot(self) -> dict[str, Any]:
        return {"phase": self.phase, "category_index": self.category_index,
                "phase_started_at": self._phase_wall.isoformat(),
                "optimise_s": round(self.optimise_s + self._optimise_open, 4),
                "iterations_timed": self.iterations_timed + self._phase_iterations,
                "search_s": list(self.search_s),
                "phases": [list(p) for p in self.phases[-64:]]}


def _aware(t: dt.datetime | None) -> dt.datetime | None:
    if t is None:
        return None
    return t if t.tzinfo else t.replace(tzinfo=dt.timezone.utc)


def clock_rate(clock: dict[str, Any] | None) -> float | None:
    """Iterations per second of optimisation alone (view searches and set-up excluded)."""
    if not clock:
        return None
    n, secs = clock.get("iterations_timed") or 0, clock.get("optimise_s") or 0.0
    return n / secs if n > 0 and secs > 0 else None


def time_left(job, clock: dict[str, Any] | None, n: int, remaining: int,
              now: dt.datetime) -> float | None:
    """Seconds left of a running job, from where its time went (``clock``, written by its
    worker): the iterations to go at the measured optimisation rate, plus, for each view search
    still to come, the mean of the searches done, less what the current search has run.

    A view search cannot raise it: the rate, the iterations to go and the searches done do not
    change while one runs, and the current search's share only shrinks. None while no rate is
    measured yet (during the first category's search) and while the results are written.
    """
    rate = clock_rate(clock)
    phase = getattr(job, "phase", None)
    if rate is None or phase in ("exporting", "baking"):
        return None
    left = remaining / rate
    if (job.settings or {}).get("sampling", "lasst") == "lasst":
        done = [float(x) for x in clock.get("search_s") or []]
        mean = sum(done) / len(done) if done else 0.0
        k = job.category_index or 1
        left += mean * max(0, n - k)
        if phase == "searching views":
            started = _parse_time(clock.get("phase_started_at"))
            ran = (now - started).total_seconds() if started else 0.0
            left += max(0.0, mean - max(0.0, ran))
    return left


def _parse_time(text: Any) -> dt.datetime | None:
    try:
        return _aware(dt.datetime.fromisoformat(str(text)))
    except ValueError:
        return None

def run_estimate(job, clock: dict[str, Any] | None, n: int, total: int, done: int,
                 now: dt.datetime) -> tuple[float | None, float | None]:
    """(iterations per second, seconds left) of a job with ``done`` of its ``total`` iterations
    run; the time left only while it runs.

    With the worker's clock the time left counts optimisation and view searches apart
    (``time_left``). Without one (before the worker wrote its first clock) it divides the
    iterations still to run by the rate measured since the job started, which errs on the long
    side while a category is being prepared.
    """
    running = job.status == "running"
    if clock and getattr(job, "phase", None):
        return clock_rate(clock), (time_left(job, clock, n, total - done, now) if running
                                   else None)
    started = _aware(job.started_at)
    elapsed = (now - started).total_seconds() if started and running else None
    rate = done / elapsed if elapsed and elapsed > 0 and done > 0 else None
    return rate, ((total - done) / rate if rate and running else None)
