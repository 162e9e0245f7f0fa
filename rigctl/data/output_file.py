"""Writing an output file safely: atomically, never over a file unasked, never through a
symbolic link or onto a device node.

:func:`atomic_output` yields a temporary file made beside the target (a fresh name, made
exclusively, so a link planted at a guessable name is never followed); the caller writes
it; on success it is flushed to disk and takes the target's name in one step, so a reader
sees the old file or the whole new one, never half of either. Without ``force`` an
existing target is an error, and the final step is a hard link that fails if the name
appeared meanwhile.
"""
from __future__ import annotations

import errno
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from drivers.errors import BadInputError


class OutputFileError(BadInputError):
    """The output path cannot be written as asked; the message names it and says why."""


def check_target(path: Path, force: bool = False) -> None:
    """Refuse a target that is a symbolic link, a folder, a device node, FIFO or socket,
    and an existing file unless ``force``."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode):
        raise OutputFileError(f"{path} is a symbolic link; rigctl does not write through links: give the file itself")
    if stat.S_ISDIR(st.st_mode):
        raise OutputFileError(f"{path} is a folder; give a file name")
    if not stat.S_ISREG(st.st_mode):
        raise OutputFileError(f"{path} is a device node, FIFO or socket; rigctl writes regular files only")
    if not force:
        raise OutputFileError(f"{path} exists; --force replaces it")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary file to write; give it ``path``'s name when the block succeeds.

    Raises :class:`OutputFileError` for a target :func:`check_target` refuses, and for a
    folder that cannot take the file (read-only, full, missing permission).
    """
    path = Path(path)
    check_target(path, force)
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".part")
    except OSError as exc:
        raise OutputFileError(f"cannot write {path}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        if force:
            check_target(path, force=True)     # it may have become a link meanwhile
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)             # fails if the name appeared meanwhile
            except FileExistsError:
                raise OutputFileError(f"{path} exists; --force replaces it") from None
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV, errno.EMLINK):
                    raise
                check_target(path, force=False)  # a file system without hard links
                os.replace(tmp, path)
            else:
                tmp.unlink()
        _fsync_dir(folder)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputFileError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
