"""The Hydra side: one parent run per multirun, created before any job starts.

Jobs find the parent through `parent_run_id(sweep_dir)`: the environment variable the callback sets in
the launching process (inherited by local launchers' workers), else the file it writes in the sweep
folder (seen by jobs on other machines that share it, e.g. SLURM).

The parent is named after the sweep: the `sweep:` key a sweep file sets (`demo`, `benchmarks`, ...), else
the command line's overrides, and tagged `motorsweep.sweep` with that name (what `report --sweep NAME`
and the report's index read). Running a sweep again reopens its earlier parent instead of adding one
(so a rerun that skips every job leaves no empty parent, and every attempt's children sit under one
parent; `motorsweep.attempts` counts): the parent named in the same `hydra.sweep.dir`, else the newest
closed parent of the same name and overrides in the experiment.

Parent status: FINISHED when Hydra reaches `on_multirun_end`, whatever the children did (each child
carries its own status; the parent gets `motorsweep.children.<status>` counts). FAILED when the
launching process exits before that (a job raised, Ctrl-C): an atexit hook. A sweep killed outright
(SIGKILL) leaves it RUNNING; the next sweep on the same host marks it FAILED as stale. Either way a
sweep whose jobs partly failed ends by listing each failed job (its overrides or run name) with its
reason, on stderr and in the parent's `motorsweep.failure` tag.
"""

from __future__ import annotations

import atexit
import os
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from mlflow import MlflowClient
from mlflow.entities import Param, RunTag
from omegaconf import DictConfig, OmegaConf

from motorsweep.record import (
    ATTEMPTS_TAG,
    FAILURE_TAG,
    KIND_TAG,
    OVERRIDES_TAG,
    PARENT_KIND,
    SWEEP_DIR_TAG,
    SWEEP_TAG,
    children_tag,
)
from motorsweep.tracking.runs import _search, _truncate, default_tags, mark_stale
from motorsweep.tracking.store import PARENT_TAG, configure, ensure_experiment, retry_locked

PARENT_ENV = "MOTORSWEEP_PARENT_RUN_ID"
SWEEP_ENV = "MOTORSWEEP_SWEEP"  # the parent's name, for the jobs' `motorsweep.sweep` tag
PARENT_FILE = "mlflow_parent_run_id"
MAX_NAME = 250  # a parent named by a long command line keeps its first characters
_LAST_FAILURES: list[str] = []  # what the last sweep closed in this process listed as failed


def last_sweep_failures() -> list[str]:
    """The failed jobs the last sweep that ended in this process listed (the entry point exits 1 then)."""
    return list(_LAST_FAILURES)


def parent_run_id(sweep_dir: str | Path | None = None) -> str | None:
    """The sweep's parent run id: `$MOTORSWEEP_PARENT_RUN_ID`, else `<sweep_dir>/mlflow_parent_run_id`,
    else None (a single run, no parent)."""
    env = os.environ.get(PARENT_ENV, "").strip()
    if env:
        return env
    if sweep_dir is None:
        return None
    try:
        return (Path(sweep_dir) / PARENT_FILE).read_text().strip() or None
    except (FileNotFoundError, NotADirectoryError):
        return None


def current_sweep() -> str | None:
    """The name of the sweep this process's jobs belong to (`$MOTORSWEEP_SWEEP`, set by the callback and
    inherited by local launchers' workers), or None."""
    return os.environ.get(SWEEP_ENV, "").strip() or None


