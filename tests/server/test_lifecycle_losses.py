"""The loss curve's row follows the job's ownership: written with the progress only by the
owning attempt, cleared when a new attempt claims the job, read back by the jobs service."""
from __future__ import annotations

from test_lifecycle import _job, _stop_heartbeat, db  # noqa: F401 - db is a fixture

CURVE = {"categories": [{"name": "floor", "iterations": [1, 2], "semantic": [-0.5, -0.6],
                         "forbidden": [0.1, 0.1], "regularization": [0.0, 0.01],
                         "total": [-0.4, -0.49]}]}
CLOCK = {"phase": "optimising", "category_index": 1, "optimise_s": 1.0, "iterations_timed": 2,
         "search_s": [0.5], "phases": []}


def test_losses_are_written_by_the_owner_and_cleared_by_a_new_attempt(db):  # noqa: F811
    from server.jobs import lifecycle
    from server.jobs import service

    session, settings = db
    job_id = _job(session)
    assert service.get_losses(session, job_id) == {"categories": []}
    first = lifecycle.claim(session, settings, job_id, "w1")
    assert service.get_job(session, job_id).phase == "loading"
    assert lifecycle.heartbeat(session, first, {"phase": "optimising", "iteration": 2},
                               losses=(CURVE, CLOCK)) == (True, False)
    assert service.get_losses(session, job_id) == CURVE
    assert service.get_run_clock(session, job_id)["search_s"] == [0.5]
    assert service.get_job(session, job_id).phase == "optimising"
    # written again: one row, the newest curve
    longer = {"categories": [dict(CURVE["categories"][0], iterations=[1, 2, 3],
                                  semantic=[-0.5, -0.6, -0.7], forbidden=[0.1] * 3,
                                  regularization=[0, 0.01, 0.02], total=[-0.4, -0.49, -0.58])]}
    assert lifecycle.record_losses(session, first, longer, CLOCK)
    assert service.get_losses(session, job_id) == longer

    _stop_heartbeat(session, job_id)
    lifecycle.recover(session, settings)
    second = lifecycle.claim(session, settings, job_id, "w2")
    assert second.attempt == 2
    assert service.get_losses(session, job_id) == {"categories": []}  # not this attempt's
    # the old attempt can write neither progress nor a curve any more
    assert lifecycle.heartbeat(session, first, {"iteration": 9}, losses=(CURVE, CLOCK)) == (False, True)
    assert not lifecycle.record_losses(session, first, CURVE, CLOCK)
    assert service.get_losses(session, job_id) == {"categories": []}
