"""``/scenes/{scene_id}/results`` and ``/results/{id}``: results of a scene made by other code."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from server.core.deps import SessionDep, SettingsDep
from server.core.request_guards import streams_body
from server.core.text import ResultIdPath, SceneIdPath
from server.core.viewer_mesh import GLB_MEDIA_TYPE, gz_response
from server.results import service
from server.results.schemas import ResultList, ResultPublic, SceneMethods
from server.scenes.uploads import receive_multipart

router = APIRouter(tags=["results"])

_FILE = {"type": "string", "format": "binary"}
RESULT_UPLOAD_SCHEMA = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["mesh", "method", "prompts"],
                    "properties": {
                        "mesh": {**_FILE, "description": (
                            "the result: OBJ (vertex colours, or with its MTL and image), PLY "
                            "(vertex colours) or GLB/glTF (vertex colours or a base-colour "
                            "texture); any topology, the scene's room")},
                        **{f: {**_FILE, "description": "a file the mesh names (an MTL, a "
                               "texture image, a glTF buffer), under the name it names"}
                           for f in service.SIDE_FIELDS},
                        "method": {"type": "string", "maxLength": 64,
                                   "description": "the method that made it (not 'lasst')"},
                        "prompts": {"type": "string", "description": (
                            "JSON object of category -> prompt, such as "
                            '{"floor": "wooden floor"}')},
                        "notes": {"type": "string", "maxLength": service.MAX_NOTES},
                    },
                }
            }
        },
    }
}


@router.post(
    "/scenes/{scene_id}/results", response_model=ResultPublic,
    status_code=status.HTTP_201_CREATED, openapi_extra=RESULT_UPLOAD_SCHEMA,
    summary="Upload a result of the scene made by another method",
    responses={200: {"model": ResultPublic, "description": (
        "the same files, method and prompts were stored for this scene before, and this is "
        "that result; nothing new is stored")}})
@streams_body
async def create_result(scene_id: SceneIdPath, request: Request, response: Response,
                        settings: SettingsDep, session: SessionDep):
    """Multipart upload, streamed to disk under `LASST_MAX_UPLOAD_MB`, read by the scene
    upload's readers and budgets. Refused (422, nothing stored) when the result is not the
    scene's room: the answer names the measured distance, the tolerance and the likely cause."""
    storage = settings.storage
    staged = await receive_multipart(request, storage.new_staging_dir, settings.max_upload_bytes,
                                     file_fields=set(service.UPLOAD_FILES),
                                     text_fields=set(service.UPLOAD_FIELDS),
                                     max_text=service.MAX_NOTES + 96)
    try:
        stored, created = await run_in_threadpool(service.store_result, session, storage,
                                                  scene_id, staged)
    finally:
        staged.cleanup()
    if not created:
        response.status_code = status.HTTP_200_OK
    return ResultPublic.from_stored(stored)


@router.get("/scenes/{scene_id}/results", response_model=ResultList)
def list_scene_results(scene_id: SceneIdPath, session: SessionDep, method: str | None = None,
                       limit: Annotated[int, Query(ge=1, le=500)] = 100,
                       offset: Annotated[int, Query(ge=0)] = 0):
    """The scene's uploaded results in upload order (404 for an unknown scene)."""
    from server.core.rows import get_scene

    get_scene(session, scene_id)
    items, total = service.list_results(session, limit, offset, scene_id, method)
    return ResultList(items=[ResultPublic.from_stored(r) for r in items], total=total,
                      limit=limit, offset=offset)


@router.get("/results/{result_id}", response_model=ResultPublic)
def get_result(result_id: ResultIdPath, session: SessionDep):
    return ResultPublic.from_stored(service.get_result(session, result_id))


@router.get("/results/{result_id}/mesh.glb", response_class=Response,
            summary="The result as GLB for a 3D viewer",
            responses={200: {"content": {GLB_MEDIA_TYPE: {}},
                             "description": "binary glTF, gzip-encoded when accepted"}})
def result_mesh(result_id: ResultIdPath, request: Request, session: SessionDep,
                settings: SettingsDep) -> Response:
    """The result as a study shows it: in its scene's frame stood upright, with `COLOR_0`,
    `TEXCOORD_0` and one base-colour texture of a fixed size (white where the result has vertex
    colours), whatever the file uploaded."""
    storage = settings.storage
    key = service.result_mesh_key(session, storage, result_id)
    return gz_response(storage, key, request.headers.get("accept-encoding", ""), GLB_MEDIA_TYPE)


@router.get("/scenes/{scene_id}/methods", response_model=SceneMethods)
def scene_methods(scene_id: SceneIdPath, session: SessionDep):
    """The methods with results of the scene, per context (the prompts): lasst's succeeded jobs
    (method `lasst`, or the name of the experiment variant that made them) and the uploaded
    results by method; what a study over methods can pair."""
    from server.core.rows import get_scene
    from server.results.methods import scene_methods as methods_of

    get_scene(session, scene_id)
    return SceneMethods(scene_id=scene_id,
                        methods=[m.to_dict() for m in methods_of(session, scene_id)])
