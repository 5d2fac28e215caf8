"""Atomic file outputs: the previous file stays intact or the new one is complete, never a mix.

Every file bsdfcheck writes (results JSON, JUnit, Markdown summaries, report pages, EXR images,
dashboard pages) goes through this module. A write creates a temporary file in the target's
folder (same filesystem, so the rename is atomic), writes and flushes it, ``fsync``\\ s it, renames
it over the target with :func:`os.replace` and ``fsync``\\ s the folder so that the rename itself
survives a power cut. On any error the temporary file is removed, the previous file is left as it
was and an :class:`OutputWriteError` names the path and the operating system's reason
(e.g. ``No space left on device``).

A process killed with SIGKILL between creating and renaming the temporary file leaves that
temporary file behind (``.NAME.XXXXXXXX.tmp`` next to the target, or ``.STEM.XXXXXXXX.tmp.SUFFIX``
for :func:`replacing`); the target itself is never touched until the rename.

:func:`append_text` is the one non-replacing write: ``$GITHUB_STEP_SUMMARY`` is a file the
runner owns and other steps' tools append to, so it is appended to (see its docstring).
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

from .errors import EXIT_BAD_INPUT, BsdfcheckError


class OutputWriteError(BsdfcheckError, OSError):
    """A file output could not be written; the previous file (if any) is unchanged.

    Exit code 2 (an output that cannot be written, as for a bad ``--json`` path). ``path`` is the
    target, ``reason`` the operating system's message.
    """

    exit_code = EXIT_BAD_INPUT

    def __init__(self, path: str | os.PathLike, reason: str, err: int | None = None):
        self.path = str(path)
        self.reason = reason
        OSError.__init__(self, err or 0, f"cannot write {self.path}: {reason} (the previous file, if any, "
                                         "is unchanged)")

    def __str__(self) -> str:
        return self.args[1] if len(self.args) > 1 else super().__str__()


def _reason(exc: BaseException) -> tuple[str, int | None]:
    if isinstance(exc, OSError):
        err = exc.errno
        text = exc.strerror or (os.strerror(err) if err else str(exc)) or type(exc).__name__
        return text, err
    return f"{type(exc).__name__}: {exc}", None


def _new_file_mode(target: Path) -> int:
    """Mode of the new file: the previous file's, else 0o666 minus the umask (as ``open`` would)."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        pass
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def fsync_dir(folder: str | os.PathLike) -> None:
    """``fsync`` a folder so that a rename in it is durable (a no-op where folders cannot be synced)."""
    if os.name != "posix":
        return
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # some filesystems refuse fsync on a folder; the rename is still atomic
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF, errno.EACCES):
            raise
    finally:
        os.close(fd)


def _prepare(path: str | os.PathLike) -> Path:
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        reason, err = _reason(exc)
        raise OutputWriteError(target, f"cannot create the folder {target.parent}: {reason}", err) from exc
    if target.is_dir():
        raise OutputWriteError(target, "it is a folder", errno.EISDIR)
    return target


def _remove_quietly(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


@contextlib.contextmanager
def replacing(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is synced and renamed over ``path``.

    For writers that want a file name rather than bytes (OpenImageIO, ``numpy.savez``): the
    temporary name keeps ``path``'s suffix, so a writer that picks the format by extension (or
    appends one) writes the same kind of file. On an exception in the block the temporary file is
    removed, ``path`` is unchanged and :class:`OutputWriteError` is raised (an ``OutputWriteError``
    or ``KeyboardInterrupt`` from the block is re-raised as it is).
    """
    target = _prepare(path)
    stem, suffix = (target.stem, target.suffix) if target.suffix else (target.name, "")
    tmp = target.with_name(f".{stem}.{secrets.token_hex(4)}.tmp{suffix}")
    try:
        yield tmp
        mode = _new_file_mode(target)
        fd = os.open(tmp, os.O_RDWR)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, mode)
        os.replace(tmp, target)
        fsync_dir(target.parent)
    except OutputWriteError:
        _remove_quietly(tmp)
        raise
    except KeyboardInterrupt:
        _remove_quietly(tmp)
        raise
    except Exception as exc:
        _remove_quietly(tmp)
        reason, err = _reason(exc)
        raise OutputWriteError(target, reason, err) from exc


def _write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to ``fd`` (``os.write`` may write less than asked), then fsync it."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]
    os.fsync(fd)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring); returns the path.

    Raises
    ------
    OutputWriteError
        The file could not be written (the message names the path and the OS reason); the
        previous file is unchanged and no temporary file is left.
    """
    target = _prepare(path)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        reason, err = _reason(exc)
        raise OutputWriteError(target, reason, err) from exc
    try:
        try:
            _write_all(fd, data)
        finally:
            os.close(fd)
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
        fsync_dir(target.parent)
    except BaseException as exc:
        _remove_quietly(tmp)
        if isinstance(exc, Exception):
            reason, err = _reason(exc)
            raise OutputWriteError(target, reason, err) from exc
        raise
    return target


def write_text_atomic(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (UTF-8 by default); see :func:`write_bytes_atomic`."""
    return write_bytes_atomic(path, text.encode(encoding))


def append_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Append ``text`` to ``path`` in one write; on failure the file is cut back to its old length.

    For ``$GITHUB_STEP_SUMMARY``: the runner creates that file for the step and reads it when the
    step ends; several tools of one step may append to it. Appending (``O_APPEND``, one
    ``write``) never rewrites what is already there, so earlier content cannot be lost and a
    concurrent appender's section is kept, which a read-modify-replace could lose. A write that
    fails (disk full) is undone with ``ftruncate`` to the previous size, so the file holds either
    the whole new section or none of it; only a SIGKILL during the single ``write`` call could
    leave a partial last section, never damage to the earlier content.

    Raises
    ------
    OutputWriteError
        The text could not be appended (path and OS reason named); the file is as before.
    """
    target = _prepare(path)
    data = text.encode(encoding)
    try:
        fd = os.open(target, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    except OSError as exc:
        reason, err = _reason(exc)
        raise OutputWriteError(target, reason, err) from exc
    try:
        start = os.fstat(fd).st_size
        try:
            _write_all(fd, data)
        except Exception as exc:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, start)
            reason, err = _reason(exc)
            raise OutputWriteError(target, reason, err) from exc
    finally:
        os.close(fd)
    return target
