"""The pages a share link opens, for someone not signed in: a job's (its state, loss curve, the
original and the result in 3D, the pictures, the report, the downloads) or an experiment's (its
progress, matrix, gallery and Table 2, each of its jobs a page of the same link). Read-only:
no form, no button that changes anything. Everything the pages fetch goes through the link's
own routes (``/shared/{token}/...``, ``server.shares.routes``), never through a sign-in.

An unknown, revoked or expired link shows the error page with 404 (429 while the client is
throttled, ``server.shares.service.open_share``).
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from server.core.deps import SessionDep, SettingsDep
from server.core.errors import ServiceError
from server.core.schemas import JobStored
from server.core.storage import RESULT_FILES, TEXTURED_RESULT_FILES
from server.experiments import service as experiments
from server.experiments.tables import tables
from server.jobs import service as jobs
from server.scenes import service as scenes
from server.shares import service as shares
from server.webapp import presenters
from server.webapp.experiments import (TABLE2_SHOWN, experiment_summary, gallery, table2_cells,
                                       table2_shown_rows)
from server.webapp.jobs import DOWNLOADS, TEXTURED_DOWNLOADS, _report, _stored, restyled_ids
from server.webapp.pages import ShownAsPage, page

router = APIRouter()


def _client(request: Request) -> str | None:
    return request.client.host if request.client else None


def _open(request: Request, session, settings, token: str):
    try:
        return shares.open_share(session, settings, token, _client(request))
    except ServiceError as exc:
        raise ShownAsPage(exc, None) from exc


def _answer(resp: Response) -> Response:
    # a link's page is for the people it was given to, not for search engines
    resp.headers["X-Robots-Tag"] = "noindex, nofollow"
    return resp


@router.get("/shared/{token}", response_class=HTMLResponse)
def shared_page(token: str, request: Request, session: SessionDep,
                settings: SettingsDep) -> Response:
    link = _open(request, session, settings, token)
    if link.kind == "job":
        return _job_page(request, session, settings, token, link, link.job_id, None)
    return _experiment_page(request, session, settings, token, link)


@router.get("/shared/{token}/jobs/{job_id}", response_class=HTMLResponse)
def shared_job_page(token: str, job_id: str, request: Request, session: SessionDep,
                    settings: SettingsDep) -> Response:
    """One job of an experiment's link (a job's link opens its job at the link itself)."""
    link = _open(request, session, settings, token)
    try:
        shares.shared_job(session, link, job_id)
    except ServiceError as exc:
        raise ShownAsPage(exc, None) from exc
    back = f"/app/shared/{token}" if link.kind == "experiment" else None
    return _job_page(request, session, settings, token, link, job_id, back)


def _job_page(request: Request, session, settings, token: str, link, job_id: str,
              back: str | None) -> Response:
    api = f"/shared/{token}"
    try:
        job: JobStored = shares.shared_job(session, link, job_id)
        scene = scenes.get_scene(session, job.scene_id)
    except ServiceError as exc:
        raise ShownAsPage(exc, None) from exc
    report, downloads = None, []
    if job.status == "succeeded":
        report = _report(settings, job)
        downloads = [{"label": label, "url": f"{api}/jobs/{job.id}/{n}",
                      "filename": jobs.download_name(job.id, n)}
                     for n, label in DOWNLOADS.items() if n in RESULT_FILES]
        downloads += [{"label": label, "url": f"{api}/jobs/{job.id}/{n}",
                       "filename": jobs.download_name(job.id, n)}
                      for n, label in TEXTURED_DOWNLOADS.items()
                      if _stored(settings, job, TEXTURED_RESULT_FILES[n])]
    progress = presenters.progress(job, clock=jobs.get_run_clock(session, job.id))
    config: dict[str, Any] = {
        "poll": None if progress["terminal"] else f"{api}/jobs/{job.id}",
        "views": ([{"key": "original", "url": f"{api}/scenes/{scene.id}/mesh.glb"},
                   {"key": "result", "url": f"{api}/jobs/{job.id}/result.glb"}]
                  if job.status == "succeeded" else []),
        "losses": [{"id": "loss-chart", "url": f"{api}/jobs/{job.id}/losses",
                    "title": "Loss per iteration: semantic, forbidden and regularisation terms",
                    "terms": ["semantic", "forbidden", "regularization"]}],
        "restyled": restyled_ids(job)}
    return _answer(page(
        request, "shared_job.html", None, title=f"Shared job {job.id[:8]}",
        job=presenters.job_row(job, {scene.id: scene}), raw=job, progress=progress,
        scene=presenters.scene_row(scene), report=presenters.report_rows(report),
        settings_rows=sorted((k, str(v)) for k, v in job.settings.items()),
        downloads=downloads, config=config, api=api, back=back,
        expires=link.expires_at.strftime("%Y-%m-%d %H:%M UTC")))


def _experiment_page(request: Request, session, settings, token: str, link) -> Response:
    api = f"/shared/{token}"
    try:
        exp = shares.shared_experiment(session, link, link.experiment_id)
        view = experiments.experiment_view(session, exp)
        found = tables(session, settings.storage, exp)
    except ServiceError as exc:
        raise ShownAsPage(exc, None) from exc
    summary = experiment_summary(view)
    shown = gallery(view)
    tiles = []
    for t in (shown["tiles"] if shown else []):
        url = (f"{api}/jobs/{t['job']}/result.glb" if t["job"] else
               f"{api}/scenes/{t['url'].split('/')[2]}/mesh.glb")
        tiles.append({**t, "url": url})
    config = {"poll": None if summary["terminal"] else f"{api}/experiments/{exp.id}",
              "views": [{"key": t["key"], "url": t["url"]} for t in tiles],
              "losses": [{"id": f"loss-{t['key']}", "url": f"{api}/jobs/{t['job']}/losses",
                          "title": f"Loss per iteration of {t['label']}", "height": 200}
                         for t in tiles if t["job"]]}
    return _answer(page(
        request, "shared_experiment.html", None, title=f"Shared experiment: {view['name']}",
        exp=summary, tiles=tiles, gallery=shown, config=config, token=token,
        table2=[table2_cells(r) for r in table2_shown_rows(found.rows)],
        table2_head=[label for _, label in TABLE2_SHOWN],
        expires=link.expires_at.strftime("%Y-%m-%d %H:%M UTC")))
