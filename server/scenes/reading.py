"""An upload's files are read by lasst in a child process, never in the API's heap.

A scene file can decode to far more than it weighs; the budgets (``lasst.scene.budgets``) refuse
what headers and line counts reveal, and what they cannot foresee runs out of room in a child
process, not in the API: :func:`read_upload` forks one (from a fork server that has lasst
imported, so a fork costs milliseconds) with an address-space limit (``RLIMIT_AS``,
``LASST_UPLOAD_MEMORY_MB``) and a CPU-time limit, and waits at most ``LASST_UPLOAD_READ_S``.
The child reads the files, predicts the labels for ``labels=auto`` (writing the label file
into the staging directory) and sends back only what the scene's row needs
(:class:`UploadSummary`): the API never holds the decoded arrays. A zip upload is unpacked the
same way (:func:`unpack_upload`, ``server.scenes.bundles``): its directory and members never
pass through the API's heap either. :func:`read_in_child` runs any such reading (a result made
elsewhere is read through it too).
"""
from __future__ import annotations

import multiprocessing
import resource
import signal
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from server.core.errors import Invalid, TooLarge

#: Seconds of CPU the child may use beyond the wall-clock limit's (it is killed at that anyway).
_CPU_GRACE_S = 5


@dataclass
class UploadSummary:
    """What a scene's row needs from its decoded files."""

    n_vertices: int
    n_faces: int
    has_colors: bool
    counts: dict[int, int]
    warnings: list[str]
    predicted_counts: dict[int, int] | None = None
    provenance: dict[str, Any] | None = None


@dataclass(frozen=True)
class UploadFiles:
    mesh: Path
    labels: Path | None
    predicted: Path | None
    auto_labels: bool
    mesh_name: str
    labels_file: Path | None = None  # where labels=auto writes its label file


_context_lock = threading.Lock()
_context: multiprocessing.context.BaseContext | None = None


def _fork_server():
    """The fork server's context, with what a read imports already imported there."""
    global _context
    with _context_lock:
        if _context is None:
            ctx = multiprocessing.get_context("forkserver")
            ctx.set_forkserver_preload(["numpy", "plyfile", "trimesh", "lasst.scene", "lasst.labeling",
                                       "server.core.scene_files", "server.core.settings",
                                       "server.scenes.bundles", "server.scenes.reading"])
            _context = ctx
        return _context


def _nothing() -> None:
    pass


def warm_in_background() -> None:
    """Start the fork server now (it imports lasst once), so the first upload waits for none."""
    def start() -> None:
        child = _fork_server().Process(target=_nothing, daemon=True)
        child.start()
        child.join()

    threading.Thread(target=start, name="lasst-upload-reader", daemon=True).start()


def summarise(files: UploadFiles) -> UploadSummary:
    """Read the files with lasst (as ``lasst stylize`` does) and summarise them; lasst's
    ``SceneError``/``ValueError`` on a bad file. Runs in the child."""
    import dataclasses

    import numpy as np

    from server.core.scene_files import load_scene_files

    scene, predicted_labels = load_scene_files(files.mesh, files.labels, files.predicted)
    provenance = None
    if files.auto_labels:
        from lasst.labeling import read_sidecar, write_label_file

        try:
            result = predict_labels(scene, files.mesh_name)
        except ValueError as exc:
            raise _LabellingFailed(str(exc)) from None
        write_label_file(files.labels_file, result)
        provenance = read_sidecar(files.labels_file)
        scene = dataclasses.replace(scene, labels=result.labels)
    predicted_counts = None
    if predicted_labels is not None:
        ids, n = np.unique(predicted_labels, return_counts=True)
        predicted_counts = {int(i): int(c) for i, c in zip(ids, n)}
    return UploadSummary(n_vertices=int(scene.n_vertices), n_faces=int(scene.n_faces),
                         has_colors=bool(scene.has_colors),
                         counts={int(k): int(v) for k, v in scene.categories().items()},
                         warnings=list(scene.warnings), predicted_counts=predicted_counts,
                         provenance=provenance)


