"""A mesh with the files it names (an OBJ's ``.mtl`` and images, a glTF's ``.bin``), uploaded as
several files or as one zip.

Every name a client gives is checked before it names a file: a relative POSIX path below the
mesh's folder, no ``..``, no absolute path or drive, no hidden or control characters. A zip is
untrusted: :func:`unpack_zip` runs in the reading child process (``server.scenes.reading``,
under its memory and time limits), bounds the number of members and their total uncompressed
size (the upload's own cap), refuses links, encrypted members and names that lead elsewhere, and
streams each member to the staging directory in chunks, counting the bytes it really writes.
Python's :mod:`zipfile` reads the archive.
"""
from __future__ import annotations

import re
import stat
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

#: What a mesh may name beside it: materials, images, glTF buffers (what lasst's loaders read).
SIDE_SUFFIXES = (".mtl", ".png", ".jpg", ".jpeg", ".bmp", ".tga", ".tif", ".tiff", ".webp",
                 ".bin")
#: The most files one upload may carry beside its mesh (and the most members a zip may hold).
MAX_FILES = 256
#: A zip's own suffix; a zip is also known by its first bytes.
ZIP_SUFFIX = ".zip"
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_MAX_DEPTH = 8
_MAX_PART = 255
_CHUNK = 1 << 20
#: What zip tools add that is no file of the scan (macOS resource forks), skipped silently.
_ZIP_NOISE = ("__MACOSX/",)
_BAD_CHARS = re.compile(r'[\x00-\x1f\x7f<>:"|?*]')


class BundleRefused(Exception):
    """One sentence for the client; ``too_large``: a limit (413), else a bad file (422)."""

    def __init__(self, message: str, too_large: bool = False) -> None:
        super().__init__(message)
        self.too_large = too_large


def is_zip(filename: str | None, head: bytes) -> bool:
    return (filename or "").lower().endswith(ZIP_SUFFIX) or head.startswith(_ZIP_MAGIC)


def clean_name(raw: str, what: str) -> str:
    """``raw`` (a client's file name, ``\\`` read as ``/``) as a relative POSIX path to store a
    file under; BundleRefused with one sentence when it cannot be one."""
    name = raw.replace("\\", "/")
    shown = repr(raw[:80])
    if name.startswith("/") or re.match(r"[A-Za-z]:", name):
        raise BundleRefused(f"{what} {shown} is an absolute path; only names relative to the "
                            "mesh's folder are stored")
    parts = [p for p in name.split("/") if p not in ("", ".")]
    if not parts:
        raise BundleRefused(f"{what} has no file name")
    if ".." in parts:
        raise BundleRefused(f"{what} {shown} leads out of the mesh's folder ('..')")
    if len(parts) > _MAX_DEPTH:
        raise BundleRefused(f"{what} {shown} is more than {_MAX_DEPTH} folders deep")
    for part in parts:
        if len(part) > _MAX_PART or _BAD_CHARS.search(part) or part != part.strip():
            raise BundleRefused(f"{what} {shown} is not a file name that can be stored (control "
                                "or reserved characters, spaces at an end, or too long)")
        if part.startswith("."):
            raise BundleRefused(f"{what} {shown} is a hidden file; it is not stored")
    return "/".join(parts)


def is_side_file(name: str) -> bool:
    return name.lower().endswith(SIDE_SUFFIXES)


def side_kinds() -> str:
    """The side files' suffixes, for a sentence."""
    return ", ".join(SIDE_SUFFIXES)


@dataclass
class Unpacked:
    """What :func:`unpack_zip` wrote under its directory."""

    mesh: str                                          # the mesh's member name
    files: list[str] = field(default_factory=list)     # beside it: names relative to its folder
    left_out: list[str] = field(default_factory=list)  # members no mesh can name (not written)


@dataclass(frozen=True)
class ZipJob:
    """The child's arguments (picklable)."""

    zip_path: Path
    into: Path
    shown: str  # the zip as the client named it
    max_bytes: int
    max_members: int = MAX_FILES


