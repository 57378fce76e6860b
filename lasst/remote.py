"""A client of a lasst job service, and `lasst submit`: one scan styled on a remote server.

``ServiceClient`` is the one HTTP client of the command line (`lasst submit`, `lasst experiment
submit`): standard library only, since the core of lasst does not depend on an HTTP client. Every
refusal of the service becomes a :class:`SubmitError` whose message is the service's own
one-sentence ``detail``.

`lasst submit SCENE --prompt CAT=TEXT --server URL -o OUT` checks the scene and prompts here as
`lasst stylize` does (before anything is sent), uploads the scene (the service answers 200 with
the scene it already holds when the same upload was stored before: nothing is stored twice),
queues one job with the options given, draws its progress (phase, category, iteration, loss, time
left) as a bar, and downloads the job's outputs into OUT, the files `lasst stylize` writes.
Ctrl-C cancels the job on the service.
"""
from __future__ import annotations

import json
import mimetypes
import shutil
import sys
import tempfile
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path
from typing import Any, BinaryIO, Callable

from .output_files import run_file_name

#: Settings a job request names as top-level fields; every other one goes in ``options``.
TOP_LEVEL_SETTINGS = ("sampling", "mask", "regularization", "iterations", "seed", "forbidden")


class SubmitError(Exception):
    """The service refused or could not be reached; the message is one line."""


def multipart_body(fields: dict[str, str], files: dict[str, Path]) -> tuple[BinaryIO, str, int]:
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


