"""Runs of an MLflow store -> plain records the tables and figures are built from.

Everything is read through `motorsweep.tracking` (the one module that talks to MLflow) with `runs_frame`: a
few SQL queries on a SQLite store, `search_runs` pages on any other; no artifact is touched here. A record
keeps the run's tags in typed fields (window and seed as ints) and its final metrics as logged, so a table
cell can be traced back to one MLflow value.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

from motorsweep import paths, record

FINISHED = "FINISHED"
FAILED_STATES = ("FAILED", "KILLED")
SENSOR_PREFIX = "sensor"  # dataset names of the sensor domain (Table 4): "sensor", "sensor_cpu", ...


@dataclass(frozen=True)
class RunRecord:
    """One training or evaluation run, as the report needs it.

    `target` is i_d | i_q | torque | all (one multi-output run); `window`/`seed` are None when the tag is
    missing or not a number; `metrics` maps e.g. "test/i_d/mae" to the logged (latest) value."""

    run_id: str
    run_name: str
    status: str
    start_time: int  # ms since the epoch
    model: str
    window: int | None
    loss: str
    dataset: str
    target: str
    seed: int | None
    mode: str
    sweep: str
    init_from: str
    parent_run_id: str
    failure: str
    stopped: str = ""  # why training ended: early_stopping | plateau | epochs (older runs: cap)
    metrics: dict[str, float] = field(default_factory=dict, hash=False, compare=False)
    artifact_uri: str = field(default="", compare=False)  # the run's artifact root, for the figures
    # What a table holds equal between the runs it compares (`config.run_settings`: eval.margin,
    # trainer.lr, ..., precision "cpu/fp32"); {} for a run logged before runs recorded it.
    settings: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)

    @property
    def finished(self) -> bool:
        return self.status == FINISHED

    @property
    def sensor(self) -> bool:
        return self.dataset.startswith(SENSOR_PREFIX)


@dataclass
class Selection:
    """What the report reads: the runs, the sweep parent runs they hang under, and how they were chosen.

    `source`: a short phrase for the index ("experiment motorsweep, sweep benchmarks"); `problem`: why no
    runs could be read (no store, no experiment), else ""."""

    tracking_uri: str
    experiment: str
    source: str
    records: list[RunRecord]
    parents: list[dict[str, Any]]
    problem: str = ""


def _int(text: str | None) -> int | None:
    try:
        return int(str(text))
    except (TypeError, ValueError):
        return None


def to_record(row: dict[str, Any]) -> RunRecord:
    """A `tracking.runs_frame` row -> RunRecord."""
    tags = row["tags"]

    def tag(name: str) -> str:
        return tags.get(name, "") or ""

    return RunRecord(
        run_id=row["run_id"],
        run_name=row.get("run_name") or "",
        status=row["status"],
        start_time=int(row.get("start_time") or 0),
        model=tag(record.MODEL_TAG),
        window=_int(tags.get(record.WINDOW_TAG)),
        loss=tag(record.LOSS_TAG),
        dataset=tag(record.DATASET_TAG),
        target=tag(record.TARGET_TAG),
        seed=_int(tags.get(record.SEED_TAG)),
        mode=tag(record.MODE_TAG) or "train",
        sweep=tag(record.SWEEP_TAG),
        init_from=tag(record.INIT_FROM_TAG),
        parent_run_id=row.get("parent_run_id") or "",
        failure=tag(record.FAILURE_TAG),
        stopped=tag(record.STOPPED_TAG),
        metrics=dict(row["metrics"]),
        artifact_uri=row.get("artifact_uri") or "",
        settings=_settings(tags),
    )


def _settings(tags: dict[str, str]) -> dict[str, Any]:
    """The run's settings tag as a dict; a precision/device tag alone still counts as "precision"."""
    try:
        settings = json.loads(tags.get(record.SETTINGS_TAG) or "{}")
    except json.JSONDecodeError:
        settings = {}
    if not isinstance(settings, dict):
        settings = {}
    if "precision" not in settings and tags.get(record.PRECISION_TAG):
        settings["precision"] = f"{tags.get(record.DEVICE_TAG) or '?'}/{tags[record.PRECISION_TAG]}"
    if settings and record.DATASET_FOLDER_SETTING not in settings and tags.get(record.DATASET_PATH_TAG):
        # runs logged before the settings named the dataset's folder: its path tag says it
        settings[record.DATASET_FOLDER_SETTING] = PurePath(tags[record.DATASET_PATH_TAG]).name
    return settings


def _parent_entry(row: dict[str, Any]) -> dict[str, Any]:
    tags = row["tags"]
    return {
        "run_id": row["run_id"],
        "sweep": tags.get(record.SWEEP_TAG, ""),
        "run_name": row.get("run_name") or "",
        "status": row["status"],
        "start_time": row.get("start_time") or 0,
    }


def _quote(value: str) -> str:
    if "'" in value:
        raise ValueError(f"quotes are not allowed in a run id or sweep name: {value!r}")
    return value


