"""One writer per file: an OS lock on a sidecar ``<file>.lock``.

Two ``oprl label`` sessions appending to the same labels file would interleave their answers
(each rewrites the whole file from what it read). :func:`file_lock` takes an exclusive
``flock`` on ``<file>.lock`` for as long as the session runs; a second session fails at once
with one line naming the holder. The kernel drops the lock when its holder exits, however it
exits, so a lock file left behind by a killed process does not block anyone; a holder that ends
normally removes it. Where ``fcntl`` does not exist (Windows) nothing is locked.
"""

from __future__ import annotations

import contextlib
import os
import socket
from pathlib import Path
from typing import Iterator

from oprl_cli.errors import OprlError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]


def lock_path(path: str | os.PathLike) -> Path:
    """The sidecar lock file of ``path``."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def _holder(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 500).decode(errors="replace").strip().replace("\n", " ")
    except OSError:
        return ""


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, what: str = "file",
              hint: str = "wait for it to finish") -> Iterator[Path]:
    """Hold an exclusive lock on ``path`` (through its sidecar) inside the block; raise
    :class:`OprlError` at once when another process holds it."""
    if fcntl is None:  # pragma: no cover
        yield Path(path)
        return
    lp = lock_path(path)
    while True:
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OprlError(f"{path}: cannot create the lock file {lp} ({e.strerror}); write "
                            "to a folder you can write to") from e
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            who = _holder(fd)
            os.close(fd)
            raise OprlError(f"{path}: another oprl session is writing this {what}"
                            f"{f' ({who})' if who else ''}; {hint}") from None
        # the previous holder may have removed the file between our open and our lock
        try:
            current = os.stat(lp).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        os.close(fd)
    try:
        from oprl_cli.formats.common import current_command

        cmd = current_command()
    except Exception:  # noqa: BLE001 - the note is only informative
        cmd = ""
    note = f"pid {os.getpid()} on {socket.gethostname()}" + (f": {cmd}" if cmd else "")
    os.ftruncate(fd, 0)
    os.write(fd, note.encode()[:400])
    try:
        yield lp
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lp)
        os.close(fd)  # releases the lock


def labels_lock(path: str | os.PathLike):
    """:func:`file_lock` for a labels file that a labelling session appends to."""
    return file_lock(path, "labels file", "wait for that session to end, or label into "
                     "another file with -o")
