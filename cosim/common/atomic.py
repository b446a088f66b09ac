"""Write output files so that a crash never leaves a half file that looks whole.

Everything is written to a temporary name beside the target and renamed on success.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from cosim.common.errors import UserError


def prepare_parent(path: str | os.PathLike, *, key: str | None = None) -> Path:
    """Create the parent folders of ``path``; a clear :class:`UserError` when that is impossible."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as exc:
        raise UserError(f"cannot create the folder {p.parent}: a file stands in its way ({exc.strerror})",
                        file=str(p), key=key) from None
    except OSError as exc:
        raise UserError(f"cannot create the folder {p.parent}: {exc.strerror}", file=str(p), key=key) from None
    if p.is_dir():
        raise UserError("is a folder, expected a file name", file=str(p), key=key)
    return p


def reserve_temp(path: str | os.PathLike, *, key: str | None = None) -> Path:
    """Create (empty) and return a temporary file beside ``path`` for :func:`commit` or :func:`discard`; a
    folder where no file can be created is a :class:`UserError` naming ``path`` (not the temporary name)."""
    p = prepare_parent(path, key=key)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".part", dir=p.parent)
    except OSError as exc:
        raise UserError(f"cannot create a file in {p.parent} ({exc.strerror or exc})", file=str(p), key=key) from None
    os.close(fd)
    return Path(tmp)


def check_writable(path: str | os.PathLike, *, key: str | None = None) -> Path:
    """Create the parent folders of ``path`` and check that a file can be written there (a temporary one,
    deleted at once), so that a command fails at its start, not after its work."""
    discard(reserve_temp(path, key=key))
    return Path(path)


def commit(tmp: Path, path: str | os.PathLike) -> None:
    """Rename the finished temporary file onto ``path`` (with a normally created file's permissions)."""
    if tmp.exists():
        # mkstemp makes 0600 files: give the result the permissions of a normally created file
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def discard(tmp: Path | None) -> None:
    """Delete a temporary file that must not become the result."""
    if tmp is not None:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def temp_path(path: str | os.PathLike, *, key: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds, else delete it."""
    tmp = reserve_temp(path, key=key)
    try:
        yield tmp
        commit(tmp, path)
    except BaseException:
        discard(tmp)
        raise


def write_text(path: str | os.PathLike, text: str, *, key: str | None = None) -> Path:
    """Atomically write ``text`` to ``path``."""
    with temp_path(path, key=key) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
