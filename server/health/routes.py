"""``/healthz`` (no token): whether the database, the broker and the storage answer."""
from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from server.core.deps import SettingsDep
from server.health import service
from server.health.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
def healthz(settings: SettingsDep):
    body = service.health(settings)
    return JSONResponse(status_code=200 if body.status == "ok" else 503, content=body.model_dump(mode="json"))
