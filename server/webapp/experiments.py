"""The web app's experiment pages: the list, the new-experiment form with its run-time estimate,
one experiment's matrix, progress, gallery of variants in 3D and Table 2, its buttons (cancel,
delete; "Create the study" is the study's page, ``study_app.web.studies``). They call
``server.experiments.service``, as ``/experiments`` does; Table 2's files and the meshes are the
JSON API's."""
from __future__ import annotations

import uuid
from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response

from lasst.experiments import seed_spread

from server.core.deps import Access, AccessDep, SessionDep, SettingsDep
from server.core.errors import ServiceError
from server.core.http import validation_sentence
from server.core.models import TERMINAL_STATUSES
from server.core.settings import Settings
from server.deletion import cascade as deletes
from server.experiments import service as experiments
from server.experiments.estimate import estimate_experiment
from server.jobs import service as jobs_service
from server.experiments.schemas import ExperimentCreate
from server.experiments.tables import tables
from server.scenes import service as scenes
from server.webapp import experiment_form, presenters
from server.webapp.pages import (button, errors_as_page, fmt, page,
                                 see_other)

router = APIRouter()

# Table 2 as the paper lays it out (regulariser, sampling, score, time), with the mask column
# and the dataset the CSV adds; rows in the CSV's order (regulariser x sampling, then mask rows).
TABLE2_SHOWN = (("regularization", "Regularization"), ("sampling", "Sampling"),
                ("mask", "Mask"), ("dataset", "Dataset"), ("n_runs", "Runs"),
                ("clip_score_eval_mean", "CLIP score"), ("clip_score_eval_sd", "CLIP score (sd)"),
                ("optimize_seconds_mean", "Optimization time/s"), ("variant", "Variant"))
#: How the paper writes the settings' values in Table 2.
PAPER_WORDS = {"none": "None", "rgb": "RGB", "hsv": "HSV", "lasst": "LASST",
               "text2mesh": "Text2Mesh", "gt": "GT", "predicted": "Predicted",
               "scannet": "ScanNet", "scenenn": "SceneNN"}
#: Table 2's files, served by ``/experiments/{id}/<name>``.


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
                              if s in TERMINAL_STATUSES) / n,
        "eta_text": ("about " + presenters.duration_text(view["eta_seconds"])
                     if view["eta_seconds"] is not None and running
                     else ("estimating" if running else "finished")),
        "eta_seconds": view["eta_seconds"] if running else None,
        "eta_basis": (view.get("eta_basis") or "") if running else "",
        "succeeded": view["counts"].get("succeeded", 0),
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


#: Fixed decimals of Table 2's numbers on the page (every row alike).
TABLE2_DECIMALS = {"clip_score_eval_mean": 4, "clip_score_eval_sd": 4, "optimize_seconds_mean": 2}


def table2_cells(row: dict[str, Any]) -> list[str]:
    """One Table 2 row as the page shows it: the paper's words for settings, numbers to fixed
    decimals (``TABLE2_DECIMALS``)."""
    out = []
    for key, _ in TABLE2_SHOWN:
        v = row.get(key)
        if key in ("regularization", "sampling", "mask", "dataset"):
            out.append(PAPER_WORDS.get(str(v), str(v)) if v not in (None, "") else fmt(v))
        elif key in TABLE2_DECIMALS and isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append(f"{float(v):.{TABLE2_DECIMALS[key]}f}")
        else:
            out.append(fmt(v))
    return out


