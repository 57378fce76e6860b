"""The files a run leaves in its output directory, named once: the library writes them, the CLI
and the service read them. Nothing heavy is imported here (the API process loads no torch)."""
from __future__ import annotations

from .report import REPORT_FILE

MESH_FILE = "scene.obj"
BEFORE_IMAGE = "before.png"
AFTER_IMAGE = "after.png"
#: Every run writes these.
OUTPUT_FILES = (MESH_FILE, BEFORE_IMAGE, AFTER_IMAGE, REPORT_FILE)
#: A textured scan's run also writes its styled texture on its UVs (``lasst.scene.texel``): as
#: GLB, and as OBJ + MTL + PNG, which name each other by these names.
TEXTURED_FILES = {"glb": "styled_texture.glb", "obj": "styled_texture.obj",
                  "mtl": "styled_texture.mtl", "png": "styled_texture.png"}
#: The stylised mesh in each format ``lasst.scene.export.write_result_files`` writes.
MESH_FORMATS = {"obj": MESH_FILE, "glb": "scene.glb", "ply": "scene.ply"}


def service_name(run_file: str) -> str:
    """The name the job service serves a run's file under: the mesh in each format as
    ``result.<format>``, every other file as it is."""
    for fmt, name in MESH_FORMATS.items():
        if run_file == name:
            return f"result.{fmt}"
    return run_file


def run_file_name(served: str) -> str:
    """The inverse of :func:`service_name`: the file a run writes for a served name."""
    stem, _, fmt = served.partition(".")
    return MESH_FORMATS.get(fmt, served) if stem == "result" else served
