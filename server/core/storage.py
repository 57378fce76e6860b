"""Where the service's files live, behind one object: the local data directory or an object store.

Rows store *keys*: relative POSIX paths such as ``scenes/<id>/mesh.ply`` or ``results/<id>``.
The rooms only name keys and call the verbs below, so they do not know which backend holds the
files. Two backends:

* :class:`LocalStorage` (the default): the keys are paths under ``LASST_DATA_DIR``. Servers and
  workers on several machines may share it over NFS and mount it where they like.
* ``S3Storage`` (``LASST_STORAGE_URL=s3://bucket/prefix``, in ``server.core.storage_s3``): the keys
  are objects under ``prefix/`` of an S3-compatible store; no directory is shared between hosts.

Layout of the keys (the same directories on disk for the local backend)::

    scenes/<scene id>/mesh.ply ...      uploaded files of a scene
    results/<job id>/scene.obj ...      a job's outputs (RESULT_FILES), report.json written last
    study_cache/<token>.glb.gz          viewer meshes of the study toolbox

What stays on the local disk of each host, whatever the backend (``LASST_DATA_DIR``)::

    <data_dir>/api_token                the generated bearer token
    <data_dir>/uploads/staging-*        uploads being received (validated before they are stored)
    <data_dir>/results/.<job id>.tmp-*  a local run still writing (or a killed one)
    <data_dir>/tmp/                     object-store backend: local copies and outputs being sent

The verbs: ``open`` (a binary stream to read), ``write`` (bytes, a stream or a local file, made
visible at once when complete), ``exists``, ``size``, ``delete`` (a key and everything under it),
``local_copy`` (a file as a local path, for readers that need one), ``put_dir`` (a local
directory becomes a prefix, one named file last), ``output_dir`` (a local directory to fill that
becomes a prefix) and ``response`` (an HTTP response streaming a file). Which backend a process
uses is ``server.core.storage_open.open_storage``'s choice (the S3 backend imports this module,
never the other way round).
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import time
import uuid
from pathlib import Path, PurePosixPath
from typing import IO, TYPE_CHECKING, BinaryIO, Iterator, Mapping

from lasst.report import REPORT_FILE
from lasst.output_files import MESH_FILE, MESH_FORMATS, OUTPUT_FILES, TEXTURED_FILES, service_name

if TYPE_CHECKING:  # pragma: no cover
    from starlette.responses import Response

#: The stylised mesh a run writes.
RESULT_MESH = MESH_FILE
#: The stylised mesh's engine-ready copies, which the worker asks ``run_to_directory`` for
#: (``formats=``; written by ``lasst.scene.export.write_result_files``).
EXPORT_FORMATS = ("glb", "ply")
#: The API's name of each result file -> the file a run writes (``lasst.output_files``): the
#: mesh is ``result.<format>``, every other file keeps its name.
RESULT_FILES: dict[str, str] = {
    service_name(f): f for f in (MESH_FILE, *(MESH_FORMATS[fmt] for fmt in EXPORT_FORMATS),
                                 *(name for name in OUTPUT_FILES if name != MESH_FILE))}
#: Result files only a textured scan's run writes (``lasst.output_files.TEXTURED_FILES``): the
#: styled texture on the scan's own UVs, as GLB and as OBJ + MTL + PNG (whose files name each
#: other, so they download under the names they were written with).
TEXTURED_RESULT_FILES: dict[str, str] = {f"texture.{kind}": name
                                         for kind, name in TEXTURED_FILES.items()}
#: What each result file is served as.
RESULT_MEDIA_TYPES = {".obj": "text/plain; charset=utf-8", ".glb": "model/gltf-binary",
                      ".ply": "application/octet-stream", ".png": "image/png",
                      ".json": "application/json", ".mtl": "text/plain; charset=utf-8"}

CHUNK = 1024 * 1024

Source = bytes | BinaryIO | IO[bytes] | Path


def check_key(key: str) -> str:
    """A key is a relative POSIX path without ``..``; ValueError otherwise."""
    if not isinstance(key, str) or not key or key.startswith("/") or "\\" in key:
        raise ValueError(f"a storage key must be a relative path like 'scenes/<id>/mesh.ply', got {key!r}")
    parts = PurePosixPath(key).parts
    if any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"a storage key must not contain '.' or '..' parts, got {key!r}")
    return str(PurePosixPath(*parts))


_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def check_id(ident: str, what: str = "an id") -> str:
    """A job's or scene's id as it may name files: letters, digits, ``-``, ``_`` (never a path,
    never a pattern); ValueError otherwise, before any file operation."""
    if not isinstance(ident, str) or not _ID.fullmatch(ident):
        raise ValueError(f"{what} must be an id of letters, digits, '-' and '_', got {ident!r:.80}")
    return ident


class Storage:
    """The names of the keys and the local directories every backend has; the verbs are abstract."""

    #: ``file`` or ``s3``: for messages and /healthz, never for branching in the rooms.
    kind = "abstract"

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = Path(data_dir)
        # What stays local whatever the backend: the API token, uploads and scratch files.
        self.token_file = self.data_dir / "api_token"
        self.uploads_dir = self.data_dir / "uploads"
        self.scratch_dir = self.data_dir / "tmp"

    def ensure_dirs(self) -> None:
        for d in (self.data_dir, self.uploads_dir):
            d.mkdir(parents=True, exist_ok=True)

    def new_staging_dir(self) -> Path:
        self.uploads_dir.mkdir(parents=True, exist_ok=True)
        d = self.uploads_dir / f"staging-{uuid.uuid4().hex}"
        d.mkdir()
        return d

    def remove_stale_staging(self, older_than_s: float = 3600.0) -> None:
        """Uploads (and local copies) a crashed process left behind; live ones are younger."""
        now = time.time()
        stale = [*self.uploads_dir.glob("staging-*")]
        if self.scratch_dir.is_dir():
            stale.extend(self.scratch_dir.iterdir())
        for d in stale:
            try:
                if now - d.stat().st_mtime > older_than_s:
                    shutil.rmtree(d, ignore_errors=True) if d.is_dir() else d.unlink()
            except OSError:
                pass

    @contextlib.contextmanager
    def _scratch(self) -> Iterator[Path]:
        self.scratch_dir.mkdir(parents=True, exist_ok=True)
        d = Path(tempfile.mkdtemp(prefix=f"{os.getpid()}-", dir=self.scratch_dir))
        try:
            yield d
        finally:
            shutil.rmtree(d, ignore_errors=True)

    # --- keys -----------------------------------------------------------------------------------
    @staticmethod
    def scene_prefix(scene_id: str) -> str:
        return f"scenes/{check_id(scene_id, 'a scene id')}"

    @staticmethod
    def scene_file_ref(scene_id: str, name: str) -> str:
        """What a scene row stores for one of its files."""
        return f"scenes/{check_id(scene_id, 'a scene id')}/{name}"

    @staticmethod
    def result_ref(job_id: str) -> str:
        """What a job row stores as its ``result_dir``."""
        return f"results/{check_id(job_id, 'a job id')}"

    @staticmethod
    def result_key(result_dir: str | None, name: str = RESULT_MESH) -> str | None:
        """One output file of a job (``name`` as the pipeline writes it), or None before a result."""
        if not result_dir:
            return None
        return f"{result_dir.rstrip('/')}/{name}"

    @staticmethod
    def method_result_prefix(result_id: str) -> str:
        """Where a result made by other code keeps its files (``method_results`` rows)."""
        return f"method_results/{check_id(result_id, 'a result id')}"

    def report_key(self, job_id: str) -> str:
        return f"{self.result_ref(job_id)}/{REPORT_FILE}"

    @staticmethod
    def viewer_mesh_key(token: str) -> str:
        return f"study_cache/{token}.glb.gz"

    def remove_partial_results(self, job_id: str) -> None:
        """What an earlier, killed attempt of a local run left: its temporary directories."""

    def delete_job_files(self, job_id: str) -> None:
        """A job's results and what a run of it on this host left half-written (idempotent)."""
        check_id(job_id, "a job id")
        self.remove_partial_results(job_id)
        self.delete(self.result_ref(job_id))

    def describe(self) -> str:
        """Where the files are, for a person (an absolute path or the store's URL)."""
        raise NotImplementedError

    # --- the verbs ------------------------------------------------------------------------------
    def open(self, key: str) -> BinaryIO:
        """A binary stream of the file (use it in ``with``); FileNotFoundError when absent."""
        raise NotImplementedError

    def write(self, key: str, source: Source) -> None:
        """Store bytes, a readable binary stream (read in chunks) or a local file under ``key``;
        readers see either the previous content or the complete new one."""
        raise NotImplementedError

    def exists(self, key: str) -> bool:
        raise NotImplementedError

    def size(self, key: str) -> int:
        """The file's size in bytes; FileNotFoundError when absent."""
        raise NotImplementedError

    def delete(self, key: str) -> None:
        """Remove the file ``key`` and everything under ``key/``; nothing to remove is fine."""
        raise NotImplementedError

    def local_copy(self, key: str) -> contextlib.AbstractContextManager[Path]:
        """``with storage.local_copy(key) as path``: the file as a local path of the same name,
        for readers that need a path (lasst's loaders). Do not modify it; it may be the original.
        FileNotFoundError when absent."""
        raise NotImplementedError

    def put_dir(self, prefix: str, local_dir: Path, last: str | None = None) -> None:
        """Move the files of ``local_dir`` under ``prefix`` (replacing what was there), the file
        named ``last`` last so that its presence means the rest is complete. ``local_dir`` is
        gone afterwards."""
        raise NotImplementedError

    def output_dir(self, prefix: str, last: str | None = None) -> contextlib.AbstractContextManager[Path]:
        """``with storage.output_dir(prefix) as out``: ``out`` is a local directory path that
        does not exist yet; what the block creates there is stored under ``prefix`` when the
        block ends without an exception (``last`` stored last), and nothing otherwise. The
        block itself must make ``out`` appear atomically (``lasst.pipeline.run_to_directory``
        does)."""
        raise NotImplementedError

    def response(self, key: str, media_type: str, filename: str | None = None,
                 headers: Mapping[str, str] | None = None) -> "Response":
        """An HTTP response that streams the file; FileNotFoundError when absent."""
        raise NotImplementedError

    def health_check(self) -> None:
        """Write and delete a small object; raises when the storage cannot be written."""
        key = f".health-{uuid.uuid4().hex}"
        self.write(key, b"ok")
        self.delete(key)


