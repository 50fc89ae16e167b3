"""Cross-process file locks: one process at a time does a thing that must not be done twice at once.

    with file_lock(root / ".motorsweep" / "locks" / f"{config_hash}.lock"):
        ...   # train this configuration (or generate this dataset)

The lock is an OS advisory lock (``fcntl.flock``, exclusive) on a small file; the kernel releases it when
its holder closes the file or dies, so a killed process never leaves a lock stuck. The file stays behind
(deleting it while another process waits on it would let two holders in) and holds the pid of the last
holder, which a waiting process names in its message. On a system without fcntl (Windows) there is no
cross-process lock: the block runs unguarded.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path

from motorsweep import paths

try:
    import fcntl
except ImportError:  # not POSIX
    fcntl = None


@contextlib.contextmanager
def file_lock(path: str | os.PathLike, waiting: Callable[[str], None] | None = None) -> Iterator[Path]:
    """Hold an exclusive lock on `path` (created with its folders) for the block; yields the path.

    Blocks while another process holds it; `waiting`, if given, is called once with a one-line
    message (naming the lock and the holder's pid) before this process starts to wait.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield path
        return
    # "a+": never truncates a file another process holds (its pid stays readable while we wait)
    with open(path, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if waiting is not None:
                f.seek(0)
                holder = f.read().strip() or "unknown"
                waiting(f"waiting for {path} (held by pid {holder})")
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
            yield path
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def lock_path(name: str, root: str | os.PathLike | None = None) -> Path:
    """Where the lock called `name` lives: <root>/.motorsweep/locks/<name>.lock (root: paths.home())."""
    root = Path(root) if root is not None else paths.home()
    return root / ".motorsweep" / "locks" / f"{name}.lock"
