"""`lasst experiment submit`: send an experiment file to a running service.

Each scene the runs use is uploaded first (`POST /scenes`, multipart: mesh, labels,
predicted_labels, dataset, name); scenes are content-addressed, so a scene uploaded before
answers 200 with its id and nothing is stored twice. Then `POST /experiments` gets the request
body of `ExperimentSpec.from_dict` with those scene ids: a file submitted again is a new
experiment whose cells reuse every job that finished since. Standard library only (the core of
lasst does not depend on an HTTP client). The experiment is validated and expanded here first, so
a bad file fails before anything is uploaded.
"""

from __future__ import annotations

import hashlib
import json
import mimetypes
import shutil
import tempfile
import urllib.error
import urllib.request
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..prompts import check_prompt_tokens, estimated_counter
from .local import load_experiment, read_experiment_file, request_body, used_scene_names
from .spec import DEFAULT_MAX_JOBS, plan


class SubmitError(Exception):
    """The service refused or could not be reached; the message is one line."""


def _request(method: str, url: str, token: str | None, body, headers: dict[str, str],
             timeout: float) -> tuple[int, dict[str, Any]]:
    """(HTTP status, JSON answer)."""
    req = urllib.request.Request(url, data=body, method=method, headers=dict(headers))
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return resp.status, json.loads(resp.read().decode("utf-8") or "{}")
    except urllib.error.HTTPError as exc:
        detail = exc.read().decode("utf-8", "replace")
        try:
            detail = json.loads(detail).get("detail", detail)
        except (ValueError, AttributeError):
            pass
        raise SubmitError(f"{method} {url} answered {exc.code}: {detail}") from None
    except urllib.error.URLError as exc:
        raise SubmitError(f"cannot reach {url}: {exc.reason}") from None
    except TimeoutError:
        raise SubmitError(f"{method} {url} did not answer within {timeout:g} s") from None


def _multipart(fields: dict[str, str], files: dict[str, Path]):
    """A multipart/form-data body spooled to a temporary file: (file, content type, length)."""
    boundary = uuid.uuid4().hex
    body = tempfile.TemporaryFile()
    for name, value in fields.items():
        body.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n'
                   f"{value}\r\n".encode())
    for name, path in files.items():
        ctype = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
        body.write(f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; '
                   f'filename="{path.name}"\r\nContent-Type: {ctype}\r\n\r\n'.encode())
        with open(path, "rb") as fh:
            shutil.copyfileobj(fh, body)
        body.write(b"\r\n")
    body.write(f"--{boundary}--\r\n".encode())
    length = body.tell()
    body.seek(0)
    return body, f"multipart/form-data; boundary={boundary}", length


def upload_scene(url: str, token: str | None, name: str, dataset: str, mesh: Path,
                 labels: Path | None, predicted: Path | None,
                 timeout: float = 600) -> tuple[str, bool]:
    """POST /scenes; returns (the scene's id, whether it is new: 201, not 200 for an upload the
    service holds already)."""
    files = {"mesh": mesh}
    if labels is not None:
        files["labels"] = labels
    if predicted is not None:
        files["predicted_labels"] = predicted
    body, ctype, length = _multipart({"dataset": dataset, "name": name}, files)
    with body:
        code, answer = _request("POST", url.rstrip("/") + "/scenes", token, body,
                                {"Content-Type": ctype, "Content-Length": str(length)}, timeout)
    if "id" not in answer:
        raise SubmitError(f"POST /scenes answered without a scene id: {answer!r}")
    return str(answer["id"]), code == 201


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
    scenes: dict[str, tuple[str, bool]] = {}
    for name in used_scene_names(data):
        s = exp.scenes[name]
        scenes[name] = upload_scene(url, token, name, s.dataset, s.mesh, s.labels,
                                    s.predicted_labels, timeout)
        log(f"{'uploaded' if scenes[name][1] else 'the service has'} scene '{name}' as "
            f"{scenes[name][0]}")
    body = json.dumps(request_body(data, {n: sid for n, (sid, _) in scenes.items()})).encode()
    # One key per submit: this request sent again after a lost answer creates nothing twice,
    # while the file submitted again is a new experiment (reusing the jobs finished since).
    key = hashlib.sha256(body + uuid.uuid4().bytes).hexdigest()
    headers = {"Content-Type": "application/json", "Idempotency-Key": key}
    target = url.rstrip("/") + "/experiments"
    try:
        _, answer = _request("POST", target, token, body, headers, timeout)
    except SubmitError as exc:
        if " answered " in str(exc):        # the service refused: sending it again cannot help
            raise
        log(f"{exc}; sending the same request once more")
        _, answer = _request("POST", target, token, body, headers, timeout)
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
