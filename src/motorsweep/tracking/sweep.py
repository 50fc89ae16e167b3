"""The Hydra side: one parent run per multirun, created before any job starts.

Jobs find the parent through `parent_run_id(sweep_dir)`: the environment variable the callback sets in
the launching process (inherited by local launchers' workers), else the file it writes in the sweep
folder (seen by jobs on other machines that share it, e.g. SLURM).

Running a sweep again into the same `hydra.sweep.dir` (to finish an interrupted one) reopens the parent
named in that folder, so every attempt's children sit under one parent; `motorsweep.attempts` counts.

Parent status: FINISHED when Hydra reaches `on_multirun_end`, whatever the children did (each child
carries its own status; the parent gets `motorsweep.children.<status>` counts). FAILED when the
launching process exits before that (a job raised, Ctrl-C): an atexit hook. A sweep killed outright
(SIGKILL) leaves it RUNNING; the next sweep on the same host marks it FAILED as stale.
"""

from __future__ import annotations

import atexit
import os
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from mlflow import MlflowClient
from mlflow.entities import Param, RunTag
from omegaconf import DictConfig, OmegaConf

from motorsweep.tracking.runs import _search, _truncate, default_tags, mark_stale
from motorsweep.tracking.store import (
    FAILURE_TAG,
    KIND_TAG,
    PARENT_TAG,
    SWEEP_TAG,
    configure,
    ensure_experiment,
    retry_locked,
)

PARENT_ENV = "MOTORSWEEP_PARENT_RUN_ID"
PARENT_FILE = "mlflow_parent_run_id"
ATTEMPTS_TAG = "motorsweep.attempts"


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


class SweepCallback(Callback):
    """Hydra callback: `hydra.callbacks.mlflow_sweep: {_target_: motorsweep.tracking.SweepCallback,
    tracking_uri: ..., experiment: ..., sweep_name: ...}` (tracking_uri null: the default store;
    sweep_name null: the last two parts of `hydra.sweep.dir`, e.g. `2026-12-12/12-35-42`).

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
            raise SystemExit(1) from exc

    def _open(self, config: DictConfig) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir)).resolve()
        self._uri = configure(self.tracking_uri)
        experiment_id = ensure_experiment(self.experiment)
        client = MlflowClient(self._uri)
        # A sweep killed outright on this host left its parent RUNNING; close it now.
        mark_stale(_search(client, [experiment_id], f"tags.`{KIND_TAG}` = 'parent' and "
                                                    "attributes.status = 'RUNNING'"), stale_after_s=None)
        overrides = " ".join(OmegaConf.select(config, "hydra.overrides.task", default=None) or [])
        name = self.sweep_name or f"{sweep_dir.parent.name}/{sweep_dir.name}"
        tags = {**default_tags(), KIND_TAG: "parent", SWEEP_TAG: name, "motorsweep.sweep_dir": str(sweep_dir),
                "motorsweep.overrides": _truncate(overrides, 8000)}
        earlier = self._earlier_parent(client, sweep_dir, experiment_id)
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
        return run if ours and run.data.tags.get(KIND_TAG) == "parent" else None

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        self._close("FINISHED")

    def _close_at_exit(self) -> None:
        if os.getpid() != self._pid:  # a forked worker inherited the hook; the sweep is not over
            return
        try:
            self._close("FAILED", "sweep stopped before all jobs returned")
        except Exception:
            pass  # interpreter shutdown; the next sweep marks the parent stale

    def _close(self, status: str, reason: str | None = None) -> None:
        if self.run_id is None:
            return
        run_id, self.run_id = self.run_id, None
        atexit.unregister(self._close_at_exit)
        if os.environ.get(PARENT_ENV) == run_id:
            del os.environ[PARENT_ENV]
        client = MlflowClient(self._uri)  # a job may have pointed MLflow elsewhere meanwhile
        experiment_id = client.get_run(run_id).info.experiment_id
        children = _search(client, [experiment_id], f"tags.`{PARENT_TAG}` = '{run_id}'")
        counts = Counter(r.info.status.lower() for r in children)
        statuses = {"finished", "failed", "killed", "running", *counts}  # zeros too: a rerun overwrites
        tags = [RunTag(f"motorsweep.children.{s}", str(counts[s])) for s in sorted(statuses)]
        if reason:
            tags.append(RunTag(FAILURE_TAG, reason))
        retry_locked(client.log_batch, run_id, tags=tags)
        retry_locked(client.set_terminated, run_id, status)
