"""`lasst experiment submit`: send an experiment file to a running service.

Each scene the runs use is uploaded first (`POST /scenes`, multipart: mesh, labels,
predicted_labels, dataset, name); then `POST /experiments` gets the request body of
`ExperimentSpec.from_dict` with the new scene ids. Standard library only (the core of lasst does
not depend on an HTTP client). The experiment is validated and expanded here first, so a bad file
fails before anything is uploaded.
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
from pathlib import Path
from typing import Any

from ..prompts import check_prompt_tokens, estimated_counter
from .local import load_experiment, read_experiment_file, request_body, used_scene_names
from .spec import DEFAULT_MAX_JOBS, plan


class SubmitError(Exception):
    """The service refused or could not be reached; the message is one line."""


def _request(method: str, url: str, token: str | None, body, headers: dict[str, str],
             timeout: float) -> dict[str, Any]:
    req = urllib.request.Request(url, data=body, method=method, headers=dict(headers))
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return json.loads(resp.read().decode("utf-8") or "{}")
    except urllib.error.HTTPError as exc:
        detail = exc.read().decode("utf-8", "replace")
        try:
            detail = json.loads(detail).get("detail", detail)
        except (ValueError, AttributeError):
            pass
        raise SubmitError(f"{method} {url} answered {exc.code}: {detail}") from None
    except urllib.error.URLError as exc:
        raise SubmitError(f"cannot reach {url}: {exc.reason}") from None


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
                 labels: Path | None, predicted: Path | None, timeout: float = 600) -> str:
    """POST /scenes; returns the new scene's id."""
    files = {"mesh": mesh}
    if labels is not None:
        files["labels"] = labels
    if predicted is not None:
        files["predicted_labels"] = predicted
    body, ctype, length = _multipart({"dataset": dataset, "name": name}, files)
    with body:
        answer = _request("POST", url.rstrip("/") + "/scenes", token, body,
                          {"Content-Type": ctype, "Content-Length": str(length)}, timeout)
    if "id" not in answer:
        raise SubmitError(f"POST /scenes answered without a scene id: {answer!r}")
    return str(answer["id"])


def submit_experiment(path: str | Path, url: str, token: str | None,
                      max_jobs: int = DEFAULT_MAX_JOBS, timeout: float = 600,
                      log=lambda msg: None) -> dict[str, Any]:
    """Validate locally, upload the scenes, create the experiment; returns the service's answer."""
    exp = load_experiment(path)
    the_plan = plan(exp.spec, max_jobs)  # the same checks the service makes, before any upload
    for job in the_plan.jobs:            # the service counts exactly; this bound needs no model
        check_prompt_tokens(job.prompts, job.settings, estimated_counter())
    data, _ = read_experiment_file(path)
    ids = {}
    for name in used_scene_names(data):
        s = exp.scenes[name]
        ids[name] = upload_scene(url, token, name, s.dataset, s.mesh, s.labels,
                                 s.predicted_labels, timeout)
        log(f"uploaded scene '{name}' as {ids[name]}")
    body = json.dumps(request_body(data, ids)).encode("utf-8")
    # The same request retried (e.g. after a timeout) must not create a second experiment.
    key = hashlib.sha256(body).hexdigest()
    return _request("POST", url.rstrip("/") + "/experiments", token, body,
                    {"Content-Type": "application/json", "Idempotency-Key": key}, timeout)
