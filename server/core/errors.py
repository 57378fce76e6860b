"""The service's one error family: an error a client caused or must know about.

Every room raises these; the composition root (``server.app``) turns them into
``{"detail": "<one sentence>"}`` with the class's HTTP status, in one handler.
"""
from __future__ import annotations


class ServiceError(Exception):
    """One human sentence (``detail``) and the HTTP status that answers it."""

    status_code = 422

    def __init__(self, detail: str, status_code: int | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        if status_code is not None:
            self.status_code = status_code


# One line each: a class per HTTP status the service answers with.
class BadRequest(ServiceError): status_code = 400  # noqa: E701
class NotFound(ServiceError): status_code = 404  # noqa: E701
class Conflict(ServiceError): status_code = 409  # noqa: E701
class Gone(ServiceError): status_code = 410  # noqa: E701
class TooLarge(ServiceError): status_code = 413  # noqa: E701
class UnsupportedMediaType(ServiceError): status_code = 415  # noqa: E701
class Invalid(ServiceError): status_code = 422  # noqa: E701
class Unavailable(ServiceError): status_code = 503  # noqa: E701


def not_found(what: str, ident: str) -> NotFound:
    return NotFound(f"{what} {ident!r} not found")
