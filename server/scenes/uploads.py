"""Streaming multipart upload: request chunks go straight to files on disk under a size cap.

Starlette's ``request.form()`` buffers every file in a spooled temp file before the route sees
it and has no cap on the whole body; here the body is parsed as it arrives, each file part is
written in chunks to a generated name inside a private staging directory, and the request is
refused with 413 as soon as the byte count passes the cap. Client file names are kept only as a
hint for the format (extension), never used as a path.
"""
from __future__ import annotations

import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from server.core.errors import BadRequest, Invalid, TooLarge, UnsupportedMediaType
from server.core.text import preview, text_problem

HEAD_BYTES = 64


@dataclass
class StagedFile:
    field: str
    path: Path
    filename: str | None
    size: int = 0
    head: bytes = b""


@dataclass
class StagedUpload:
    dir: Path
    fields: dict[str, str] = field(default_factory=dict)
    files: dict[str, StagedFile] = field(default_factory=dict)
    #: The parts of a field that may repeat (``receive_multipart``'s ``many_fields``), in order.
    many: dict[str, list[StagedFile]] = field(default_factory=dict)

    def uploaded(self, name: str) -> StagedFile | None:
        return self.files.get(name)

    def uploaded_all(self, name: str) -> list[StagedFile]:
        return list(self.many.get(name, ()))

    def cleanup(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


class _Collector:
    def __init__(self, staging: StagedUpload, file_fields: set[str], text_fields: set[str],
                 max_text: int, many_fields: set[str] = frozenset(),
                 max_parts: int = 0) -> None:
        self.staging = staging
        self.file_fields = file_fields
        self.text_fields = text_fields
        self.many_fields = many_fields
        self.max_parts = max_parts
        self.max_text = max_text
        self._parts = 0
        self._header_field = b""
        self._header_value = b""
        self._headers: dict[bytes, bytes] = {}
        self._current_name: str | None = None
        self._current_file: StagedFile | None = None
        self._fh = None
        self._text = bytearray()

    # header callbacks
    def on_part_begin(self) -> None:
        self._headers = {}
        self._current_name = None
        self._current_file = None
        self._text = bytearray()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def on_header_end(self) -> None:
        self._headers[self._header_field.strip().lower()] = self._header_value.strip()
        self._header_field = b""
        self._header_value = b""

    def on_headers_finished(self) -> None:
        disposition = self._headers.get(b"content-disposition")
        if not disposition:
            raise BadRequest("a multipart part has no Content-Disposition header")
        _, params = parse_options_header(disposition)
        raw_name = params.get(b"name")
        if raw_name is None:
            raise BadRequest("a multipart part has no field name")
        name = raw_name.decode("utf-8", "replace")
        filename = params.get(b"filename")
        if name in self.staging.files or name in self.staging.fields:
            raise Invalid(f"field {preview(name)} was sent more than once")
        # Every part may become a file on disk: their number is bounded, not only their bytes.
        self._parts += 1
        if self.max_parts and self._parts > self.max_parts:
            raise TooLarge(f"the upload has more than {self.max_parts} parts")
        self._current_name = name
        if name in self.many_fields:
            if filename is None:
                raise Invalid(f"field {name!r} must be a file")
            path = self.staging.dir / f"{uuid.uuid4().hex}.part"
            self._current_file = StagedFile(
                field=name, path=path,
                filename=filename.decode("utf-8", "replace").replace("\x00", "")[:1024])
            self._fh = open(path, "wb")
            return
        # A field in both sets is a file or a plain value (``labels``: a file or ``auto``).
        if name in self.file_fields and (filename is not None or name not in self.text_fields):
            if filename is None:
                raise Invalid(f"field {name!r} must be a file")
            # Generated name; the client's name only hints at the format later.
            path = self.staging.dir / f"{uuid.uuid4().hex}.part"
            self._current_file = StagedFile(
                field=name, path=path, filename=filename.decode("utf-8", "replace").replace("\x00", "")[:255]
            )
            self._fh = open(path, "wb")
        elif name in self.text_fields:
            if filename is not None:
                raise Invalid(f"field {name!r} must be a plain value, not a file")
        else:
            allowed = ", ".join(sorted(self.file_fields | self.text_fields | self.many_fields))
            raise Invalid(f"unknown field {preview(name)}; expected: {allowed}")

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        chunk = data[start:end]
        if self._current_file is not None:
            f = self._current_file
            if len(f.head) < HEAD_BYTES:
                f.head += chunk[: HEAD_BYTES - len(f.head)]
            f.size += len(chunk)
            self._fh.write(chunk)
        else:
            self._text += chunk
            if len(self._text) > self.max_text:
                raise Invalid(f"field {self._current_name!r} is too long")

    def on_part_end(self) -> None:
        if self._current_file is not None:
            self._fh.close()
            self._fh = None
            f = self._current_file
            if f.field in self.many_fields:
                self.staging.many.setdefault(f.field, []).append(f)
            else:
                self.staging.files[f.field] = f
        elif self._current_name is not None:
            try:
                value = self._text.decode("utf-8")
            except UnicodeDecodeError:
                raise Invalid(f"field {self._current_name!r} is not UTF-8 text") from None
            # The text rule of every other string a request carries (request_guards).
            problem = text_problem(value, f"field {self._current_name!r}", self.max_text)
            if problem is not None:
                raise Invalid(problem)
            self.staging.fields[self._current_name] = value
        self._current_name = None
        self._current_file = None

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


async def receive_multipart(
    request: Request,
    new_staging_dir: Callable[[], Path],
    max_bytes: int,
    file_fields: set[str],
    text_fields: set[str],
    max_text: int = 4096,
    many_fields: set[str] = frozenset(),
    max_parts: int = 0,
) -> StagedUpload:
    """Parse a multipart/form-data body to disk; raises ``ServiceError`` (400/411/413/415/422).

    ``many_fields``: file fields that may be sent several times (each part its own file, kept
    in order in ``StagedUpload.many``); ``max_parts``: the most parts a body may have (0: no
    bound beyond its bytes)."""
    content_type = request.headers.get("content-type", "")
    ctype, params = parse_options_header(content_type)
    if ctype != b"multipart/form-data":
        raise UnsupportedMediaType("send the scene as multipart/form-data")
    boundary = params.get(b"boundary")
    if not boundary:
        raise BadRequest("multipart/form-data without a boundary")
    cap_mb = max_bytes / (1024 * 1024)
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            declared_n = int(declared)
        except ValueError:
            raise BadRequest("Content-Length is not a number") from None
        if declared_n > max_bytes:
            raise TooLarge(f"upload larger than the limit of {cap_mb:g} MB")

    staging = StagedUpload(dir=new_staging_dir())
    collector = _Collector(staging, file_fields, text_fields, max_text, many_fields, max_parts)
    callbacks = {
        name: getattr(collector, name)
        for name in (
            "on_part_begin", "on_part_data", "on_part_end", "on_header_field",
            "on_header_value", "on_header_end", "on_headers_finished",
        )
    }
    parser = MultipartParser(boundary, callbacks)
    received = 0
    try:
        async for chunk in request.stream():
            received += len(chunk)
            if received > max_bytes:
                raise TooLarge(f"upload larger than the limit of {cap_mb:g} MB")
            if chunk:
                parser.write(chunk)
        parser.finalize()
        if collector._current_name is not None:
            raise BadRequest("the multipart body ended in the middle of a part")
    except FormParserError as exc:
        collector.close()
        staging.cleanup()
        raise BadRequest(f"malformed multipart body: {exc}") from None
    except ClientDisconnect:
        collector.close()
        staging.cleanup()
        raise BadRequest("the client disconnected during the upload") from None
    except BaseException:
        collector.close()
        staging.cleanup()
        raise
    return staging
