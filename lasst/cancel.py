"""Cancellation that acts inside every phase of a run, not only between iterations.

``stylize`` and ``run_to_directory`` install their caller's ``should_cancel`` as the run's check
(:func:`cancel_checks`, a context variable); the loops of every phase call :func:`checkpoint`
(loading, each batch of the view search, the view pool and the evaluation views, each
optimisation step, each exported file), which raises :class:`Cancelled` once the check answers
True. A check is called often (several times a second on a real scan): it should read a flag,
not ask a database.
"""
from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar
from typing import Callable, Iterator

__all__ = ["Cancelled", "cancel_checks", "checkpoint"]


class Cancelled(Exception):
    """Raised inside a run when its ``should_cancel()`` returned True."""


_check: ContextVar[Callable[[], bool] | None] = ContextVar("lasst_should_cancel", default=None)


@contextmanager
def cancel_checks(should_cancel: Callable[[], bool] | None) -> Iterator[None]:
    """Make ``should_cancel`` the check of every :func:`checkpoint` inside the block (an outer
    check stays when ``should_cancel`` is None)."""
    if should_cancel is None:
        yield
        return
    token = _check.set(should_cancel)
    try:
        yield
    finally:
        _check.reset(token)


def checkpoint(where: str) -> None:
    """Raise :class:`Cancelled` ("cancelled during <where>") when the run's check says so."""
    check = _check.get()
    if check is not None and check():
        raise Cancelled(f"cancelled during {where}")
