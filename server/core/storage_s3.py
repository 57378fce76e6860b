"""The object-store backend: ``LASST_STORAGE_URL=s3://bucket/prefix`` on any S3-compatible store.

boto3 reads the endpoint and the credentials from the usual AWS variables and files
(``AWS_ENDPOINT_URL`` or ``AWS_ENDPOINT_URL_S3``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_DEFAULT_REGION``, ``~/.aws/``). Every transfer is streamed in chunks: uploads with boto3's
managed transfer (multipart above 8 MiB, the object appears only once complete), downloads as
the response body read chunk by chunk. Only imported when that URL is set (``pip install
'lasst[s3]'``).
"""
from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Iterator, Mapping
from urllib.parse import urlparse

from server.core.storage import CHUNK, Source, Storage, check_key

if TYPE_CHECKING:  # pragma: no cover
    from starlette.responses import Response

try:
    import boto3
    from boto3.s3.transfer import TransferConfig
    from botocore.config import Config
    from botocore.exceptions import ClientError
except ImportError:  # pragma: no cover - the message names the extra
    boto3 = None


MULTIPART = 8 * 1024 * 1024


def _missing(exc: Exception) -> bool:
    code = getattr(exc, "response", {}).get("Error", {}).get("Code", "")
    return code in ("404", "NoSuchKey", "NotFound")


class _BodyReader(io.RawIOBase):
    """A file object over a ``get_object`` body, so readers see an ordinary binary stream."""

    def __init__(self, body) -> None:
        self._body = body

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        data = self._body.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed:
            self._body.close()
        super().close()


class _FullReads:
    """A stream whose ``read(n)`` returns n bytes until the end: the transfer cuts a
    non-seekable stream into parts with single reads, and S3 refuses parts under 5 MiB."""

    def __init__(self, raw) -> None:
        self._raw = raw

    def seekable(self) -> bool:
        return False

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0:
            return self._raw.read()
        parts, got = [], 0
        while got < n:
            chunk = self._raw.read(n - got)
            if not chunk:
                break
            parts.append(chunk)
            got += len(chunk)
        return b"".join(parts)


class S3Storage(Storage):
    kind = "s3"

    def __init__(self, data_dir: Path, url: str, client=None) -> None:
        super().__init__(data_dir)
        if boto3 is None:
            raise ValueError("LASST_STORAGE_URL=s3://... needs boto3: pip install 'lasst[s3]'")
        parsed = urlparse(url)
        if parsed.scheme != "s3" or not parsed.netloc:
            raise ValueError(f"LASST_STORAGE_URL must look like s3://bucket/prefix, got {url!r}")
        self.url = url
        self.bucket = parsed.netloc
        self.prefix = parsed.path.strip("/")
        self.client = client or boto3.session.Session().client(
            "s3", config=Config(retries={"max_attempts": 5, "mode": "standard"},
                                max_pool_connections=32))
        # Parts of 8 MiB, four in flight, at most two more read ahead from a stream: what one
        # transfer holds in memory is bounded whatever the file's size.
        self.transfer = TransferConfig(multipart_threshold=MULTIPART, multipart_chunksize=MULTIPART,
                                       max_concurrency=4)
        self.transfer.max_in_memory_upload_chunks = 2

    def describe(self) -> str:
        return self.url

    def _name(self, key: str) -> str:
        key = check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def _get(self, key: str) -> dict:
        """The object's GetObject answer; a missing key is a FileNotFoundError as on a disk."""
        try:
            return self.client.get_object(Bucket=self.bucket, Key=self._name(key))
        except ClientError as exc:
            if _missing(exc):
                raise FileNotFoundError(f"{key} is not in storage") from None
            raise

    def open(self, key: str) -> BinaryIO:
        obj = self._get(key)
        return io.BufferedReader(_BodyReader(obj["Body"]), CHUNK)

    def write(self, key: str, source: Source) -> None:
        name = self._name(key)
        if isinstance(source, (bytes, bytearray, memoryview)):
            self.client.put_object(Bucket=self.bucket, Key=name, Body=bytes(source))
        elif isinstance(source, Path):
            self.client.upload_file(str(source), self.bucket, name, Config=self.transfer)
        else:
            seekable = getattr(source, "seekable", None)
            if not (seekable and seekable()):
                source = _FullReads(source)
            self.client.upload_fileobj(source, self.bucket, name, Config=self.transfer)

    def _head(self, key: str) -> dict | None:
        try:
            return self.client.head_object(Bucket=self.bucket, Key=self._name(key))
        except ClientError as exc:
            if _missing(exc):
                return None
            raise

    def exists(self, key: str) -> bool:
        return self._head(key) is not None

    def size(self, key: str) -> int:
        head = self._head(key)
        if head is None:
            raise FileNotFoundError(key)
        return int(head["ContentLength"])

    def delete(self, key: str) -> None:
        name = self._name(key)
        names = [name]
        pages = self.client.get_paginator("list_objects_v2").paginate(
            Bucket=self.bucket, Prefix=name + "/")
        for page in pages:
            names.extend(o["Key"] for o in page.get("Contents", ()))
        for i in range(0, len(names), 1000):
            self.client.delete_objects(Bucket=self.bucket, Delete={
                "Objects": [{"Key": n} for n in names[i:i + 1000]], "Quiet": True})

    @contextlib.contextmanager
    def local_copy(self, key: str) -> Iterator[Path]:
        with self._scratch() as d:
            path = d / Path(check_key(key)).name
            try:
                self.client.download_file(self.bucket, self._name(key), str(path),
                                          Config=self.transfer)
            except ClientError as exc:
                if _missing(exc):
                    raise FileNotFoundError(f"{key} is not in storage") from None
                raise
            yield path

    def put_dir(self, prefix: str, local_dir: Path, last: str | None = None) -> None:
        try:
            self.delete(prefix)
            files = sorted(p for p in Path(local_dir).rglob("*") if p.is_file())
            # The file named ``last`` (a result's report) goes up last: its presence means the
            # rest is complete, which is what the adoption of a killed attempt's result reads.
            files.sort(key=lambda p: p.name == last)
            for p in files:
                self.write(f"{prefix}/{p.relative_to(local_dir).as_posix()}", p)
        finally:
            shutil.rmtree(local_dir, ignore_errors=True)

    @contextlib.contextmanager
    def output_dir(self, prefix: str, last: str | None = None) -> Iterator[Path]:
        with self._scratch() as d:
            out = d / Path(prefix).name
            yield out
            if out.is_dir():
                self.put_dir(prefix, out, last=last)

    def response(self, key: str, media_type: str, filename: str | None = None,
                 headers: Mapping[str, str] | None = None) -> "Response":
        from starlette.responses import StreamingResponse

        obj = self._get(key)
        body = obj["Body"]

        def chunks() -> Iterator[bytes]:
            try:
                yield from body.iter_chunks(CHUNK)
            finally:
                body.close()

        out = {"Content-Length": str(obj["ContentLength"]), **dict(headers or {})}
        if filename:
            out["Content-Disposition"] = f'attachment; filename="{filename}"'
        return StreamingResponse(chunks(), media_type=media_type, headers=out)


__all__ = ["S3Storage"]
