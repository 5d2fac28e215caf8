"""Safe extraction of an uploaded report archive (a ``.tar.gz`` of the ``--report`` folder).

Every member is checked before anything is written: regular files and folders only (no symbolic
or hard links, devices, FIFOs), relative names without ``..``, a leading ``/``, a drive letter or a
backslash, at most ``max_files`` members and ``max_bytes`` in all (the declared sizes, and the
bytes actually read, so a lying header cannot write more). Files are written by this module, not
by :meth:`tarfile.TarFile.extractall`, with ``O_CREAT | O_EXCL | O_NOFOLLOW`` into a fresh
folder; a refused archive leaves nothing behind.
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
import zlib
from pathlib import Path, PurePosixPath


class ArchiveRefused(ValueError):  # noqa: N818 - a refusal, said to the client as 400/413
    """The archive breaks a rule; ``too_large`` marks the size and count caps (HTTP 413)."""

    def __init__(self, message: str, too_large: bool = False) -> None:
        super().__init__(message)
        self.too_large = too_large


def _safe_name(name: str) -> PurePosixPath:
    if not name or "\\" in name or "\x00" in name:
        raise ArchiveRefused(f"member name {name!r}: not a plain relative path")
    p = PurePosixPath(name)
    if p.is_absolute() or (len(name) > 1 and name[1] == ":"):
        raise ArchiveRefused(f"member {name!r}: absolute path")
    if any(part == ".." for part in p.parts):
        raise ArchiveRefused(f"member {name!r}: '..' in the path")
    parts = [q for q in p.parts if q not in ("", ".")]
    return PurePosixPath(*parts) if parts else PurePosixPath(".")


def check_members(tf: tarfile.TarFile, max_files: int, max_bytes: int) -> list[tuple[tarfile.TarInfo, PurePosixPath]]:
    """The members with their checked names (raises :class:`ArchiveRefused`)."""
    out: list[tuple[tarfile.TarInfo, PurePosixPath]] = []
    total = 0
    for info in tf:  # streaming: stops at the first member past a cap
        if len(out) >= max_files:
            raise ArchiveRefused(f"more than {max_files} members", too_large=True)
        rel = _safe_name(info.name)
        if info.issym() or info.islnk():
            raise ArchiveRefused(f"member {info.name!r}: a link")
        if not (info.isreg() or info.isdir()):
            raise ArchiveRefused(f"member {info.name!r}: not a regular file or folder")
        total += max(info.size, 0)
        if total > max_bytes:
            raise ArchiveRefused(f"more than {max_bytes} bytes extracted", too_large=True)
        out.append((info, rel))
    return out


def extract_report(data: bytes, dest: Path, max_files: int, max_bytes: int) -> int:
    """Extract the ``.tar.gz`` bytes ``data`` into the new folder ``dest``; returns the file count.

    Raises
    ------
    ArchiveRefused
        Not a gzip'd tar, or a member breaks a rule; ``dest`` does not exist afterwards.
    """
    dest = Path(dest)
    try:
        tf = tarfile.open(fileobj=io.BytesIO(data), mode="r:gz")
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise ArchiveRefused(f"not a .tar.gz archive ({exc})") from None
    dest.mkdir(parents=True, exist_ok=False)
    written = 0
    try:
        with tf:
            try:
                members = check_members(tf, max_files, max_bytes)
            except (tarfile.TarError, OSError, EOFError) as exc:
                raise ArchiveRefused(f"a broken archive ({exc})") from None
            budget = max_bytes
            for info, rel in members:
                target = dest.joinpath(*rel.parts) if rel.parts != (".",) else dest
                if info.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                if target.parent.is_symlink() or not target.parent.resolve().is_relative_to(dest.resolve()):
                    raise ArchiveRefused(f"member {info.name!r}: outside the report folder")
                src = tf.extractfile(info)
                if src is None:
                    raise ArchiveRefused(f"member {info.name!r}: unreadable")
                try:
                    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
                except FileExistsError:
                    raise ArchiveRefused(f"member {info.name!r}: a second member of the same name") from None
                with os.fdopen(fd, "wb") as out:
                    while chunk := src.read(1 << 16):
                        budget -= len(chunk)
                        if budget < 0:
                            raise ArchiveRefused(f"more than {max_bytes} bytes extracted", too_large=True)
                        out.write(chunk)
                written += 1
    except (tarfile.TarError, OSError, EOFError, zlib.error) as exc:
        shutil.rmtree(dest, ignore_errors=True)
        raise ArchiveRefused(f"a broken archive ({type(exc).__name__}: {exc})") from None
    except BaseException:
        shutil.rmtree(dest, ignore_errors=True)
        raise
    return written