class SweepCallback(Callback):
    """Hydra callback: `hydra.callbacks.mlflow_sweep: {_target_: motorsweep.tracking.SweepCallback,
    tracking_uri: ..., experiment: ..., sweep_name: ...}` (tracking_uri null: the default store;
    sweep_name null: the config's `sweep` key, else the command line's overrides, else the last two
    parts of `hydra.sweep.dir`, e.g. `2026-12-12/12-35-42`).

    Any failure while setting up raises SystemExit(1): Hydra turns an Exception from a callback into a
    warning and would start every job against a broken store."""

    def __init__(self, tracking_uri: str | None = None, experiment: str = "motorsweep",
                 sweep_name: str | None = None) -> None:
        self.tracking_uri = tracking_uri
        self.experiment = experiment
        self.sweep_name = sweep_name
        self.run_id: str | None = None
        self._uri: str | None = None
        self._pid = os.getpid()
        self._started_ms = 0
        self._jobs: list[list[str]] = []  # overrides of each job that ended in this process
        self._failed: list[tuple[list[str], str]] = []  # (overrides, reason) of those that failed

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            self._open(config)
        except Exception as exc:
            if self.run_id is not None:  # created but not announced: close it rather than leave it RUNNING
                try:
                    self._close("FAILED", f"sweep set-up failed: {type(exc).__name__}")
                except Exception:
                    pass
            where = self.tracking_uri or "(default SQLite store)"
            print(f"motorsweep: MLflow tracking could not be set up, so no job was started.\n"
                  f"  tracking_uri={where} experiment={self.experiment}\n"
                  f"  {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(2) from exc  # a store the sweep cannot use: the user's to fix, as at start-up

    def _open(self, config: DictConfig) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        self._uri = configure(self.tracking_uri)
        experiment_id = ensure_experiment(self.experiment)
        client = MlflowClient(self._uri)
        # A sweep killed outright on this host left its parent RUNNING; close it now.
        mark_stale(_search(client, [experiment_id], f"tags.`{KIND_TAG}` = '{PARENT_KIND}' and "
                                                    "attributes.status = 'RUNNING'"), stale_after_s=None)
        overrides = " ".join(OmegaConf.select(config, "hydra.overrides.task", default=None) or [])
        name = sweep_name(config, self.sweep_name, overrides, sweep_dir)
        tags = {**default_tags(), KIND_TAG: PARENT_KIND, SWEEP_TAG: name, SWEEP_DIR_TAG: str(sweep_dir),
                OVERRIDES_TAG: _truncate(overrides, 8000)}
        self._started_ms = int(time.time() * 1000)
        earlier = (self._earlier_parent(client, sweep_dir, experiment_id)
                   or self._same_sweep(client, experiment_id, name, tags[OVERRIDES_TAG]))
        if earlier is None:
            run = retry_locked(client.create_run, experiment_id, tags={**tags, ATTEMPTS_TAG: "1"},
                               run_name=f"sweep {name}")
            self.run_id = run.info.run_id
            overrides_param = Param("overrides", _truncate(overrides, 6000))
            retry_locked(client.log_batch, self.run_id, params=[overrides_param])
        else:  # params are write-once, so a rerun's overrides only update the tag
            self.run_id = earlier.info.run_id
            attempts = int(earlier.data.tags.get(ATTEMPTS_TAG, "1")) + 1
            if FAILURE_TAG in earlier.data.tags:
                retry_locked(client.delete_tag, self.run_id, FAILURE_TAG)
            retry_locked(client.log_batch, self.run_id,
                         tags=[RunTag(k, v) for k, v in {**tags, ATTEMPTS_TAG: str(attempts)}.items()])
            retry_locked(client.update_run, self.run_id, status="RUNNING")
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / PARENT_FILE).write_text(self.run_id + "\n")
        os.environ[PARENT_ENV] = self.run_id
        os.environ[SWEEP_ENV] = name
        self._pid = os.getpid()
        atexit.register(self._close_at_exit)

    @staticmethod
    def _earlier_parent(client: MlflowClient, sweep_dir: Path, experiment_id: str):
        """The parent run an earlier attempt recorded in this sweep folder, if it is still in the store."""
        try:
            run_id = (sweep_dir / PARENT_FILE).read_text().strip()
            run = client.get_run(run_id)
        except Exception:  # no file, or a run this store does not have (another store, deleted)
            return None
        ours = run.info.experiment_id == experiment_id and run.info.lifecycle_stage == "active"
        return run if ours and run.data.tags.get(KIND_TAG) == PARENT_KIND else None

    @staticmethod
    def _same_sweep(client: MlflowClient, experiment_id: str, name: str, overrides: str):
        """The newest parent of an earlier run of this sweep (same name and overrides) that is not
        running (a RUNNING one left after `mark_stale` belongs to a live sweep), or None."""
        if "'" in name:
            return None
        query = f"tags.`{KIND_TAG}` = '{PARENT_KIND}' and tags.`{SWEEP_TAG}` = '{name}'"
        found = _search(client, [experiment_id], query)
        for run in found:  # newest first
            if run.info.status != "RUNNING" and run.data.tags.get(OVERRIDES_TAG, "") == overrides:
                return run
        return None

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        """Remember a failed job (it raised, or its result says "failed") for the list at the end.
        Called in the process that ran the job: here for the basic launcher; other launchers' jobs
        are found through their runs in the store instead."""
        overrides = list(job_return.overrides or [])
        self._jobs.append(overrides)
        value = job_return._return_value
        if job_return.status == JobStatus.FAILED:
            self._failed.append((overrides, f"{type(value).__name__}: {value}"))
        elif isinstance(value, dict) and value.get("status") == "failed":
            self._failed.append((overrides, str(value.get("reason") or "failed")))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._close("FINISHED")

    def _close_at_exit(self) -> None:
        if os.getpid() != self._pid:  # a forked worker inherited the hook; the sweep is not over
            return
        try:
            self._close("FAILED", "sweep stopped before all jobs returned")
        except Exception:
            pass  # interpreter shutdown; the next sweep marks the parent stale

    def _failures(self, children) -> list[str]:
        """Every failed job of this attempt with its reason: those this process saw end (named by the
        overrides that vary between the jobs), else the FAILED child runs started since the attempt
        began (jobs run by another launcher's workers)."""
        if self._failed:
            shared = set.intersection(*(set(o) for o in self._jobs)) if len(self._jobs) > 1 else set()
            return [f"{' '.join(o for o in overrides if o not in shared) or ' '.join(overrides)}: {why}"
                    for overrides, why in self._failed]
        return [f"{r.info.run_name}: {r.data.tags.get(FAILURE_TAG) or 'no reason recorded'}"
                for r in children
                if r.info.status == "FAILED" and (r.info.start_time or 0) >= self._started_ms]

    def _close(self, status: str, reason: str | None = None) -> None:
        if self.run_id is None:
            return
        run_id, self.run_id = self.run_id, None
        atexit.unregister(self._close_at_exit)
        if os.environ.get(PARENT_ENV) == run_id:
            del os.environ[PARENT_ENV]
            os.environ.pop(SWEEP_ENV, None)
        client = MlflowClient(self._uri)  # a job may have pointed MLflow elsewhere meanwhile
        experiment_id = client.get_run(run_id).info.experiment_id
        children = _search(client, [experiment_id], f"tags.`{PARENT_TAG}` = '{run_id}'")
        counts = Counter(r.info.status.lower() for r in children)
        statuses = {"finished", "failed", "killed", "running", *counts}  # zeros too: a rerun overwrites
        tags = [RunTag(children_tag(s), str(counts[s])) for s in sorted(statuses)]
        failures = self._failures(children)
        _LAST_FAILURES[:] = failures
        if failures:
            n, total = len(failures), len(self._jobs)
            counted = f"{n} of {total} jobs" if total else f"{n} job{'s' * (n > 1)}"
            listing = f"{counted} failed:\n" + "\n".join(f"  {f}" for f in failures)
            print(f"motorsweep: sweep {run_id}: {listing}", file=sys.stderr, flush=True)
            reason = listing
        if reason:
            tags.append(RunTag(FAILURE_TAG, _truncate(reason, 5000)))
        retry_locked(client.log_batch, run_id, tags=tags)
        retry_locked(client.set_terminated, run_id, status)


def sweep_name(config: DictConfig, given: str | None, overrides: str, sweep_dir: Path) -> str:
    """The parent run's name: `given` (the callback's sweep_name), else the config's `sweep` (set by a
    sweep file), else the command line's overrides (cut to MAX_NAME characters), else the sweep folder."""
    name = given or OmegaConf.select(config, "sweep", default=None) or overrides
    return _truncate(str(name), MAX_NAME) if name else f"{sweep_dir.parent.name}/{sweep_dir.name}"
