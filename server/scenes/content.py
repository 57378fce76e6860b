"""A scene upload's identity: uploading the same files again returns the scene stored before.

The hash covers the whole upload: the scene's name (as stored: the name given, else the mesh's
file name) and dataset (results are reported per dataset), whether the labels are predicted at
upload (``labels=auto``), and per part (mesh, labels, predicted labels, and each file the mesh
names, ``file:<its name>``) the name it is stored under, whose suffix decides how it is read, and
its bytes. A mesh with its files is the same scene whether they came as several files or zipped
(the zip's own bytes, dates and order are not hashed: its members are). The same files under
another name are another scene: a name typed for an upload is never silently replaced by an
older one.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

#: Bumped when what the hash covers changes, so that old hashes never match new uploads.
VERSION = "lasst-scene-content/1"
_CHUNK = 1 << 20


def content_hash(name: str, dataset: str, auto_labels: bool,
                 parts: dict[str, Path | None]) -> str:
    """sha256 (hex) of an upload; ``parts``: role -> the staged file (None where absent)."""
    h = hashlib.sha256()
    header = {"version": VERSION, "name": name, "dataset": dataset,
              "auto_labels": bool(auto_labels),
              "parts": {role: (p.name if p is not None else None)
                        for role, p in sorted(parts.items())}}
    h.update(json.dumps(header, sort_keys=True).encode())
    for role, path in sorted(parts.items()):
        if path is None:
            continue
        h.update(f"\0{role}\0{path.stat().st_size}\0".encode())
        with open(path, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                h.update(chunk)
    return h.hexdigest()
