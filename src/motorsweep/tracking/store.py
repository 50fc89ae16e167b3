"""Where runs are stored: the tracking URI, experiments, and retries for a shared SQLite file.

SQLite is the default store (`<root>/mlflow.db`, artifacts in `<root>/mlartifacts`). Three things make a
shared SQLite file fragile and are handled here:
  1. the first touch of a fresh file creates MLflow's tables with alembic migrations; two processes doing
     it at once fail with "table ... already exists". `configure` serialises that first touch with a file
     lock beside the database and retries.
  2. writers queue on one file lock; a busy moment gives "database is locked". Writes go through
     `retry_locked`.
  3. an exception raised by a signal handler (SIGTERM, Ctrl-C) inside a commit leaves that connection
     holding the write lock; handlers raise through `raise_between_store_calls`, which waits for the
     `store_call` in flight to return.
The file is switched to SQLite's write-ahead log (WAL): one fsync per commit instead of several (a
metrics batch drops from ~30 ms to ~5 ms) and readers such as `mlflow ui` no longer block writers. WAL
needs every process on one machine (not a network file system): set MOTORSWEEP_SQLITE_WAL=0 there, or
better use an `mlflow server`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
import re
import socket
import sqlite3
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import mlflow
from mlflow import MlflowClient

from motorsweep import paths

try:  # POSIX only; elsewhere the first-touch race is left to the retries
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

PARENT_TAG = "mlflow.parentRunId"  # MLflow's own nesting tag: the UI folds children under it

T = TypeVar("T")


def _quiet() -> None:
    """Silence what MLflow prints on every fresh store and every pickled model."""
    for name in ("alembic", "mlflow.store.db.utils", "mlflow.store.db.db_types"):
        logging.getLogger(name).setLevel(logging.WARNING)
    pytorch_log = logging.getLogger("mlflow.pytorch")
    if not any(isinstance(f, _DropPickleNotice) for f in pytorch_log.filters):
        pytorch_log.addFilter(_DropPickleNotice())


class _DropPickleNotice(logging.Filter):
    # We choose pickle on purpose (pt2 needs an input example and tracing); the notice repeats per run.
    def filter(self, record: logging.LogRecord) -> bool:
        return "Pickle or CloudPickle" not in record.getMessage()


def _transient(exc: BaseException) -> bool:
    text = str(exc)
    return "database is locked" in text or "database table is locked" in text


class _StoreCalls:
    """The main thread's store calls in flight, and a signal's exception waiting for them to end."""
    depth = 0
    deferred: BaseException | None = None


def lock_root(tracking_uri: str | None) -> Path:
    """Where a configuration's training lock lives (`locks.lock_path(hash, root)`): the folder of a SQLite
    store, so that processes with other output roots that write to one store still take turns; the
    output root for any other store (the default store's folder is the output root, as before)."""
    db = sqlite_path(str(tracking_uri) if tracking_uri else paths.default_tracking_uri())
    return db.parent if db is not None else paths.home()


@contextlib.contextmanager
def store_call() -> Iterator[None]:
    """Mark a call into MLflow: an exception that a signal handler hands to `raise_between_store_calls`
    meanwhile is raised when the outermost such call returns, not inside it. Raised inside SQLAlchemy's
    commit, it would leave the connection holding SQLite's write lock, and the run's own failure record
    would then wait out the busy timeout (20 s) on every retry."""
    if threading.current_thread() is not threading.main_thread():  # handlers run in the main thread only
        yield
        return
    _StoreCalls.depth += 1
    try:
        yield
    finally:
        _StoreCalls.depth -= 1
        if _StoreCalls.depth == 0 and _StoreCalls.deferred is not None:
            exc, _StoreCalls.deferred = _StoreCalls.deferred, None
            raise exc


def raise_between_store_calls(exc: BaseException) -> None:
    """For a signal handler: raise `exc` now, or, inside a `store_call`, as soon as it returns. A second
    signal while one waits raises at once (a second Ctrl-C is meant to stop a store call that hangs)."""
    if _StoreCalls.depth == 0 or _StoreCalls.deferred is not None:
        _StoreCalls.deferred = None
        raise exc
    _StoreCalls.deferred = exc


def retry_locked(fn: Callable[..., T], *args, attempts: int = 10, also: Callable[[BaseException], bool]
                 | None = None, **kwargs) -> T:
    """Call `fn(*args, **kwargs)` as a `store_call`, retrying with jittered backoff while SQLite reports a
    locked database.

    `also`: an extra predicate for errors worth retrying (e.g. the table-creation race)."""
    delay = 0.05
    for attempt in range(attempts):
        try:
            with store_call():
                return fn(*args, **kwargs)
        except Exception as exc:
            if attempt == attempts - 1 or not (_transient(exc) or (also is not None and also(exc))):
                raise
            time.sleep(delay + random.uniform(0, delay))
            delay = min(2 * delay, 2.0)
    raise AssertionError("unreachable")


def sqlite_path(uri: str) -> Path | None:
    """The database file of a `sqlite:///` URI (absolute), or None for any other store."""
    if not uri.startswith("sqlite:///"):
        return None
    path = uri[len("sqlite:///"):].split("?", 1)[0]
    if path in ("", ":memory:"):
        return None
    return Path(path).resolve()


@contextlib.contextmanager
def _first_touch_lock(db: Path) -> Iterator[None]:
    """Exclusive lock on `<db>.lock` so one process at a time creates or migrates the tables."""
    if fcntl is None:
        yield
        return
    with open(db.with_name(db.name + ".lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _use_wal(db: Path) -> None:
    """Switch the file to WAL journaling (persistent; a no-op once done). Best effort: the switch needs
    the file to itself, and a store that stays in rollback mode still works, only slower."""
    try:
        with contextlib.closing(sqlite3.connect(db, timeout=5)) as con:
            con.execute("PRAGMA journal_mode=WAL")
    except sqlite3.Error as exc:
        log.debug("could not switch %s to WAL: %s", db, exc)


def _check_reachable(uri: str, timeout_s: float = 5.0) -> None:
    """Fail fast on a server that is down (MLflow's own client retries for minutes first)."""
    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout_s).close()
    except urllib.error.HTTPError:
        return  # something answered; MLflow's client will say if it is not an MLflow server
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise ConnectionError(f"MLflow tracking server {uri} is not reachable ({reason})") from exc


def configure(tracking_uri: str | None = None) -> str:
    """Point MLflow at a store and make sure it is usable; returns the URI in use.

    None means `paths.default_tracking_uri()` (SQLite under the output root). A SQLite file is created
    with its tables here, under a lock, so parallel jobs never race on the migrations; an `http(s)://`
    server must answer `/health`, else ConnectionError. Sets MLflow's process-wide tracking URI.
    """
    uri = str(tracking_uri) if tracking_uri else paths.default_tracking_uri()
    _quiet()
    db = sqlite_path(uri)
    if db is not None:
        db.parent.mkdir(parents=True, exist_ok=True)
        with _first_touch_lock(db):
            # Opening the store runs the migrations once; a process that races without our lock
            # (an `mlflow ui` on the same file) shows up as "already exists" and is retried.
            retry_locked(lambda: MlflowClient(uri).search_experiments(max_results=1),
                         also=lambda e: "already exists" in str(e))
            if os.environ.get("MOTORSWEEP_SQLITE_WAL", "1") != "0":
                _use_wal(db)
    elif uri.startswith(("http://", "https://")):
        _check_reachable(uri)
    mlflow.set_tracking_uri(uri)
    return uri


def _artifact_location(name: str) -> str | None:
    """`<db folder>/mlartifacts/<name>` for a SQLite store; None lets a server choose its own."""
    db = sqlite_path(mlflow.get_tracking_uri())
    if db is None:
        return None
    safe = re.sub(r"[^\w.-]+", "_", name).strip("._") or "experiment"
    return (db.parent / "mlartifacts" / safe).as_uri()


def _already_exists(exc: BaseException) -> bool:
    return getattr(exc, "error_code", "") == "RESOURCE_ALREADY_EXISTS" or "UNIQUE constraint" in str(exc)


def ensure_experiment(name: str) -> str:
    """The id of experiment `name`, created if missing (a deleted one is restored). Safe under races:
    a process that loses the creation race re-reads the winner's experiment."""
    client = MlflowClient()

    def once() -> str:
        exp = client.get_experiment_by_name(name)
        if exp is None:
            try:
                return client.create_experiment(name, artifact_location=_artifact_location(name))
            except Exception as exc:
                if not _already_exists(exc):
                    raise
                exp = client.get_experiment_by_name(name)
                if exp is None:
                    raise
        if exp.lifecycle_stage == "deleted":
            client.restore_experiment(exp.experiment_id)
        return exp.experiment_id

    return retry_locked(once)


def hostname() -> str:
    return socket.gethostname()
