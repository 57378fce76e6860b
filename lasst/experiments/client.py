"""`lasst experiment submit`: send an experiment file to a running service.

Through the command line's one service client (:class:`lasst.remote.ServiceClient`). Each scene
the runs use is uploaded first (`POST /scenes`, multipart: mesh, labels,
predicted_labels, dataset, name); scenes are content-addressed, so a scene uploaded before
answers 200 with its id and nothing is stored twice. Then `POST /experiments` gets the request
body of `ExperimentSpec.from_dict` with those scene ids: a file submitted again is a new
experiment whose cells reuse every job that finished since. The experiment is validated and expanded here first, so
a bad file fails before anything is uploaded.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..prompts import check_prompt_tokens, estimated_counter
from ..remote import ServiceClient, SubmitError
from .local import load_experiment, read_experiment_file, request_body, used_scene_names
from .spec import DEFAULT_MAX_JOBS, plan


@dataclass
class Submitted:
    """What `submit_experiment` did: the service's answer (``ExperimentPublic``), and per scene
    name its id and whether this submit uploaded it (False: the service had it already)."""

    experiment: dict[str, Any]
    scenes: dict[str, tuple[str, bool]] = field(default_factory=dict)


def submit_experiment(path: str | Path, url: str, token: str | None,
                      max_jobs: int = DEFAULT_MAX_JOBS, timeout: float = 600,
                      log=lambda msg: None) -> Submitted:
    """Validate locally, upload the scenes, create the experiment."""
    exp = load_experiment(path)
    the_plan = plan(exp.spec, max_jobs)  # the same checks the service makes, before any upload
    for job in the_plan.jobs:            # the service counts exactly; this bound needs no model
        check_prompt_tokens(job.prompts, job.settings, estimated_counter())
    data, _ = read_experiment_file(path)
    client = ServiceClient(url, token, timeout)
    client.check_access()
    scenes: dict[str, tuple[str, bool]] = {}
    for name in used_scene_names(data):
        s = exp.scenes[name]
        scenes[name] = client.upload_scene(name, s.dataset, s.mesh, s.labels, s.predicted_labels)
        log(f"{'uploaded' if scenes[name][1] else 'the service has'} scene '{name}' as "
            f"{scenes[name][0]}")
    body = json.dumps(request_body(data, {n: sid for n, (sid, _) in scenes.items()})).encode()
    # One key per submit: this request sent again after a lost answer creates nothing twice,
    # while the file submitted again is a new experiment (reusing the jobs finished since).
    key = hashlib.sha256(body + uuid.uuid4().bytes).hexdigest()
    headers = {"Content-Type": "application/json", "Idempotency-Key": key}
    try:
        _, answer = client.request("POST", "/experiments", body, headers)
    except SubmitError as exc:
        if " answered " in str(exc):        # the service refused: sending it again cannot help
            raise
        log(f"{exc}; sending the same request once more")
        _, answer = client.request("POST", "/experiments", body, headers)
    return Submitted(answer, scenes)


def summary(sub: Submitted, url: str) -> list[str]:
    """The lines `lasst experiment submit` prints: the experiment's page first."""
    e = sub.experiment
    base = url.rstrip("/")
    counts = e.get("counts") or {}
    running = ", ".join(f"{counts[s]} {s}" for s in ("queued", "running", "succeeded",
                                                     "failed", "cancelled") if counts.get(s))
    lines = [f"{base}/app/experiments/{e.get('id')}",
             f"experiment '{e.get('name')}' ({e.get('id')}): {e.get('jobs')} jobs, "
             f"{e.get('reused')} reused from earlier runs" + (f"; {running}" if running else "")]
    if e.get("skipped"):
        lines.append("not run (the scene lacks what the variant needs): " + ", ".join(
            f"{x.get('variant')} on run {x.get('run')}" for x in e["skipped"]))
    lines.append("scenes: " + ", ".join(
        f"{name} {sid} ({'uploaded' if new else 'already on the service'})"
        for name, (sid, new) in sub.scenes.items()))
    lines.append(f"status: {base}/experiments/{e.get('id')}  (--json prints the whole answer)")
    return lines