def _copy_stream(source: Source, fh: IO[bytes]) -> None:
    if isinstance(source, (bytes, bytearray, memoryview)):
        fh.write(source)
    elif isinstance(source, Path):
        with open(source, "rb") as src:
            shutil.copyfileobj(src, fh, CHUNK)
    else:
        shutil.copyfileobj(source, fh, CHUNK)


class LocalStorage(Storage):
    """The keys are paths under the data directory (the on-disk layout of the module docstring)."""

    kind = "file"

    def __init__(self, data_dir: Path) -> None:
        super().__init__(data_dir)
        self.scenes_dir = self.data_dir / "scenes"
        self.results_dir = self.data_dir / "results"

    def ensure_dirs(self) -> None:
        super().ensure_dirs()
        for d in (self.scenes_dir, self.results_dir):
            d.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file of a key. Rows written by old versions may hold absolute paths: kept."""
        if isinstance(key, str) and os.path.isabs(key):
            return Path(key)
        return self.data_dir / check_key(key)

    def describe(self) -> str:
        return str(self.data_dir)

    def remove_partial_results(self, job_id: str) -> None:
        # Compared by name, never globbed: an id is not a pattern.
        prefix = f".{check_id(job_id, 'a job id')}.tmp-"
        if not self.results_dir.is_dir():
            return
        for stale in self.results_dir.iterdir():
            if stale.name.startswith(prefix):
                shutil.rmtree(stale, ignore_errors=True)

    def open(self, key: str) -> BinaryIO:
        path = self.path(key)
        if path.is_dir():
            raise FileNotFoundError(f"{key} is a directory")
        return open(path, "rb")

    def write(self, key: str, source: Source) -> None:
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as fh:
                _copy_stream(source, fh)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def exists(self, key: str) -> bool:
        return self.path(key).is_file()

    def size(self, key: str) -> int:
        path = self.path(key)
        if not path.is_file():
            raise FileNotFoundError(key)
        return path.stat().st_size

    def delete(self, key: str) -> None:
        path = self.path(key)
        if path.is_dir():
            # Renamed aside first, so that a half-deleted directory (a scene, a result) is never
            # seen under its real name.
            doomed = path.parent / f".{path.name}.deleting-{uuid.uuid4().hex[:8]}"
            try:
                path.rename(doomed)
            except FileNotFoundError:
                return
            shutil.rmtree(doomed, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)

    @contextlib.contextmanager
    def local_copy(self, key: str) -> Iterator[Path]:
        path = self.path(key)
        if not path.is_file():
            raise FileNotFoundError(f"{key} is not in storage")
        yield path

    def put_dir(self, prefix: str, local_dir: Path, last: str | None = None) -> None:
        target = self.path(prefix)
        target.parent.mkdir(parents=True, exist_ok=True)
        if target.exists():
            shutil.rmtree(target)
        try:
            os.replace(local_dir, target)  # one rename when both are in the data directory
        except OSError:
            shutil.copytree(local_dir, target)
            shutil.rmtree(local_dir, ignore_errors=True)

    @contextlib.contextmanager
    def output_dir(self, prefix: str, last: str | None = None) -> Iterator[Path]:
        # The final place itself: the writer renames its complete temporary directory into it.
        target = self.path(prefix)
        target.parent.mkdir(parents=True, exist_ok=True)
        yield target

    def response(self, key: str, media_type: str, filename: str | None = None,
                 headers: Mapping[str, str] | None = None) -> "Response":
        from starlette.responses import FileResponse

        path = self.path(key)
        if not path.is_file():
            raise FileNotFoundError(f"{key} is not in storage")
        return FileResponse(path, media_type=media_type, filename=filename, headers=dict(headers or {}))
