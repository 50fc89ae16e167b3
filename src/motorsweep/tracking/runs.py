"""One job's MLflow run (`RunLogger`), resume look-ups (`previous_runs`) and the read path for reports.

Runs are written through `MlflowClient` with explicit run ids rather than MLflow's process-global
"active run", so a job's logging never depends on hidden state.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import os
import re
import sqlite3
import subprocess
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
from mlflow import MlflowClient
from mlflow.entities import Metric, Param, Run, RunTag
from mlflow.exceptions import MlflowException
from mlflow.utils.validation import (
    MAX_METRICS_PER_BATCH,
    MAX_PARAM_VAL_LENGTH,
    MAX_PARAMS_TAGS_PER_BATCH,
    MAX_TAG_VAL_LENGTH,
)

from motorsweep import __version__
from motorsweep.record import (
    CONFIG_HASH_TAG,
    FAILURE_TAG,
    GIT_TAG,
    HEARTBEAT_TAG,
    HOST_TAG,
    KIND_TAG,
    PARENT_KIND,
    PID_TAG,
    VERSION_TAG,
)
from motorsweep.tracking.store import PARENT_TAG, hostname, retry_locked, sqlite_path, store_call

log = logging.getLogger(__name__)

TRUNCATED = "...[truncated]"
STALE_REASON = "stale: left running by a process that died"
# A RUNNING run recorded on another host counts as dead after this long without a heartbeat.
STALE_AFTER_S = 2 * 3600.0
HEARTBEAT_EVERY_S = 60.0  # the heartbeat tag rides on a metrics batch at most this often (it costs a write)


def _truncate(value: str, limit: int) -> str:
    return value if len(value) <= limit else value[: limit - len(TRUNCATED)] + TRUNCATED


def _param_str(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        try:
            return json.dumps(list(value), default=str)
        except (TypeError, ValueError):
            return str(value)
    return str(value)


def flatten_config(cfg: Mapping | Any, sep: str = ".") -> dict[str, str]:
    """Nested mapping (dict, DictConfig resolved, or dataclass) -> {"a.b.c": "value"}.

    Scalars become `str(value)`, lists become JSON (`[64, 64]`), an empty mapping becomes `{}`."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, (DictConfig, ListConfig)):
            cfg = OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    out: dict[str, str] = {}

    def walk(node: Any, key: str) -> None:
        if dataclasses.is_dataclass(node) and not isinstance(node, type):
            node = dataclasses.asdict(node)
        if isinstance(node, Mapping):
            if not node and key:
                out[key] = "{}"
            for k, v in node.items():
                walk(v, f"{key}{sep}{k}" if key else str(k))
        else:
            out[key] = _param_str(node)

    walk(cfg, "")
    return out


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """HEAD of the git checkout this package is imported from; None when not in git (or no git)."""
    try:
        result = subprocess.run(["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = result.stdout.strip()
    return commit if result.returncode == 0 and commit else None


# What the MLflow UI's Source column shows for every motorsweep run (with the git commit beside it).
SOURCE_NAME = "python -m motorsweep"

# The few configuration keys the runs table shows as params (the whole config is the config.json
# artifact, and the motorsweep.* tags carry model, window, loss, dataset, target and seed).
KEY_PARAMS = (
    "model.name", "window", "target", "loss.name", "dataset.name", "seed", "mode", "init_from",
    "trainer.optimizer", "trainer.lr", "trainer.batch_size", "trainer.epochs", "trainer.windows_per_epoch",
    "trainer.lr_schedule", "eval.max_experiments",
)


def key_params(cfg: Mapping) -> dict[str, str]:
    """The run's meaningful hyperparameters (KEY_PARAMS) as flat params, keys that are absent left out.

    The runs table stays readable (15 columns rather than ~140); `config.json` holds everything."""
    flat = flatten_config(cfg)
    return {k: flat[k] for k in KEY_PARAMS if k in flat}


def default_tags() -> dict[str, str]:
    """Tags every motorsweep run carries: who records it (host, pid: for stale detection), the code
    (`mlflow.source.*`, read by the MLflow UI's Source column)."""
    tags = {HOST_TAG: hostname(), PID_TAG: str(os.getpid()), VERSION_TAG: __version__,
            "mlflow.source.name": SOURCE_NAME, "mlflow.source.type": "LOCAL"}
    commit = git_commit()
    if commit:
        tags[GIT_TAG] = commit
        tags["mlflow.source.git.commit"] = commit  # shown by the MLflow UI
    return tags


def failure_summary(exc: BaseException) -> str:
    """`ValueError: first line of the message` (what lands in the `motorsweep.failure` tag)."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def download(run_id: str, path: str, dst_path: str | Path | None = None, artifact_uri: str | None = None
             ) -> Path:
    """Fetch artifact `path` (a file or folder) of a run; returns its local path. `artifact_uri`: the
    run's artifact root when known (a `runs_frame` row has it), which spares a look-up in the store."""
    if dst_path is not None:
        Path(dst_path).mkdir(parents=True, exist_ok=True)
    dst = str(dst_path) if dst_path else None
    if artifact_uri:
        local = mlflow.artifacts.download_artifacts(artifact_uri=f"{artifact_uri.rstrip('/')}/{path}",
                                                    dst_path=dst)
    else:
        local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=path, dst_path=dst)
    return Path(local)


def load_model(run_id: str, name: str = "model", map_location: Any = None):
    """The torch module a run stored with `RunLogger.log_model(model, name)`, via mlflow.pytorch.

    The model's classes must be importable (pickle format). `map_location` goes to `torch.load`."""
    import mlflow.pytorch

    kwargs = {} if map_location is None else {"map_location": map_location}
    return mlflow.pytorch.load_model(f"runs:/{run_id}/{name}", **kwargs)


class RunLogger:
    """Context manager for one job's run: `with RunLogger(exp_id, "lstm-w100-i_d-mse-s0", tags) as run:`.

    Entering creates the run (a child of `parent_run_id` when given) with `default_tags()` added; leaving
    ends it FINISHED, or FAILED with tag `motorsweep.failure` = the exception's one-line summary when an
    exception escapes (KILLED for KeyboardInterrupt / SystemExit); the exception is re-raised.
    """

    def __init__(self, experiment_id: str, run_name: str, tags: Mapping[str, Any] | None = None,
                 parent_run_id: str | None = None) -> None:
        self.experiment_id = str(experiment_id)
        self.run_name = run_name
        self.tags = dict(tags or {})
        self.parent_run_id = parent_run_id
        self.run_id: str | None = None
        self._client = MlflowClient()
        self._ended = False
        self._last_beat = 0.0

    # -- lifecycle
    def __enter__(self) -> RunLogger:
        tags = {**default_tags(), **{k: _truncate(str(v), MAX_TAG_VAL_LENGTH) for k, v in self.tags.items()}}
        if self.parent_run_id:
            tags[PARENT_TAG] = self.parent_run_id
        run = retry_locked(self._client.create_run, self.experiment_id, tags=tags, run_name=self.run_name)
        self.run_id = run.info.run_id
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self._ended or self.run_id is None:
            return False
        if exc is None:
            self._terminate("FINISHED")
        else:
            try:
                self.fail(failure_summary(exc), status="FAILED" if isinstance(exc, Exception) else "KILLED")
            except Exception:  # never hide the job's own error behind a tracking error
                log.exception("could not mark MLflow run %s failed", self.run_id)
        return False

    def _terminate(self, status: str) -> None:
        retry_locked(self._client.set_terminated, self.run_id, status)
        self._ended = True

    def fail(self, reason: str, status: str = "FAILED") -> None:
        """End the run now as FAILED with tag `motorsweep.failure = reason` (the context exit keeps it)."""
        self.set_tags({FAILURE_TAG: reason})
        self._terminate(status)

    # -- logging
    def set_tags(self, tags: Mapping[str, Any]) -> None:
        items = [RunTag(k, _truncate(str(v), MAX_TAG_VAL_LENGTH)) for k, v in tags.items()]
        for i in range(0, len(items), MAX_PARAMS_TAGS_PER_BATCH):
            retry_locked(self._client.log_batch, self.run_id, tags=items[i:i + MAX_PARAMS_TAGS_PER_BATCH])

    def log_params(self, flat: Mapping[str, Any]) -> None:
        """Params from a flat mapping (see `flatten_config`), 100 per call; long values end in
        `...[truncated]`. MLflow params are write-once: a changed value for a logged key raises."""
        items = [Param(str(k), _truncate(str(v), MAX_PARAM_VAL_LENGTH)) for k, v in flat.items()]
        for i in range(0, len(items), MAX_PARAMS_TAGS_PER_BATCH):
            retry_locked(self._client.log_batch, self.run_id, params=items[i:i + MAX_PARAMS_TAGS_PER_BATCH])

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """All metrics in one `log_batch` call at `step` (e.g. the epoch; default 0). At most once a
        minute the batch also carries the heartbeat tag that tells other hosts this run is alive."""
        now = time.time()
        items = [Metric(k, float(v), int(now * 1000), int(step or 0)) for k, v in metrics.items()]
        beat = []
        if now - self._last_beat >= HEARTBEAT_EVERY_S:
            beat, self._last_beat = [RunTag(HEARTBEAT_TAG, str(int(now)))], now
        for i in range(0, max(len(items), 1), MAX_METRICS_PER_BATCH):
            retry_locked(self._client.log_batch, self.run_id, metrics=items[i:i + MAX_METRICS_PER_BATCH],
                         tags=beat if i == 0 else ())

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """Copy a local file (or folder) into the run's artifacts, under `artifact_path` if given."""
        path = Path(path)
        with store_call():
            if path.is_dir():
                self._client.log_artifacts(self.run_id, str(path), artifact_path)
            else:
                self._client.log_artifact(self.run_id, str(path), artifact_path)

    def log_dict(self, obj: Mapping[str, Any], file_name: str) -> None:
        """A JSON (`.json`) or YAML (`.yaml`) artifact from a plain mapping."""
        with store_call():
            self._client.log_dict(self.run_id, dict(obj), file_name)

    def log_text(self, text: str, file_name: str) -> None:
        with store_call():
            self._client.log_text(self.run_id, text, file_name)

    def log_figure(self, fig, file_name: str) -> None:
        """A matplotlib figure as an image artifact (`.png`, `.svg`, ...)."""
        with store_call():
            self._client.log_figure(self.run_id, fig, file_name)

    def log_model(self, model, name: str = "model", **kwargs) -> str:
        """Store a torch module with `mlflow.pytorch.log_model` (an MLflow 3 "logged model" linked to this
        run); returns `runs:/<run_id>/<name>`, which `load_model(run_id, name)` and
        `mlflow.pytorch.load_model` read. Pickle format (needs the model's classes importable when
        loading); `kwargs` go to mlflow.pytorch.log_model."""
        import mlflow.pytorch
        import torch

        # MLflow files a logged model under the *fluent* current experiment, not the run's one.
        mlflow.set_experiment(experiment_id=self.experiment_id)
        kwargs.setdefault("serialization_format", "pickle")  # pt2 needs an input example and tracing
        kwargs.setdefault("pip_requirements", [f"torch=={torch.__version__.split('+')[0]}"])  # skip inference
        with store_call():
            mlflow.pytorch.log_model(model, name=name, run_id=self.run_id, **kwargs)
        return f"runs:/{self.run_id}/{name}"

    download = staticmethod(download)


DATA_CONTEXT_TAG = "mlflow.data.context"  # MLflow's own input tag: train / val / test in the UI


def log_dataset_input(run: RunLogger, ds: Any, contexts: tuple[str, ...] = ("train", "val", "test")) -> None:
    """Record a stored dataset as the run's inputs (the MLflow UI's Dataset column), one per split that
    has experiments: name `<dataset>-<split>`, digest = the dataset's hash (12 hex), source = its folder,
    context = the split. MLflow keeps one context per (name, digest) in a run, hence a name per split.

    ds: a `motorsweep.data.StoredDataset` (`.manifest["name"]`, `.hash`, `.path`, `.experiment_ids`)."""
    from mlflow.data.dataset_source_registry import resolve_dataset_source
    from mlflow.data.meta_dataset import MetaDataset
    from mlflow.entities import DatasetInput, InputTag

    with warnings.catch_warnings():  # "can be interpreted in multiple ways": both are the local folder
        warnings.simplefilter("ignore", UserWarning)
        source = resolve_dataset_source(str(ds.path))
    inputs = []
    for split in contexts:
        if not ds.experiment_ids(split):
            continue
        entity = MetaDataset(source, name=f"{ds.manifest['name']}-{split}", digest=ds.hash[:12])
        inputs.append(DatasetInput(entity._to_mlflow_entity(), tags=[InputTag(DATA_CONTEXT_TAG, split)]))
    if inputs:
        # Parallel jobs logging the same new dataset race on its row in the store: the loser's insert
        # fails on the unique key, and its retry finds the row the winner wrote.
        retry_locked(run._client.log_inputs, run.run_id, datasets=inputs, also=_duplicate_dataset)


def _duplicate_dataset(exc: BaseException) -> bool:
    text = str(exc)
    return "dataset_pk" in text or ("UNIQUE constraint failed" in text and "datasets" in text)


def log_torch_model(run: RunLogger, model: Any, spec: Mapping[str, Any], example: Any) -> str:
    """The trained module as an MLflow model `model` of the run (the UI's Models column; loads with
    `mlflow.pytorch.load_model("runs:/<run id>/model")`), with a signature and an input example.

    model: a torch module (a CPU copy is stored, so it loads anywhere); spec: the model's spec dict,
    stored with it as metadata; example: float32 array (B, C_in, W) of normalised inputs. About a
    second on CPU (pickle, MLmodel and requirement files, the signature from one forward pass)."""
    import copy

    t0 = time.perf_counter()
    import numpy as np
    import torch
    from mlflow.models import infer_signature

    cpu = copy.deepcopy(model).cpu().eval()
    example = np.ascontiguousarray(example, dtype=np.float32)
    with torch.no_grad():
        output = cpu(torch.from_numpy(example)).numpy()
    metadata = {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in spec.items()}
    uri = run.log_model(cpu, "model", signature=infer_signature(example, output), input_example=example,
                        metadata=metadata)
    run.log_metrics({"cost/log_model_s": time.perf_counter() - t0})
    return uri


def register_best(run_id: str, name: str, alias: str = "best", description: str = "") -> str:
    """Register the MLflow model `model` of run `run_id` as a version of registered model `name` and
    point `alias` at it; returns the version. A version of `name` from that run already there is reused
    (rerunning registers nothing new). Load it with `mlflow.pytorch.load_model(f"models:/{name}@{alias}")`.
    Raises ValueError when the run has no MLflow model (runs logged before motorsweep logged them)."""
    client = MlflowClient()
    try:
        client.get_registered_model(name)
    except Exception:  # RESOURCE_DOES_NOT_EXIST
        retry_locked(client.create_registered_model, name, description=description or None)
    existing = [v for v in client.search_model_versions(f"name = '{name}'") if v.run_id == run_id]
    if existing:
        version = existing[0].version
    else:
        outputs = client.get_run(run_id).outputs
        model_ids = [o.model_id for o in (outputs.model_outputs if outputs else [])]
        if not model_ids:
            raise ValueError(f"run {run_id} has no MLflow model (an older run: only model/state_dict.pt)")
        mv = retry_locked(client.create_model_version, name, f"models:/{model_ids[0]}", run_id=run_id,
                          description=description or None)
        version = mv.version
    retry_locked(client.set_registered_model_alias, name, alias, version)
    return str(version)


# -- resume


def _search(client: MlflowClient, experiment_ids: list[str], filter_string: str = "") -> list[Run]:
    runs: list[Run] = []
    token = None
    while True:
        page = client.search_runs(experiment_ids, filter_string, max_results=1000, page_token=token,
                                  order_by=["attributes.start_time DESC"])
        runs.extend(page)
        token = page.token
        if not token:
            return runs


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    try:  # a killed child nobody reaped yet is a zombie: dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def is_stale(run: Run, stale_after_s: float | None = STALE_AFTER_S) -> bool:
    """True for a RUNNING run whose recording process is gone.

    Same host (tag `motorsweep.host`): the pid in `motorsweep.pid` no longer runs. Another host: no
    start or heartbeat for `stale_after_s` seconds (None: never judge another host's runs)."""
    if run.info.status != "RUNNING":
        return False
    tags = run.data.tags
    pid = tags.get(PID_TAG, "")
    if tags.get(HOST_TAG) == hostname() and pid.isdigit():
        return not _pid_alive(int(pid))
    if stale_after_s is None:
        return False
    beat_s = float(tags.get(HEARTBEAT_TAG, 0) or 0)
    last_s = max((run.info.start_time or 0) / 1000.0, beat_s)
    return time.time() - last_s > stale_after_s


def mark_stale(runs: list[Run], stale_after_s: float | None = STALE_AFTER_S) -> list[str]:
    """Mark the stale ones among `runs` FAILED with `motorsweep.failure = STALE_REASON`; their ids."""
    client = MlflowClient()
    marked = []
    for run in runs:
        if is_stale(run, stale_after_s):
            retry_locked(client.set_tag, run.info.run_id, FAILURE_TAG, STALE_REASON)
            retry_locked(client.set_terminated, run.info.run_id, "FAILED")
            marked.append(run.info.run_id)
    return marked


def previous_runs(experiment_id: str, config_hash: str, stale_after_s: float | None = STALE_AFTER_S
                  ) -> Run | None:
    """The latest FINISHED run tagged `motorsweep.config_hash = config_hash`, or None.

    On the way, runs of that hash left RUNNING by a dead process are marked FAILED (see `is_stale`);
    a RUNNING run that is still alive is left alone and does not count as finished."""
    if "'" in config_hash:
        raise ValueError(f"config hash must not contain quotes: {config_hash!r}")
    runs = _search(MlflowClient(), [str(experiment_id)], f"tags.`{CONFIG_HASH_TAG}` = '{config_hash}'")
    mark_stale(runs, stale_after_s)
    finished = [r for r in runs if r.info.status == "FINISHED"]
    return finished[0] if finished else None  # newest first


# -- read path for reports


def _experiment_id(experiment: str, client: MlflowClient) -> str:
    exp = client.get_experiment_by_name(experiment)
    if exp is not None:
        return exp.experiment_id
    return client.get_experiment(experiment).experiment_id  # raises naming it when unknown


# A filter the SQLite path answers itself: tag equalities joined by "and" (what the report sends).
_TAG_EQ = r"tags\.`([^`]+)`\s*=\s*'([^']*)'"
_TAG_EQS = re.compile(rf"\s*{_TAG_EQ}(\s+and\s+{_TAG_EQ})*\s*", re.IGNORECASE)
_RUN_FIELDS = ("run_id", "run_name", "status", "start_time", "end_time", "artifact_uri")


def _tag_equalities(filter_string: str) -> list[tuple[str, str]] | None:
    """"tags.`a` = 'x' and tags.`b` = 'y'" -> [("a", "x"), ("b", "y")]; None for any other clause."""
    if not filter_string:
        return []
    if not _TAG_EQS.fullmatch(filter_string):
        return None
    return re.findall(_TAG_EQ, filter_string)


def _sqlite_runs(db: Path, experiment: str, equalities: list[tuple[str, str]]) -> list[dict[str, Any]] | None:
    """The active runs of one experiment (name or id) in MLflow's SQLite schema, in a few queries (runs,
    tags, params, latest metrics): the rows `search_runs` gives, newest first, ties by run id, without
    importing MLflow's SQLAlchemy store (~1.4 s) or building an ORM object per value (~2.5 s on 1,000 runs
    of 60 params). None when the file does not look like the schema read here (the caller asks MLflow)."""
    try:
        with contextlib.closing(sqlite3.connect(f"{db.as_uri()}?mode=rw", uri=True, timeout=30)) as con:
            ids = con.execute("SELECT experiment_id FROM experiments WHERE name = ?",
                              (experiment,)).fetchall()
            if not ids and experiment.isdigit():
                ids = con.execute("SELECT experiment_id FROM experiments WHERE experiment_id = ?",
                                  (int(experiment),)).fetchall()
            if len(ids) != 1:
                return None  # unknown (MLflow says so in its words), or one name in several workspaces
            where = "r.experiment_id = ? AND r.lifecycle_stage = 'active'"
            args: list[Any] = [ids[0][0]]
            for key, value in equalities:
                where += " AND r.run_uuid IN (SELECT run_uuid FROM tags WHERE key = ? AND value = ?)"
                args += [key, value]
            runs = con.execute(
                "SELECT r.run_uuid, r.name, r.status, r.start_time, r.end_time, r.artifact_uri FROM runs r "
                f"WHERE {where} ORDER BY r.start_time IS NULL, r.start_time DESC, r.run_uuid", args)
            rows = {run[0]: {**dict(zip(_RUN_FIELDS, run, strict=True)), "tags": {}, "params": {},
                             "metrics": {}} for run in runs}
            for table in ("tags", "params"):
                for rid, key, value in con.execute(
                        f"SELECT t.run_uuid, t.key, t.value FROM {table} t "
                        f"JOIN runs r ON r.run_uuid = t.run_uuid WHERE {where}", args):
                    rows[rid][table][key] = value
            for rid, key, value, is_nan in con.execute(
                    "SELECT m.run_uuid, m.key, m.value, m.is_nan FROM latest_metrics m "
                    f"JOIN runs r ON r.run_uuid = m.run_uuid WHERE {where}", args):
                rows[rid]["metrics"][key] = float("nan") if is_nan else float(value)
    except sqlite3.Error as exc:  # no such table or column: an empty or older file
        log.debug("direct read of %s failed (%s); using search_runs", db, exc)
        return None
    for row in rows.values():  # as MLflow does: a run without a name takes its runName tag
        if not row["run_name"]:
            row["run_name"] = row["tags"].get("mlflow.runName", row["run_name"])
    return list(rows.values())


def _search_rows(uri: str, experiment: str, filter_string: str) -> list[dict[str, Any]]:
    client = MlflowClient(uri)
    return [{
        "run_id": run.info.run_id, "run_name": run.info.run_name, "status": run.info.status,
        "start_time": run.info.start_time, "end_time": run.info.end_time,
        "artifact_uri": run.info.artifact_uri, "tags": dict(run.data.tags), "params": dict(run.data.params),
        "metrics": dict(run.data.metrics),
    } for run in _search(client, [_experiment_id(experiment, client)], filter_string)]


def runs_frame(experiment: str, parent_run_id: str | None = None, filter_string: str | None = None,
               include_parents: bool = False, tracking_uri: str | None = None, direct: bool = True
               ) -> list[dict[str, Any]]:
    """Runs of an experiment (name or id) as plain dicts, newest first: `{run_id, run_name, status,
    start_time, end_time (ms), artifact_uri, parent_run_id, tags, params, metrics}`.

    `parent_run_id`: only that sweep's children. `filter_string`: MLflow search syntax, e.g.
    "tags.`motorsweep.model` = 'lstm'". Sweep parent runs are left out unless `include_parents`.
    `tracking_uri`: the store to read (default: MLflow's current one). `direct`: on a SQLite store, with no
    filter or only tag equalities, read MLflow's tables with a few SQL queries (the same rows, without
    MLflow's ORM: ~0.2 s instead of ~4 s for 1,000 runs); else, and with direct=False, `search_runs`.
    `pandas.json_normalize(rows)` gives a flat table."""
    uri = tracking_uri or mlflow.get_tracking_uri()
    clauses = [f"tags.`{PARENT_TAG}` = '{parent_run_id}'"] if parent_run_id else []
    if filter_string:
        clauses.append(filter_string)
    where = " and ".join(clauses)
    db = sqlite_path(uri) if direct else None
    equalities = _tag_equalities(where) if db is not None and db.exists() else None
    found = _sqlite_runs(db, str(experiment), equalities) if equalities is not None else None
    if found is None:
        found = _search_rows(uri, str(experiment), where)
    rows = []
    for row in found:
        tags = row["tags"]
        if tags.get(KIND_TAG) == PARENT_KIND and not include_parents:
            continue
        rows.append({**{k: row[k] for k in _RUN_FIELDS}, "parent_run_id": tags.get(PARENT_TAG), "tags": tags,
                     "params": row["params"], "metrics": row["metrics"]})
    return rows


def run_tags(run_id: str) -> dict[str, str] | None:
    """A run's tags, None when the store has no such run."""
    try:
        return dict(MlflowClient().get_run(run_id).data.tags)
    except MlflowException as exc:
        if "not found" in str(exc).lower() or getattr(exc, "error_code", "") == "RESOURCE_DOES_NOT_EXIST":
            return None
        raise


def metric_history(run_id: str, key: str) -> list[tuple[int, float]]:
    """[(step, value), ...] of one metric, in step order (learning curves)."""
    history = MlflowClient().get_metric_history(run_id, key)
    return sorted((m.step, m.value) for m in history)
