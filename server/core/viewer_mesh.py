"""Meshes for the browsers' 3D viewers: a stored scene as GLB, built once and cached gzipped.

The scenes domain (``GET /scenes/{id}/mesh.glb``) and the study's assets build the file the same
way, with lasst's one GLB writer (:func:`lasst.scene.export.scene_glb_bytes`): the scene's
geometry in its file's frame, stood upright by the node, with its own colours or a result's.
Every mesh of one room then has the same geometry, bounds and length, whatever its colours.
"""
from __future__ import annotations

import gzip
import io
import logging
import tempfile
from typing import BinaryIO, Callable

import numpy as np

from server.core.errors import Gone, Invalid
from server.core.scene_files import load_scene_for_job
from server.core.schemas import SceneStored
from server.core.storage import Storage

log = logging.getLogger("lasst.server")

GLB_MEDIA_TYPE = "model/gltf-binary"


def scene_glb(storage: Storage, scene_row: SceneStored, colors: np.ndarray | None = None,
              labels: bool = True) -> bytes:
    """The scene's GLB with its own colours or ``colors`` (sRGB, one row per vertex of the
    scene) and, with ``labels``, its ground-truth labels as the ``_LABEL`` attribute.

    ``Gone`` when the scene's files are missing from storage; ``Invalid`` (a sentence) when
    its mesh cannot be read or ``colors`` does not fit it.
    """
    from lasst.scene import SceneError
    from lasst.scene.export import scene_glb_bytes

    try:
        scene = load_scene_for_job(storage, scene_row, "gt")
    except (SceneError, ValueError) as exc:
        raise Invalid(f"the mesh of scene {scene_row.id!r} cannot be read: {exc}") from None
    if colors is not None and len(colors) != scene.n_vertices:
        raise Invalid(f"the result has {len(colors)} vertex colours but scene {scene_row.id!r} "
                      f"has {scene.n_vertices} vertices")
    return scene_glb_bytes(scene, colors, labels=labels)


def result_colors(storage: Storage, obj_key: str) -> np.ndarray:
    """The vertex colours (sRGB) of a result's ``scene.obj``, in its scene's vertex order."""
    from lasst.scene import SceneError, read_obj_colors

    try:
        with storage.local_copy(obj_key) as path:
            return read_obj_colors(path)
    except FileNotFoundError:
        raise Gone("the result mesh is missing from storage") from None
    except SceneError as exc:
        raise Invalid(f"the result mesh cannot be read: {exc}") from None


def cached_gz(storage: Storage, key: str, build: Callable[[], bytes]) -> str | bytes:
    """``key``, holding gzip(``build()``), written on first use (in one storage write, so a
    concurrent reader sees no file or the whole one) and reused afterwards; or, when storage
    cannot keep it (a full or failing disk), the gzipped bytes themselves: the answer is still
    sent, and built again next time."""
    if storage.exists(key):
        return key
    payload = gzip.compress(build(), compresslevel=6, mtime=0)
    try:
        with tempfile.TemporaryFile() as fh:
            fh.write(payload)
            fh.seek(0)
            storage.write(key, fh)
    except OSError as exc:
        log.warning("could not keep %s (%s); answered without caching it", key, exc)
        return payload
    return key


def open_gz(storage: Storage, gz: str | bytes) -> BinaryIO:
    """What ``cached_gz`` returned, opened for reading (the stored file, or the bytes)."""
    return io.BytesIO(gz) if isinstance(gz, bytes) else storage.open(gz)


def accepts_gzip(accept_encoding: str) -> bool:
    """Whether an ``Accept-Encoding`` header takes gzip (named, or ``*``, without ``q=0``)."""
    for item in accept_encoding.lower().split(","):
        name, _, params = item.strip().partition(";")
        if name.strip() in ("gzip", "*"):
            q = params.strip()
            if q.startswith("q="):
                try:
                    return float(q[2:]) > 0
                except ValueError:
                    return False
            return True
    return False


def gz_response(storage: Storage, key: str | bytes, accept_encoding: str, media_type: str,
                filename: str | None = None):
    """The gzipped file ``key`` (or ``cached_gz``'s bytes) as an HTTP response: sent as it is
    with ``Content-Encoding: gzip`` to a client that accepts it, inflated otherwise."""
    from starlette.responses import Response

    headers = {"Cache-Control": "private, max-age=3600", "Vary": "Accept-Encoding"}
    if accepts_gzip(accept_encoding):
        gz_headers = {**headers, "Content-Encoding": "gzip"}
        if isinstance(key, bytes):
            if filename:
                gz_headers["Content-Disposition"] = f'attachment; filename="{filename}"'
            return Response(key, media_type=media_type, headers=gz_headers)
        return storage.response(key, media_type, filename=filename, headers=gz_headers)
    if filename:
        headers["Content-Disposition"] = f'attachment; filename="{filename}"'
    with open_gz(storage, key) as raw, gzip.GzipFile(fileobj=raw, mode="rb") as gz:
        return Response(gz.read(), media_type=media_type, headers=headers)