class ServiceClient:
    """Requests to the service at ``url`` with the bearer ``token``."""

    def __init__(self, url: str, token: str | None, timeout: float = 600) -> None:
        if not url.startswith(("http://", "https://")):
            raise SubmitError(f"the server's URL must start with http:// or https://; got {url!r}")
        self.url = url.rstrip("/")
        self.token = token
        self.timeout = timeout

    def _open(self, method: str, path: str, body=None, headers: dict[str, str] | None = None):
        req = urllib.request.Request(self.url + path, data=body, method=method,
                                     headers=dict(headers or {}))
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            return urllib.request.urlopen(req, timeout=self.timeout)
        except urllib.error.HTTPError as exc:
            detail = exc.read().decode("utf-8", "replace")
            try:
                detail = json.loads(detail).get("detail", detail)
            except (ValueError, AttributeError):
                pass
            if isinstance(detail, list):  # FastAPI's validation list: its messages
                detail = "; ".join(str(d.get("msg", d)) if isinstance(d, dict) else str(d)
                                   for d in detail)
            raise SubmitError(f"{method} {self.url + path} answered {exc.code}: {detail}") from None
        except urllib.error.URLError as exc:
            raise SubmitError(f"cannot reach {self.url + path}: {exc.reason}") from None
        except TimeoutError:
            raise SubmitError(f"{method} {self.url + path} did not answer within "
                              f"{self.timeout:g} s") from None

    def request(self, method: str, path: str, body=None,
                headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
        """(HTTP status, JSON answer) of ``method path``."""
        with self._open(method, path, body, headers) as resp:
            raw = resp.read().decode("utf-8")
            return resp.status, (json.loads(raw) if raw else {})

    def post_json(self, path: str, payload: Any,
                  headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
        return self.request("POST", path, json.dumps(payload).encode(),
                            {"Content-Type": "application/json", **(headers or {})})

    def download(self, path: str, dest: Path) -> None:
        """``GET path`` into ``dest``, written whole or not at all."""
        tmp = dest.with_name(f".{dest.name}.part")
        with self._open("GET", path) as resp, open(tmp, "wb") as fh:
            shutil.copyfileobj(resp, fh)
        tmp.replace(dest)

    def check_access(self) -> None:
        """A small authenticated request first: a wrong token or URL is answered in one line,
        not by a connection the service closes in the middle of an upload it refused."""
        self.request("GET", "/scenes?limit=1")

    def upload_scene(self, name: str, dataset: str, mesh: Path, labels: Path | None,
                     predicted: Path | None) -> tuple[str, bool]:
        """POST /scenes; (the scene's id, whether it is new: 201, not 200 for an upload the
        service holds already)."""
        files = {"mesh": mesh}
        if labels is not None:
            files["labels"] = labels
        if predicted is not None:
            files["predicted_labels"] = predicted
        body, ctype, length = multipart_body({"dataset": dataset, "name": name}, files)
        with body:
            code, answer = self.request("POST", "/scenes", body,
                                        {"Content-Type": ctype, "Content-Length": str(length)})
        if "id" not in answer:
            raise SubmitError(f"POST /scenes answered without a scene id: {answer!r}")
        return str(answer["id"]), code == 201


def job_request(scene_id: str, prompts: dict[str, str], overrides: dict[str, Any]) -> dict[str, Any]:
    """The body of ``POST /jobs``: the settings given on the command line, top-level where the
    API names them, the others in ``options``."""
    body: dict[str, Any] = {"scene_id": scene_id, "prompts": prompts}
    options = {}
    for key, value in overrides.items():
        value = list(value) if isinstance(value, tuple) else value
        if key in TOP_LEVEL_SETTINGS:
            body[key] = value
        else:
            options[key] = value
    if options:
        body["options"] = options
    return body


class JobProgressBar:
    """A tqdm bar over every iteration of a job (categories one after another), its caption the
    job's phase and category, its postfix the loss; tqdm's own rate gives the time left."""

    def __init__(self, quiet: bool, stream=None) -> None:
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.bar = None
        self.phase = None

    def update(self, job: dict[str, Any]) -> None:
        if self.quiet:
            return
        p = job.get("progress") or {}
        count, total_it = p.get("category_count"), p.get("iterations")
        phase = job.get("phase") or job.get("status")
        if self.bar is None and count and total_it:
            from tqdm import tqdm

            self.bar = tqdm(total=count * total_it, file=self.stream, unit="it",
                            dynamic_ncols=True, mininterval=0.2)
        if self.bar is None:
            if phase != self.phase:
                print(f"job {job['id']}: {phase}", file=self.stream, flush=True)
            self.phase = phase
            return
        done = ((p.get("category_index") or 1) - 1) * total_it + (p.get("iteration") or 0)
        if job.get("status") == "succeeded":
            done = self.bar.total
        self.bar.set_description_str(
            f"[{p.get('category_index') or 1}/{count}] {p.get('category_name') or ''} {phase}".strip())
        if p.get("loss") is not None:
            self.bar.set_postfix_str(f"loss {p['loss']:.4f}")
        self.bar.update(max(0, done - self.bar.n))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def follow_job(client: ServiceClient, job_id: str, on_update: Callable[[dict], None],
               poll_s: float = 0.5) -> dict[str, Any]:
    """Poll ``GET /jobs/{id}`` until the job is finished (its ``finished_at`` is set, whatever
    the outcome); every answer goes to ``on_update``."""
    while True:
        _, job = client.request("GET", f"/jobs/{job_id}")
        on_update(job)
        if job.get("finished_at"):
            return job
        time.sleep(poll_s)


def submit_job(client: ServiceClient, scene: dict[str, Any], prompts: dict[str, str],
               overrides: dict[str, Any], out: Path, quiet: bool = False,
               log: Callable[[str], None] = lambda msg: None) -> dict[str, Any]:
    """Upload ``scene`` (keys of :meth:`ServiceClient.upload_scene`), run one job, download its
    outputs into ``out``; returns the finished job. Ctrl-C cancels the job and re-raises."""
    client.check_access()
    scene_id, new = client.upload_scene(**scene)
    log(f"{'uploaded the scene as' if new else 'the service has this scene already:'} {scene_id}")
    _, job = client.post_json("/jobs", job_request(scene_id, prompts, overrides),
                              {"Idempotency-Key": uuid.uuid4().hex})
    log(f"queued job {job['id']}: {client.url}/app/jobs/{job['id']}")
    bar = JobProgressBar(quiet)
    try:
        job = follow_job(client, job["id"], bar.update)
    except KeyboardInterrupt:
        bar.close()
        client.request("POST", f"/jobs/{job['id']}/cancel")
        log(f"cancelled job {job['id']}")
        raise
    finally:
        bar.close()
    if job["status"] != "succeeded":
        why = job.get("error") or job["status"]
        raise SubmitError(f"job {job['id']} {job['status']}: {why}")
    out.mkdir(parents=True, exist_ok=True)
    for name, path in sorted((job.get("results") or {}).items()):
        client.download(path, out / run_file_name(name))
    return job
