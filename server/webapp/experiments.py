"""The web app's experiment pages: the list, one experiment's matrix, progress and Table 2, its
buttons (create the study, cancel, delete). They call ``server.experiments.service`` and the study room's
``study_from_experiment``, as ``/experiments`` does; Table 2's files are the JSON API's."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, JSONResponse, Response

from server.core.deps import AccessDep, SessionDep, SettingsDep
from server.experiments import service as experiments
from server.experiments.tables import tables
from server.webapp import presenters
from server.webapp.pages import button, download_redirect, errors_as_page, fmt, page
from study_app.schemas import ExperimentStudyCreate
from study_app.services.experiment_study import study_from_experiment

router = APIRouter()

TABLE2_SHOWN = (("variant", "Variant"), ("dataset", "Dataset"), ("n_runs", "Runs"),
                ("clip_score_eval_mean", "CLIP score (mean)"),
                ("clip_score_eval_sd", "CLIP score (sd)"),
                ("optimize_seconds_mean", "Seconds (mean)"))
#: Table 2's files, served by ``/experiments/{id}/<name>``.
TABLE_FILES = ("table2.png", "table2.csv", "runs.csv")


def experiment_summary(view: dict[str, Any]) -> dict[str, Any]:
    """What the pages and their polling script show of an experiment's view."""
    n = max(1, view["jobs"])
    done = sum(v["iterations_done"] for v in view["variants"])
    total = sum(v["iterations_total"] for v in view["variants"])
    counts = {s: c for s, c in view["counts"].items() if c}
    running = view["status"] in ("queued", "running")
    return {
        "id": view["id"], "name": view["name"], "status": view["status"],
        "status_text": presenters.STATUS_TEXT.get(view["status"], view["status"]),
        "jobs": view["jobs"], "reused": view["reused"], "study_id": view["study_id"],
        "counts": counts,
        "counts_text": ", ".join(f"{c} {presenters.STATUS_TEXT.get(s, s).lower()}"
                                 for s, c in counts.items()) or "no jobs",
        "percent": round(100 * done / total) if total else (100 if view["jobs"] else 0),
        "finished_share": sum(c for s, c in view["counts"].items()
                              if s in ("succeeded", "failed", "cancelled")) / n,
        "eta_text": ("about " + presenters.duration_text(view["eta_seconds"])
                     if view["eta_seconds"] is not None and running
                     else ("measured once a job has run" if running else "finished")),
        "terminal": not running,
        "variants": [{"variant": v["variant"], "jobs": v["jobs"],
                      "percent": round(100 * v["progress"]),
                      "text": f'{v["iterations_done"]} of {v["iterations_total"]} iterations'}
                     for v in view["variants"]],
        "cells": [{**c, "status_text": presenters.STATUS_TEXT.get(c["status"], c["status"])}
                  for c in view["cells"]],
        "failures": view["failures"],
    }


def _grid(view: dict[str, Any]) -> dict[str, Any]:
    """Runs x variants; each grid cell holds that run's and variant's cells (one per seed)."""
    runs: list[int] = []
    variants = [v["variant"] for v in view["variants"]]
    table: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for c in view["cells"]:
        if c["run"] not in runs:
            runs.append(c["run"])
        table.setdefault((c["run"], c["variant"]), []).append(c)
    return {"runs": runs, "variants": variants,
            "rows": [{"run": r, "cells": [table.get((r, v), []) for v in variants]} for r in runs]}


def _view(session, experiment_id: str) -> dict[str, Any]:
    return experiments.experiment_view(session, experiments.get_experiment(session, experiment_id))


@router.get("/experiments", response_class=HTMLResponse)
def experiments_page(request: Request, access: AccessDep, session: SessionDep) -> Response:
    rows, total = experiments.list_experiments(session, 100, 0)
    return page(request, "experiments.html", access, title="Experiments", total=total,
                experiments=[experiment_summary(experiments.experiment_view(session, e))
                             for e in rows])


@router.get("/experiments/{experiment_id}", response_class=HTMLResponse)
def experiment_page(experiment_id: str, request: Request, access: AccessDep,
                    settings: SettingsDep, session: SessionDep) -> Response:
    with errors_as_page(access):
        exp = experiments.get_experiment(session, experiment_id)
        view = experiments.experiment_view(session, exp)
        found = tables(session, settings.storage, exp)
    summary = experiment_summary(view)
    return page(request, "experiment.html", access, title=view["name"], exp=summary,
                grid=_grid(summary),
                table2=[[fmt(r.get(k)) for k, _ in TABLE2_SHOWN] for r in found.rows],
                table2_head=[label for _, label in TABLE2_SHOWN],
                table_failures=found.body.get("failures", []), skipped=view["skipped"],
                config={"status": f"/app/experiments/{view['id']}/status.json"})


@router.get("/experiments/{experiment_id}/status.json")
def experiment_status(experiment_id: str, access: AccessDep, session: SessionDep) -> JSONResponse:
    """The experiment's counts, progress and cells, polled by its page."""
    return JSONResponse(experiment_summary(_view(session, experiment_id)),
                        headers={"Cache-Control": "no-store"})


@router.get("/experiments/{experiment_id}/{name}")
def experiment_file(experiment_id: str, name: str, access: AccessDep) -> Response:
    """Table 2's picture and CSVs at the page's own addresses: the JSON API's routes answer."""
    if name not in TABLE_FILES:
        return JSONResponse({"detail": f"no experiment file called {name!r}"}, status_code=404)
    return download_redirect(f"/experiments/{experiment_id}/{name}")


@router.post("/experiments/{experiment_id}/study")
async def experiment_study(experiment_id: str, access: AccessDep, settings: SettingsDep,
                           session: SessionDep) -> Response:
    """The "Create the study" button: ``POST /experiments/{id}/study`` with its defaults."""
    return await button(access, lambda made: f"/app/studies/{made[0].id}", study_from_experiment,
                        session, settings.storage, experiment_id, ExperimentStudyCreate())


@router.post("/experiments/{experiment_id}/cancel")
async def experiment_cancel(experiment_id: str, access: AccessDep,
                            session: SessionDep) -> Response:
    def cancel() -> None:
        experiments.cancel_experiment(session, experiments.get_experiment(session, experiment_id))

    return await button(access, lambda _: f"/app/experiments/{experiment_id}", cancel)


@router.post("/experiments/{experiment_id}/delete")
async def experiment_delete(experiment_id: str, access: AccessDep, settings: SettingsDep,
                            session: SessionDep) -> Response:
    """The "Delete" button: ``DELETE /experiments/{id}`` (a study showing a job: error page)."""
    return await button(access, lambda _: "/app/experiments", experiments.delete_experiment,
                        session, settings.storage, experiment_id)
