"""``/scenes``: upload a labelled room, list and read scenes."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from server.core.deps import SessionDep, SettingsDep
from server.core.models import DATASETS, Dataset
from server.core.request_guards import streams_body
from server.core.text import SceneIdPath
from server.core.rows import MAX_OFFSET
from server.core.viewer_mesh import GLB_MEDIA_TYPE, gz_response
from server.scenes import bundles, service
from server.scenes.schemas import PredictedStructure, SceneList, ScenePublic
from server.scenes.uploads import receive_multipart

router = APIRouter(tags=["scenes"])

SCENE_UPLOAD_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["mesh"],
                    "properties": {
                        "mesh": {"type": "string", "format": "binary",
                                 "description": (
                                     "the mesh: PLY, OBJ, GLB or glTF (ScanNet: the "
                                     "_vh_clean_2.ply), or a .zip holding one mesh and the "
                                     "files it names (a textured OBJ's .mtl and images), "
                                     "unpacked with their folders below the mesh's; at most "
                                     f"{bundles.MAX_FILES} members and LASST_MAX_UPLOAD_MB "
                                     "unpacked"),
                                 "examples": ["a PLY, OBJ (vertex colours) or GLB (a phone scan: "
                                              "textured, y-up) file"]},
                        service.SIDE_FILES_FIELD: {
                            "type": "array", "maxItems": bundles.MAX_FILES,
                            "items": {"type": "string", "format": "binary"},
                            "description": (
                                "optional, repeated (one file per part): the files the mesh "
                                "names, stored beside it under their own names (a textured "
                                "OBJ's .mtl and images, a glTF's .bin): "
                                + bundles.side_kinds())},
                        "labels": {"description": "optional: .labels.ply, .txt (one int per line), .npy or SceneNN .xml",
                                   "anyOf": [
                                       {"type": "string", "format": "binary",
                                        "description": "a label file"},
                                       {"type": "string", "enum": ["auto"], "description": (
                                           "predict floor, walls and ceiling from the geometry "
                                           "during the upload (as `lasst label` does); the "
                                           "scene's labels_provenance says how")},
                                   ]},
                        "predicted_labels": {"type": "string", "format": "binary",
                                             "description": "optional: predicted labels (.txt or .npy), used by mask='predicted'"},
                        "dataset": {"type": "string", "enum": list(DATASETS), "default": "other"},
                        "name": {"type": "string", "maxLength": 255},
                    },
                }
            }
        },
    }
}


@router.post(
    "/scenes",
    response_model=ScenePublic,
    status_code=status.HTTP_201_CREATED,
    openapi_extra=SCENE_UPLOAD_SCHEMA,
    summary="Upload a labelled mesh",
    responses={200: {"model": ScenePublic, "description": (
        "Scenes are content-addressed: the same upload was stored before (the same mesh, "
        "labels or labels=auto, predicted labels, dataset and name), and this is that scene; "
        "nothing new is stored, and experiments on it reuse its finished jobs")}},
)
@streams_body
async def create_scene(request: Request, response: Response, settings: SettingsDep,
                       session: SessionDep):
    """Multipart upload, streamed to disk under `LASST_MAX_UPLOAD_MB`; validated like the CLI.

    The mesh alone (PLY, OBJ, GLB, glTF); the mesh with the files it names as repeated `files`
    parts (`-F mesh=@room.obj -F files=@room.mtl -F files=@room.png`); or one zip of them as
    `mesh`. Every file of a mesh with its files keeps its name, so that they still name each
    other; a zip's members that no mesh names (anything but materials, images and glTF
    buffers) are left out with a warning. A file the mesh names and the upload lacks, a zip
    with a link, an encrypted member or a name leading out of its folder: 422 with one
    sentence; more members or bytes unpacked than the limits: 413; nothing is stored."""
    # Content-addressed (server.scenes.content): the same upload again answers 200 with the
    # scene stored the first time (its id and name), not 201; the 200 response documents it
    # (this description is part of the published document, which may only grow).
    storage = settings.storage
    staged = await receive_multipart(
        request,
        storage.new_staging_dir,
        settings.max_upload_bytes,
        file_fields=set(service.UPLOAD_FILES),
        text_fields=set(service.UPLOAD_FIELDS),
        many_fields=set(service.UPLOAD_MANY),
        max_parts=service.MAX_UPLOAD_PARTS,
    )
    try:
        stored, created = await run_in_threadpool(service.store_scene_from_upload, session,
                                                  storage, staged)
    finally:
        staged.cleanup()
    if not created:
        response.status_code = status.HTTP_200_OK
    return ScenePublic.from_stored(stored)


@router.get("/scenes", response_model=SceneList)
def list_scenes(
    session: SessionDep,
    dataset: Dataset | None = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 100,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
):
    items, total = service.list_scenes(session, limit, offset, dataset)
    return SceneList(items=[ScenePublic.from_stored(s) for s in items], total=total, limit=limit,
                     offset=offset)


@router.get("/scenes/{scene_id}", response_model=ScenePublic)
def get_scene(scene_id: SceneIdPath, session: SessionDep):
    return ScenePublic.from_stored(service.get_scene(session, scene_id))


@router.get("/scenes/{scene_id}/mesh.glb", response_class=Response,
            summary="The scene as GLB for a 3D viewer",
            responses={200: {"content": {GLB_MEDIA_TYPE: {}},
                             "description": "binary glTF, gzip-encoded when accepted"}})
def scene_mesh(scene_id: SceneIdPath, request: Request, session: SessionDep,
               settings: SettingsDep) -> Response:
    """The scene's mesh as binary glTF: its vertices in the uploaded file's order and frame
    (the node turns them to glTF's y-up), `COLOR_0` its own colours in linear light, and the
    NYU40 label of every vertex as the float attribute `_LABEL`. Built on the first request and
    kept in storage; sent gzip-encoded to a client that accepts it."""
    storage = settings.storage
    key = service.scene_mesh_key(session, storage, scene_id)
    return gz_response(storage, key, request.headers.get("accept-encoding", ""), GLB_MEDIA_TYPE)
@router.get("/scenes/{scene_id}/predicted-structure", response_model=PredictedStructure)
def get_predicted_structure(scene_id: SceneIdPath, session: SessionDep, settings: SettingsDep):
    """The floor, walls and ceiling `labels=auto` predicted, with each vertex's confidence.
    409 for a scene whose labels were uploaded."""
    return service.predicted_structure(session, settings.storage, scene_id)