def load_runs(
    tracking_uri: str | None = None,
    experiment: str = "motorsweep",
    parent: str | None = None,
    sweeps: list[str] | tuple[str, ...] = (),
    filter_string: str | None = None,
) -> Selection:
    """Read the runs of `experiment` in the store at `tracking_uri` (default: the root's SQLite store).

    parent: only the children of that sweep parent run; sweeps: only runs tagged `motorsweep.sweep` with
    one of these names (several names: one query each); filter_string: an extra MLflow search clause, e.g.
    "tags.`motorsweep.dataset` = 'cpu'". A missing SQLite file or experiment gives an empty Selection with
    `problem` set (the report then shows every table as dashes) rather than creating a store."""
    from motorsweep import tracking
    from motorsweep.tracking.store import sqlite_path

    uri = str(tracking_uri) if tracking_uri else paths.default_tracking_uri()
    parts = [f"experiment {experiment}"]
    if parent:
        parts.append(f"parent run {parent}")
    if sweeps:
        parts.append("sweep" + ("s " if len(sweeps) > 1 else " ") + ", ".join(sweeps))
    if filter_string:
        parts.append(f"filter {filter_string!r}")
    source = ", ".join(parts)

    db = sqlite_path(uri)
    if db is None:
        tracking.configure(uri)  # a server must answer; an existing SQLite file is read as it is
    elif not Path(db).exists():
        return Selection(uri, experiment, source, [], [], problem=f"no MLflow store at {db}")

    clauses = [filter_string] if filter_string else []
    queries = [[*clauses, f"tags.`{record.SWEEP_TAG}` = '{_quote(s)}'"] for s in sweeps] or [clauses]
    rows: dict[str, dict[str, Any]] = {}
    try:
        for q in queries:
            for row in tracking.runs_frame(
                experiment,
                parent_run_id=parent,
                filter_string=" and ".join(q) or None,
                include_parents=True,
                tracking_uri=uri,
            ):
                rows.setdefault(row["run_id"], row)
        if parent:  # the parent itself is no child of itself: fetch it for the index
            for row in tracking.runs_frame(
                experiment,
                filter_string=f"attributes.run_id = '{_quote(parent)}'",
                include_parents=True,
                tracking_uri=uri,
            ):
                rows.setdefault(row["run_id"], row)
        # the parents of the runs read, which a --sweep or --filter query leaves out (the index shows their
        # status); one tag query over the few parent runs, answered by SQL on a SQLite store
        wanted = {r.get("parent_run_id") for r in rows.values()} - set(rows) - {None, ""}
        if wanted:
            parents_only = f"tags.`{record.KIND_TAG}` = '{record.PARENT_KIND}'"
            for row in tracking.runs_frame(experiment, filter_string=parents_only, include_parents=True,
                                           tracking_uri=uri):
                if row["run_id"] in wanted:
                    rows.setdefault(row["run_id"], row)
    except Exception as exc:  # an unknown experiment: MLflow's wording varies ("Invalid experiment ID", ...)
        if "experiment" not in str(exc).lower():
            raise
        return Selection(uri, experiment, source, [], [], problem=f"no experiment {experiment!r} in {uri}")

    ordered = sorted(rows.values(), key=lambda r: -(r.get("start_time") or 0))  # newest first
    parents = [_parent_entry(r) for r in ordered if r["tags"].get(record.KIND_TAG) == record.PARENT_KIND]
    records = [to_record(r) for r in ordered if r["tags"].get(record.KIND_TAG) != record.PARENT_KIND]
    return Selection(uri, experiment, source, records, parents)


def sources(selection: Selection, records: list[RunRecord] | None = None) -> list[dict[str, Any]]:
    """Where runs came from, for the index: one entry per sweep parent run (and one for runs outside any
    sweep), each {"sweep", "parent_run_id", "status", "runs": count, "finished", "failed", "running"}."""
    records = selection.records if records is None else records
    by_parent: dict[str, list[RunRecord]] = {}
    for r in records:
        by_parent.setdefault(r.parent_run_id, []).append(r)
    known = {p["run_id"]: p for p in selection.parents}
    out = []
    for pid in list(known) + [p for p in by_parent if p not in known]:
        runs = by_parent.get(pid, [])
        states = Counter(r.status for r in runs)
        parent = known.get(pid, {})
        # the children's sweep file name first: a parent's own tag may be its folder's timestamp
        sweep = (", ".join(sorted({r.sweep for r in runs if r.sweep})) or parent.get("sweep")
                 or parent.get("run_name") or "(no sweep)")
        out.append(
            {
                "sweep": sweep,
                "parent_run_id": pid or "(none)",
                "status": parent.get("status", ""),
                "runs": len(runs),
                "finished": states[FINISHED],
                "failed": sum(states[s] for s in FAILED_STATES),
                "running": states["RUNNING"],
            }
        )
    return out
