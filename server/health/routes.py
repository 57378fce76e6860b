"""``/healthz`` (no token): whether the database, the broker and the storage answer.

The public answer says only that (and whether the model is ready); with the API token it also
names the live workers and their model, which an outsider has no business knowing.
"""
from __future__ import annotations

import secrets

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from server.core.settings import get_settings
from server.health import service
from server.health.schemas import Health

router = APIRouter(tags=["health"])


def _has_token(request: Request, expected: str) -> bool:
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    return scheme.lower() == "bearer" and secrets.compare_digest(given.strip().encode(),
                                                                 expected.encode())


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
async def healthz(request: Request):
    # No dependency of FastAPI's here: a sync one would wait for a free request thread, and
    # under load there is none.
    settings = get_settings()
    details = _has_token(request, settings.resolve_api_token(create=True))
    body = await service.health(settings, details)
    return JSONResponse(status_code=200 if body.status == "ok" else 503,
                        content=body.model_dump(mode="json"))