def _is_link_or_special(info: zipfile.ZipInfo) -> bool:
    mode = info.external_attr >> 16
    if info.create_system != 3 or not mode:  # only Unix zips carry a file type
        return False
    kind = stat.S_IFMT(mode)
    return kind not in (0, stat.S_IFREG, stat.S_IFDIR)


def unpack_zip(job: ZipJob) -> Unpacked:
    """The zip's mesh and the files beside it, written under ``job.into`` (the mesh under its
    member name, the others under names relative to its folder); BundleRefused with one sentence.

    Runs in the reading child: the archive's directory and the members' bytes are never in the
    API's heap."""
    try:
        return _unpack(job)
    except BundleRefused:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError) as exc:
        raise BundleRefused(f"{job.shown} is not a readable zip file "
                            f"({str(exc)[:120] or type(exc).__name__})") from None
    except NotImplementedError as exc:  # a compression method zipfile cannot decode
        raise BundleRefused(f"{job.shown} uses a compression zipfile cannot read "
                            f"({str(exc)[:120]}); zip it again with deflate") from None


def _unpack(job: ZipJob) -> Unpacked:
    shown = job.shown
    with zipfile.ZipFile(job.zip_path) as archive:
        infos = archive.infolist()
        if len(infos) > job.max_members:
            raise BundleRefused(f"{shown} holds {len(infos):,} members, more than the "
                                f"{job.max_members} an upload may carry", too_large=True)
        members: dict[str, zipfile.ZipInfo] = {}
        for info in infos:
            raw = info.filename
            if info.is_dir() or raw.startswith(_ZIP_NOISE) or any(
                    p.startswith(".") and p not in (".", "..")
                    for p in raw.replace("\\", "/").split("/")):
                continue  # hidden files (.DS_Store, ._resource forks) are no part of a scan
            if _is_link_or_special(info):
                raise BundleRefused(f"{shown} holds {raw[:80]!r}, a link or special file; only "
                                    "plain files are read")
            if info.flag_bits & 0x1:
                raise BundleRefused(f"{shown} holds {raw[:80]!r}, which is encrypted; zip the "
                                    "files without a password")
            name = clean_name(raw, f"{shown} holds")
            if name in members:
                raise BundleRefused(f"{shown} holds {name[:80]!r} more than once")
            members[name] = info
        from lasst.scene import SceneError
        from lasst.scene.layouts import pick_mesh

        try:
            mesh = pick_mesh(members, shown)
        except SceneError as exc:
            raise BundleRefused(str(exc)) from None
        folder = PurePosixPath(mesh).parent
        out = Unpacked(mesh=mesh)
        keep: dict[str, str] = {mesh: PurePosixPath(mesh).name}
        for name in members:
            if name == mesh:
                continue
            path = PurePosixPath(name)
            below = folder == PurePosixPath(".") or folder in path.parents
            if below and is_side_file(name):
                rel = path.relative_to(folder).as_posix()
                out.files.append(rel)
                keep[name] = rel
            else:
                out.left_out.append(name)
        declared = sum(members[n].file_size for n in keep)
        cap_mb = job.max_bytes / 2**20
        if declared > job.max_bytes:
            raise BundleRefused(f"{shown} unpacks to {declared / 2**20:.1f} MB, more than the "
                                f"limit of {cap_mb:g} MB (LASST_MAX_UPLOAD_MB)", too_large=True)
        written = 0
        for name, rel in keep.items():
            target = job.into / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            with archive.open(members[name]) as src, open(target, "xb") as dst:
                while chunk := src.read(_CHUNK):
                    written += len(chunk)
                    if written > job.max_bytes:
                        raise BundleRefused(f"{shown} unpacks to more than the limit of "
                                            f"{cap_mb:g} MB (LASST_MAX_UPLOAD_MB)",
                                            too_large=True)
                    dst.write(chunk)
    return out
