"""Every path of the service's data directory, from one object.

Rows store paths relative to ``LASST_DATA_DIR`` so that servers and workers on different machines
can mount the shared storage at different places; ``Storage.resolve`` turns them back into
paths. Layout::

    <data_dir>/scenes/<scene id>/mesh.ply ...     uploaded files of a scene
    <data_dir>/results/<job id>/scene.obj ...     a job's outputs (RESULT_FILES)
    <data_dir>/results/.<job id>.tmp-*            a run still writing (or a killed one)
    <data_dir>/uploads/staging-*                  uploads being received
    <data_dir>/study_cache/<token>.glb.gz         viewer meshes of the study toolbox
    <data_dir>/api_token                          the generated bearer token
"""
from __future__ import annotations

import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from lasst.report import REPORT_FILE
from lasst.scene.export import RESULT_FORMATS

#: The stylised mesh a run writes.
RESULT_MESH = "scene.obj"
#: The stylised mesh's engine-ready copies, which the worker asks ``run_to_directory`` for
#: (``formats=``; written by ``lasst.scene.export.write_result_files``).
EXPORT_FORMATS = ("glb", "ply")
#: The service's one list of result files: the API's name -> the file a run writes.
#: It is not read from ``lasst.pipeline.OUTPUT_FILES`` because importing the pipeline loads torch,
#: which neither the API process nor a prefork worker's parent may do; a test checks that the two
#: name the same files (``OUTPUT_FILES`` plus the exports).
RESULT_FILES: dict[str, str] = {
    "result.obj": RESULT_MESH,
    **{f"result.{fmt}": RESULT_FORMATS[fmt] for fmt in EXPORT_FORMATS},
    "before.png": "before.png",
    "after.png": "after.png",
    "report.json": REPORT_FILE,
}
#: What each result file is served as.
RESULT_MEDIA_TYPES = {".obj": "text/plain; charset=utf-8", ".glb": "model/gltf-binary",
                      ".ply": "application/octet-stream", ".png": "image/png",
                      ".json": "application/json"}


def _under(name: str) -> property:
    return property(lambda self: self.data_dir / name, doc=f"<data_dir>/{name}")


def _remove_tree(path: Path, parent: Path) -> None:
    """Delete ``path`` (a directory right under ``parent``): renamed aside first so that a
    half-deleted directory is never seen under its real name."""
    if path.parent != parent or path.name in ("", ".", ".."):
        raise ValueError(f"refusing to delete {path}: not an entry of {parent}")
    if not path.exists():
        return
    doomed = parent / f".{path.name}.deleting-{uuid.uuid4().hex[:8]}"
    try:
        path.rename(doomed)
    except FileNotFoundError:
        return
    shutil.rmtree(doomed, ignore_errors=True)


@dataclass(frozen=True)
class Storage:
    data_dir: Path

    scenes_dir = _under("scenes")
    results_dir = _under("results")
    uploads_dir = _under("uploads")
    study_cache_dir = _under("study_cache")
    token_file = _under("api_token")

    def ensure_dirs(self) -> None:
        for d in (self.data_dir, self.scenes_dir, self.results_dir, self.uploads_dir):
            d.mkdir(parents=True, exist_ok=True)

    def resolve(self, stored: str) -> Path:
        """A path as a row stores it (relative to the data directory; absolute ones kept)."""
        p = Path(stored)
        return p if p.is_absolute() else self.data_dir / p

    # --- scenes ---------------------------------------------------------------------------------
    def scene_dir(self, scene_id: str) -> Path:
        return self.scenes_dir / scene_id

    def scene_file_ref(self, scene_id: str, name: str) -> str:
        """What a scene row stores for one of its files."""
        return str(Path("scenes") / scene_id / name)

    def delete_scene_files(self, scene_id: str) -> None:
        """Remove a scene's uploaded files (idempotent: nothing there is fine)."""
        _remove_tree(self.scene_dir(scene_id), self.scenes_dir)

    def new_staging_dir(self) -> Path:
        self.uploads_dir.mkdir(parents=True, exist_ok=True)
        d = self.uploads_dir / f"staging-{uuid.uuid4().hex}"
        d.mkdir()
        return d

    def remove_stale_staging(self, older_than_s: float = 3600.0) -> None:
        """Uploads a crashed server left half-written (live uploads are younger than this)."""
        now = time.time()
        for d in self.uploads_dir.glob("staging-*"):
            try:
                if now - d.stat().st_mtime > older_than_s:
                    shutil.rmtree(d, ignore_errors=True)
            except OSError:
                pass

    # --- job results ----------------------------------------------------------------------------
    def result_dir(self, job_id: str) -> Path:
        return self.results_dir / job_id

    def report_file(self, job_id: str) -> Path:
        return self.result_dir(job_id) / REPORT_FILE

    def result_ref(self, job_id: str) -> str:
        """What a job row stores as its ``result_dir``."""
        return f"results/{job_id}"

    def remove_partial_results(self, job_id: str) -> None:
        """What an earlier, killed attempt left: temporary directories of the run."""
        for stale in self.results_dir.glob(f".{job_id}.tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)

    def delete_job_files(self, job_id: str) -> None:
        """Remove a job's results and any temporary directory of a run (idempotent)."""
        self.remove_partial_results(job_id)
        _remove_tree(self.result_dir(job_id), self.results_dir)

    def result_file(self, result_dir: str | None, name: str = RESULT_MESH) -> Path | None:
        """One output file of a job (``name`` as the pipeline writes it), or None before a result."""
        if not result_dir:
            return None
        return self.resolve(result_dir) / name

    # --- study viewer cache ---------------------------------------------------------------------
    def viewer_mesh(self, token: str) -> Path:
        return self.study_cache_dir / f"{token}.glb.gz"

    def health_probe(self) -> Path:
        return self.data_dir / f".health-{uuid.uuid4().hex}"