def table2_shown_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Table 2's rows for the page: with one dataset, its "all" rows repeat its own ones and are
    left out (the CSV and JSON keep them)."""
    datasets = {r.get("dataset") for r in rows} - {"all"}
    if len(datasets) <= 1:
        return [r for r in rows if r.get("dataset") != "all"] or rows
    return rows


def skipped_text(skipped: list[dict[str, Any]]) -> list[str]:
    """A sentence per skipped variant (nothing when none was): ``mask=predicted skipped: ...``."""
    return [f"{s.get('variant', 'a variant')} skipped: {s.get('reason', 'not run')}"
            for s in skipped]


def gallery(view: dict[str, Any], run: int | None = None,
            seed: int | None = None) -> dict[str, Any] | None:
    """The 3D gallery's choices: the experiment's runs and seeds, the one shown (``run`` and
    ``seed`` where the experiment has them, else its first), the variants in order and each
    run's original room. The page's script shows the original and each variant's result at
    that run and seed (one room and frame, so the views line up when linked), adding results
    as their jobs finish; None for an experiment without cells."""
    if not view["cells"]:
        return None
    runs = list(dict.fromkeys(c["run"] for c in view["cells"]))
    seeds = list(dict.fromkeys(c["seed"] for c in view["cells"]))
    originals = {str(c["run"]): f"/scenes/{c['scene_id']}/mesh.glb" for c in view["cells"]}
    return {"runs": runs, "seeds": seeds, "run": run if run in runs else runs[0],
            "seed": seed if seed in seeds else seeds[0],
            "variants": [v["variant"] for v in view["variants"]], "originals": originals}


#: Fixed decimals of the spread over seeds (CLIP scores, as in Table 2).
SPREAD_DECIMALS = 4


def spread_rows(rows: list[dict[str, Any]], seeds: list[int]) -> list[dict[str, Any]]:
    """``lasst.experiments.seed_spread``'s rows as the page shows them: a score per seed (a
    dash where that seed has no result yet), mean ± sd and the range, to fixed decimals."""
    def num(x: float | None) -> str:
        return "–" if x is None else f"{x:.{SPREAD_DECIMALS}f}"

    return [{"variant": r["variant"], "n": r["n_seeds"],
             "per_seed": [num(r["per_seed"].get(s)) for s in seeds],
             "mean_sd": num(r["mean"]) + ("" if r["sd"] is None else f" ± {num(r['sd'])}"),
             "range": (f"{num(r['min'])} to {num(r['max'])}" if r["n_seeds"] > 1 else "–")}
            for r in rows]


def _view(session, settings: Settings, experiment_id: str) -> dict[str, Any]:
    return experiments.experiment_view(session, experiments.get_experiment(session, experiment_id),
                                       jobs_service.queue_outlook(session, settings))


@router.get("/experiments", response_class=HTMLResponse)
def experiments_page(request: Request, access: AccessDep, settings: SettingsDep,
                     session: SessionDep) -> Response:
    rows, total = experiments.list_experiments(session, 100, 0)
    outlook = jobs_service.queue_outlook(session, settings)
    return page(request, "experiments.html", access, title="Experiments", total=total,
                experiments=[experiment_summary(experiments.experiment_view(session, e, outlook))
                             for e in rows])


def _scene_list(session) -> list:
    rows, _ = scenes.list_scenes(session, 200, 0)
    return rows


def _form_page(request: Request, access: Access, session, settings: Settings,
               scene_id: str | None, form: dict[str, Any] | None = None,
               error: str | None = None, status_code: int = 200) -> Response:
    all_scenes = _scene_list(session)
    scene = next((s for s in all_scenes if s.id == scene_id), None)
    if scene is None and all_scenes and not scene_id:
        scene = all_scenes[0]
    form = form or experiment_form.blank_form(scene)
    estimate = None
    if scene is not None:
        try:
            estimate = _estimate_text(estimate_experiment(
                session, experiment_form.experiment_body(
                    {**form, "name": form.get("name") or "estimate",
                     "prompts": form["prompts"] or {c.name: "x" for c in scene.categories[:1]}},
                    scene), settings.max_experiment_jobs, _queue_s(session, settings)))
        except (ValueError, ServiceError):
            estimate = None
    return page(request, "experiment_new.html", access, status_code=status_code,
                title="New experiment", scenes=[presenters.scene_row(s) for s in all_scenes],
                scene=scene, legend=presenters.legend(scene.categories) if scene else [],
                base=experiment_form.BASE.name,
                base_text=experiment_form.settings_text(experiment_form.BASE.changes),
                choices=experiment_form.variant_choices(scene), form=form, error=error,
                estimate=estimate, idempotency_key=str(uuid.uuid4()),
                max_iterations=settings.max_iterations,
                config={"estimate": "/app/experiments/estimate.json"})


def _queue_s(session, settings: Settings) -> float:
    """How long a job sent now waits for a worker."""
    return jobs_service.queue_places(session, settings)[None].start_in_s


def _estimate_text(est: dict[str, Any]) -> dict[str, Any]:
    """The estimate as the form shows it (and its script receives); each line's ``basis`` is its
    hover text."""
    rows = []
    for v in est["variants"]:
        per_job = v["seconds"] / v["jobs"] if v["jobs"] else 0.0
        rows.append({"variant": v["variant"], "jobs": v["jobs"], "seconds": v["seconds"],
                     "source": v["source"], "basis": f'Per job: {v["basis"]}',
                     "text": (f'{v["variant"]}: about {presenters.duration_text(v["seconds"])} '
                              f'({v["jobs"]} job{"" if v["jobs"] == 1 else "s"} of about '
                              f'{presenters.duration_text(per_job)}, {v["source"]})')})
    wait = est.get("queue_s") or 0.0
    queue = (f', after about {presenters.duration_text(wait)} of jobs already queued or running'
             if wait >= 1 else "")
    return {"seconds": est["seconds"], "jobs": est["jobs"], "variants": rows, "queue_s": wait,
            "total_text": (f'About {presenters.duration_text(est["seconds"])} for '
                           f'{est["jobs"]} job{"" if est["jobs"] == 1 else "s"}, run one after '
                           f'another{queue}'),
            "basis": ("Each job: loading and export, a view search per category and its "
                      f'iterations, from {est["measured_jobs"]} finished jobs measured on this '
                      "service (hover a variant for its figures)"),
            "measured_jobs": est["measured_jobs"]}


@router.get("/experiments/new", response_class=HTMLResponse)
def new_experiment_page(request: Request, access: AccessDep, settings: SettingsDep,
                        session: SessionDep, scene: str | None = None) -> Response:
    return _form_page(request, access, session, settings, scene)


@router.get("/experiments/estimate.json")
def experiment_estimate(request: Request, access: AccessDep, settings: SettingsDep,
                        session: SessionDep) -> JSONResponse:
    """The form's run-time estimate for its current values (the form's fields as the query)."""
    shown = experiment_form.shown_form(request.query_params)
    try:
        scene = scenes.get_scene(session, shown["scene_id"])
        if not any(v.strip() for v in shown["prompts"].values()):
            shown["prompts"] = {c.name: "x" for c in scene.categories[:1]}
        body = experiment_form.experiment_body({**shown, "name": shown["name"] or "estimate"},
                                               scene)
        est = estimate_experiment(session, body, settings.max_experiment_jobs,
                                  _queue_s(session, settings))
    except ServiceError as exc:
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)
    except ValueError as exc:
        return JSONResponse({"detail": str(exc)}, status_code=422)
    return JSONResponse(_estimate_text(est), headers={"Cache-Control": "no-store"})


@router.post("/experiments/new")
async def create_experiment(request: Request, access: AccessDep, settings: SettingsDep,
                            session: SessionDep) -> Response:
    """The form, submitted through the same service function as ``POST /experiments``."""
    form = await request.form()
    shown = experiment_form.shown_form(form)
    try:
        scene = scenes.get_scene(session, shown["scene_id"])
    except ServiceError as exc:
        return await run_in_threadpool(_form_page, request, access, session, settings, None,
                                       None, exc.detail, exc.status_code)
    try:
        body = ExperimentCreate(**experiment_form.experiment_body(shown, scene))
        key = form.get("idempotency_key")
        key = key.strip() if isinstance(key, str) and key.strip() else None
        exp, _ = await run_in_threadpool(experiments.create_experiment, session, settings, body,
                                         key)
    except ServiceError as exc:
        return await run_in_threadpool(_form_page, request, access, session, settings, scene.id,
                                       shown, exc.detail, exc.status_code)
    except ValueError as exc:  # pydantic's ValidationError included
        errors = getattr(exc, "errors", None)
        sentence = validation_sentence(errors()) if callable(errors) else str(exc)
        return await run_in_threadpool(_form_page, request, access, session, settings, scene.id,
                                       shown, sentence, 422)
    return see_other(f"/app/experiments/{exp.id}")


def _tables_context(session, settings: Settings, exp, view: dict[str, Any]) -> dict[str, Any]:
    """What ``_experiment_tables.html`` shows: Table 2, each variant's spread over seeds, the
    picture (its address changes with the jobs that succeeded, so a browser fetches it anew)."""
    found = tables(session, settings.storage, exp)
    seeds = list(dict.fromkeys(c["seed"] for c in view["cells"]))
    return {"exp_id": view["id"],
            "table2": [table2_cells(r) for r in table2_shown_rows(found.rows)],
            "table2_head": [label for _, label in TABLE2_SHOWN],
            "spread": spread_rows(seed_spread(found.records), seeds), "seeds": seeds,
            "picture_version": len(found.records)}


@router.get("/experiments/{experiment_id}", response_class=HTMLResponse)
def experiment_page(experiment_id: str, request: Request, access: AccessDep,
                    settings: SettingsDep, session: SessionDep, seed: int | None = None,
                    run: int | None = None) -> Response:
    """An experiment's page; ``seed`` and ``run`` choose what its gallery shows first."""
    with errors_as_page(access):
        exp = experiments.get_experiment(session, experiment_id)
        view = experiments.experiment_view(session, exp,
                                           jobs_service.queue_outlook(session, settings))
        shown_tables = _tables_context(session, settings, exp, view)
    summary = experiment_summary(view)
    shown = gallery(view, run, seed)
    return page(request, "experiment.html", access, title=view["name"], exp=summary,
                grid=_grid(summary), gallery=shown, **shown_tables,
                skipped=skipped_text(view["skipped"]),
                config={"status": f"/app/experiments/{view['id']}/status.json",
                        "tables": f"/app/experiments/{view['id']}/tables.html",
                        "gallery": shown, "cells": summary["cells"],
                        "terminal": summary["terminal"], "succeeded": summary["succeeded"]})


@router.get("/experiments/{experiment_id}/tables.html", response_class=HTMLResponse)
def experiment_tables(experiment_id: str, request: Request, access: AccessDep,
                      settings: SettingsDep, session: SessionDep) -> Response:
    """Table 2, the spread over seeds and the picture as the page shows them: fetched by the
    page's script as jobs finish."""
    exp = experiments.get_experiment(session, experiment_id)
    view = experiments.experiment_view(session, exp)
    return page(request, "_experiment_tables.html", access, banner=None,
                **_tables_context(session, settings, exp, view))


@router.get("/experiments/{experiment_id}/status.json")
def experiment_status(experiment_id: str, access: AccessDep, settings: SettingsDep,
                      session: SessionDep) -> JSONResponse:
    """The experiment's counts, progress, time left and cells, polled by its page."""
    return JSONResponse(experiment_summary(_view(session, settings, experiment_id)),
                        headers={"Cache-Control": "no-store"})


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
    return await button(access, lambda _: "/app/experiments", deletes.delete_experiment,
                        session, settings.storage, experiment_id)
