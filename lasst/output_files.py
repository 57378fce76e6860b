"""The files a run leaves in its output directory, named once: the library writes them, the CLI
and the service read them. Nothing heavy is imported here (the API process loads no torch)."""
from __future__ import annotations

from .report import REPORT_FILE

MESH_FILE = "scene.obj"
BEFORE_IMAGE = "before.png"
AFTER_IMAGE = "after.png"
#: Every run writes these.
OUTPUT_FILES = (MESH_FILE, BEFORE_IMAGE, AFTER_IMAGE, REPORT_FILE)
#: The stylised mesh in each format ``lasst.scene.export.write_result_files`` writes.
MESH_FORMATS = {"obj": MESH_FILE, "glb": "scene.glb", "ply": "scene.ply"}
