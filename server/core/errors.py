"""The service's one error family: an error a client caused or must know about.

Every domain raises these; the composition root (``server.app``) turns them into
``{"detail": "<one sentence>"}`` with the class's HTTP status, in one handler
(``server.core.http``), which also answers what no domain raised through :func:`outage`: a
database, broker or disk outage is a 503 with ``Retry-After``, a full disk a 507, anything else a
500, all in the same JSON shape.
"""
from __future__ import annotations

import errno

#: How long a client should wait after a 503 (seconds).
RETRY_AFTER_S = 5
#: How long after a 503 of an exhausted database pool.
POOL_RETRY_AFTER_S = 2


class ServiceError(Exception):
    """One human sentence (``detail``) and the HTTP status that answers it."""

    status_code = 422

    def __init__(self, detail: str, status_code: int | None = None,
                 retry_after_s: int | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        if status_code is not None:
            self.status_code = status_code
        self.retry_after_s = retry_after_s

    @property
    def headers(self) -> dict[str, str]:
        """``Retry-After`` on every 503 (the error's own wait, else ``RETRY_AFTER_S``)."""
        if self.status_code != 503 and self.retry_after_s is None:
            return {}
        return {"Retry-After": str(self.retry_after_s or RETRY_AFTER_S)}


# One line each: a class per HTTP status the service answers with.
class BadRequest(ServiceError): status_code = 400  # noqa: E701
class NotFound(ServiceError): status_code = 404  # noqa: E701
class Conflict(ServiceError): status_code = 409  # noqa: E701
class Gone(ServiceError): status_code = 410  # noqa: E701
class TooLarge(ServiceError): status_code = 413  # noqa: E701
class UnsupportedMediaType(ServiceError): status_code = 415  # noqa: E701
class Invalid(ServiceError): status_code = 422  # noqa: E701
class Unavailable(ServiceError): status_code = 503  # noqa: E701
class InsufficientStorage(ServiceError): status_code = 507  # noqa: E701

#: What a full disk answers (507).
DISK_FULL = ("the server's disk is full: nothing was stored; retry once space is freed")
_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


def outage(exc: BaseException) -> ServiceError | None:
    """The answer to an exception no domain raised, when it is an outage of what the service
    stands on: the database (503), the broker (503), the disk (full: 507; failing: 503); None
    for anything else (a bug: 500)."""
    import sqlalchemy.exc as sa

    if isinstance(exc, sa.TimeoutError):
        return Unavailable("the server is busy: every database connection is in use; retry in a "
                           "moment", retry_after_s=POOL_RETRY_AFTER_S)
    if isinstance(exc, sa.DBAPIError) and getattr(exc.orig, "sqlite_errorname", "") == "SQLITE_FULL":
        return InsufficientStorage(DISK_FULL)
    if isinstance(exc, (sa.OperationalError, sa.InterfaceError, sa.DisconnectionError)) or (
            isinstance(exc, sa.DBAPIError) and exc.connection_invalidated):
        return Unavailable("the database is unavailable; retry in a moment")
    if _is_broker_error(exc):
        return Unavailable("the job queue's broker is unavailable; retry in a moment")
    if isinstance(exc, OSError) and exc.errno in _FULL_ERRNOS:
        return InsufficientStorage(DISK_FULL)
    if isinstance(exc, OSError) and exc.errno in (errno.EIO, errno.EROFS):
        return Unavailable("the server's storage is unavailable; retry in a moment")
    return None


def outage_types() -> tuple[type[BaseException], ...]:
    """The exception classes :func:`outage` may know (the handler of each answers it without
    the server dropping the connection after)."""
    import sqlalchemy.exc as sa

    types: list[type[BaseException]] = [sa.SQLAlchemyError, OSError]
    try:
        from kombu.exceptions import KombuError
        types.append(KombuError)
    except ImportError:
        pass
    try:
        from redis.exceptions import RedisError
        types.append(RedisError)
    except ImportError:
        pass
    return tuple(types)


def _is_broker_error(exc: BaseException) -> bool:
    try:
        from kombu.exceptions import OperationalError as BrokerError
    except ImportError:  # the service without Celery installed
        return False
    try:
        from redis.exceptions import ConnectionError as RedisDown, TimeoutError as RedisSlow
    except ImportError:
        return isinstance(exc, BrokerError)
    return isinstance(exc, (BrokerError, RedisDown, RedisSlow))


def not_found(what: str, ident: str) -> NotFound:
    return NotFound(f"{what} {ident!r} not found")
