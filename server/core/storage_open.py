"""Which storage backend a process uses: ``open_storage(data_dir, LASST_STORAGE_URL)``, one
object per process. The one module that knows both backends (``server.core.storage``'s
``LocalStorage`` and ``server.core.storage_s3``'s ``S3Storage``), so that neither backend
imports the other."""
from __future__ import annotations

import threading
from pathlib import Path

from server.core.storage import LocalStorage, Storage


def check_storage_url(url: str | None) -> str | None:
    """``LASST_STORAGE_URL``: empty (the data directory) or ``s3://bucket[/prefix]``."""
    if not url:
        return None
    if not url.startswith("s3://") or len(url) <= len("s3://") or url[len("s3://")] == "/":
        raise ValueError(f"LASST_STORAGE_URL must be empty (the data directory) or "
                         f"s3://bucket/prefix, got {url!r}")
    return url


_cache: dict[tuple[str, str | None], Storage] = {}
_cache_lock = threading.Lock()


def open_storage(data_dir: Path, url: str | None = None) -> Storage:
    """The storage of ``LASST_STORAGE_URL`` (unset: the data directory), one object per process.

    ValueError with one sentence for a URL that names no supported backend or whose client
    library is not installed.
    """
    url = check_storage_url(url)
    key = (str(data_dir), url)
    with _cache_lock:
        storage = _cache.get(key)
        if storage is None:
            if url is None:
                storage = LocalStorage(Path(data_dir))
            else:
                from server.core.storage_s3 import S3Storage  # boto3 only when asked for

                storage = S3Storage(Path(data_dir), url)
            _cache[key] = storage
        return storage
