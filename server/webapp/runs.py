"""The runs view (``/app/runs``): jobs filtered by any setting they ran with (``name=value``
lines), scene, status and prompt text; two or more of them side by side: their settings with the
differing ones marked, CLIP scores, loss curves and results in 3D (the views move together).
The search and the diff are ``server.jobs.search``'s; the curves and meshes the JSON API's."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response

from server.core.deps import AccessDep, SessionDep
from server.core.errors import ServiceError
from server.core.models import JOB_STATUSES
from server.jobs import search
from server.jobs import service as jobs
from server.scenes import service as scenes
from server.webapp import presenters
from server.webapp.pages import page

router = APIRouter()

#: Jobs one comparison shows side by side.
MAX_COMPARED = 6
#: Jobs the list shows.
LISTED = 200


@router.get("/runs", response_class=HTMLResponse)
def runs_page(request: Request, access: AccessDep, session: SessionDep,
              scene: str = "", status: str = "", prompt: str = "", settings: str = "",
              compare: list[str] = Query(default=[])) -> Response:
    all_scenes, _ = scenes.list_scenes(session, 200, 0)
    by_id = {s.id: s for s in all_scenes}
    error, found = None, []
    try:
        wanted = search.parse_filters(settings.splitlines())
        found = search.find_jobs(session, scene_id=scene or None, status=status or None,
                                 prompt=prompt, settings=wanted, limit=LISTED)
    except ServiceError as exc:
        error = exc.detail
    rows = [{**presenters.job_row(j, by_id), "clip_score": _score(j.clip_score),
             "summary": _summary(j.settings), "checked": j.id in compare} for j in found]
    compared, note = _compared(session, compare)
    return page(request, "runs.html", access, status_code=422 if error else 200, title="Runs",
                rows=rows, error=error, note=note, scenes=[presenters.scene_row(s) for s in all_scenes],
                statuses=JOB_STATUSES, filters={"scene": scene, "status": status,
                                                "prompt": prompt, "settings": settings},
                compared=compared, max_compared=MAX_COMPARED,
                config={"views": [c["view"] for c in (compared or {}).get("jobs", []) if c["view"]],
                        "losses": [{"id": f"loss-{c['id']}", "url": f"/jobs/{c['id']}/losses",
                                    "title": f"Loss per iteration of job {c['short']}",
                                    "height": 200}
                                   for c in (compared or {}).get("jobs", [])]})


def _score(x: float | None) -> str:
    return "–" if x is None else f"{x:.4f}"


SUMMARY_KEYS = ("sampling", "mask", "regularization", "iterations", "seed")


def _summary(settings: dict[str, Any]) -> str:
    return ", ".join(f"{k}={settings[k]}" for k in SUMMARY_KEYS if k in settings)


def _compared(session, ids: list[str]) -> tuple[dict[str, Any] | None, str | None]:
    ids = list(dict.fromkeys(i for i in ids if i))
    if not ids:
        return None, None
    if len(ids) < 2:
        return None, "Tick two or more jobs to compare them."
    if len(ids) > MAX_COMPARED:
        return None, f"Compare at most {MAX_COMPARED} jobs at once."
    picked = []
    for job_id in ids:
        try:
            picked.append(jobs.get_job(session, job_id))
        except ServiceError as exc:
            return None, exc.detail
    shown = []
    for j in picked:
        shown.append({"id": j.id, "short": j.id[:8], "status": j.status,
                      "status_text": presenters.STATUS_TEXT.get(j.status, j.status),
                      "prompts": j.prompts, "scene_id": j.scene_id,
                      "clip_score": _score(j.clip_score),
                      "view": ({"key": j.id, "url": f"/jobs/{j.id}/result.glb"}
                               if j.status == "succeeded" else None)})
    return {"jobs": shown, "diff": search.settings_diff(picked),
            "one_scene": len({j.scene_id for j in picked}) == 1}, None