def predict_labels(scene, mesh_name: str):
    """Floor, walls and ceiling of an unlabelled room, by ``lasst.labeling`` (geometry only).

    Returns the ``LabelResult``; its provenance names the uploaded file, not the staging path.
    Runs during the upload (in the child): about 0.4 CPU seconds for a 6k-vertex room, 1.3 for
    the 67k-vertex ScanNet scan and 2.3 for 250k vertices.
    """
    from lasst.labeling import label_scene

    result = label_scene(scene)
    result.provenance["scene"]["source"] = mesh_name
    return result


class _LabellingFailed(Exception):
    """labels=auto found no floor, walls or ceiling (its sentence)."""


def _child(conn, target: Callable[[Any], Any], arg: Any, memory_bytes: int, cpu_s: int) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu_s, cpu_s + 1))
    from lasst.scene import SceneError

    from server.scenes.bundles import BundleRefused

    try:
        answer: tuple[str, Any] = ("ok", target(arg))
    except _LabellingFailed as exc:
        answer = ("labelling", str(exc))
    except BundleRefused as exc:
        answer = ("limit" if exc.too_large else "invalid", str(exc))
    except (SceneError, ValueError, Invalid) as exc:
        answer = ("invalid", str(exc))
    except MemoryError:
        answer = ("memory", None)
    except BaseException as exc:  # noqa: BLE001 - the parent raises it as its own error
        answer = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send(answer)
    except MemoryError:
        conn.send(("memory", None))
    conn.close()


def read_upload(files: UploadFiles, memory_mb: float, seconds: float,
                shown: Callable[[str], str] = str) -> UploadSummary:
    """``summarise(files)`` in a child process limited to ``memory_mb`` of address space and
    ``seconds``. Raises ``Invalid`` (a bad file: lasst's sentence through ``shown``, which names
    the client's files; labels=auto's prefixed ``labels=auto could not label the room:``) or
    ``TooLarge`` (a limit, named with its figure)."""
    return read_in_child(summarise, files, memory_mb, seconds, shown, "reading the scene")


def unpack_upload(job, memory_mb: float, seconds: float):
    """``bundles.unpack_zip(job)`` in a child process under the same limits as a read: the
    zip's directory and members never pass through the API's heap. ``Invalid`` for a bad zip,
    ``TooLarge`` for one beyond a limit (both one sentence)."""
    from server.scenes.bundles import unpack_zip

    return read_in_child(unpack_zip, job, memory_mb, seconds, str, f"unpacking {job.shown}")


def read_in_child(target: Callable[[Any], Any], arg: Any, memory_mb: float, seconds: float,
                  shown: Callable[[str], str] = str, doing: str = "reading the upload") -> Any:
    """``target(arg)`` in a child process limited to ``memory_mb`` of address space and
    ``seconds``; ``target`` is a module-level function (pickled by name) whose answer is small.
    ``Invalid`` for a bad file (its sentence through ``shown``, which names the client's files),
    ``TooLarge`` for a limit, named with its figure and what was being done (``doing``)."""
    ctx = _fork_server()
    receiving, sending = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(sending, target, arg, int(memory_mb * 2**20),
                                             int(seconds) + _CPU_GRACE_S), daemon=True)
    child.start()
    sending.close()
    try:
        answer = receiving.recv() if receiving.poll(seconds) else None
    except EOFError:
        answer = ("died", None)
    finally:
        receiving.close()
        if child.is_alive() and answer is None:
            child.kill()
        child.join(10)
        if child.is_alive():
            child.kill()
            child.join()
    if answer is None or (answer[0] == "died" and child.exitcode == -signal.SIGXCPU):
        raise TooLarge(f"{doing} took longer than {seconds:g} s "
                       "(LASST_UPLOAD_READ_S); nothing was stored")
    kind, value = answer
    if kind == "ok":
        return value
    if kind == "invalid":
        raise Invalid(shown(value))
    if kind == "limit":
        raise TooLarge(shown(value))
    if kind == "labelling":
        raise Invalid("labels=auto could not label the room: " + shown(value))
    if kind == "died" and (child.exitcode or 0) > 0:
        raise RuntimeError(f"the process {doing} exited with code {child.exitcode}")
    if kind in ("memory", "died"):
        raise TooLarge(f"{doing} needed more than {memory_mb:g} MiB of memory "
                       "(LASST_UPLOAD_MEMORY_MB); nothing was stored")
    raise RuntimeError(f"{doing} failed: {value}")
