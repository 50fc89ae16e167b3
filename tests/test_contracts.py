"""docs/CONTRACTS.md names every tag, metric and artifact a run records, so the two cannot drift apart.

The names come from `motorsweep.record` and from real runs in a real store (a training run, an evaluation
of it, a run that fails, all under a sweep's parent run), so a name written as a literal somewhere else
is caught too.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mlflow import MlflowClient
from omegaconf import OmegaConf

from conftest import compose_run
from motorsweep import record
from motorsweep.signals import TARGETS

CONTRACTS = (Path(__file__).resolve().parents[1] / "docs" / "CONTRACTS.md").read_text()
SPLITS = ("train", "val", "test")
FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "model=ffnn_shallow", "window=20"]


def documented(name: str) -> bool:
    return f"`{name}`" in CONTRACTS


def record_tags() -> list[str]:
    """Every motorsweep.* tag name motorsweep.record defines (a prefix as its documented pattern)."""
    names = [v for k, v in vars(record).items() if k.endswith("_TAG") and isinstance(v, str)]
    return [record.children_tag("<status>") if v == record.CHILDREN_TAG else v for v in names]


def metric_pattern(name: str) -> str:
    """A logged metric's documented form: a split's score as its pattern, anything else as it is."""
    parts = name.split("/")
    if len(parts) == 3 and parts[0] in SPLITS and parts[2] in record.SCORES:
        if parts[1] in TARGETS:
            return record.score_name("{split}", "{target}", "{metric}")
        if parts[1] == record.MEAN:
            return record.score_name("{split}", record.MEAN, "{metric}")
    if len(parts) == 2 and parts[0] in SPLITS and name == record.steps_name(parts[0]):
        return record.steps_name("{split}")
    return name


def test_every_tag_name_of_the_record_is_documented():
    tags = record_tags()
    assert record.CONFIG_HASH_TAG in tags and len(tags) > 25
    assert all(t.startswith(record.TAG) for t in tags)
    assert [t for t in tags if not documented(t)] == []


def test_every_metric_and_artifact_name_of_the_record_is_documented():
    names = [
        record.score_name("{split}", "{target}", "{metric}"),
        record.score_name("{split}", record.MEAN, "{metric}"),
        record.steps_name("{split}"),
        record.N_PARAMS,
        *record.SCORES,
        record.CONFIG_FILE,
        record.MODEL_STATE,
        record.MODEL_SPEC,
        record.NORMALISER,
        record.MLFLOW_MODEL,
        record.sc_smape_artifact("{split}"),
        record.prediction_artifact("{split}"),
        record.prediction_figure_artifact("{split}"),
    ]
    assert [n for n in names if not documented(n)] == []


@pytest.fixture
def recorded(home, store, tmp_path) -> list:
    """The runs of a small sweep in a real store: its parent, a training run of every target, an
    evaluation of that run (init_from as dataset:NAME) and a run whose loss turns NaN."""
    from motorsweep.tracking import SweepCallback
    from motorsweep.train.job import run_job

    sweep = OmegaConf.create({"sweep": "contracts", "hydra": {"sweep": {"dir": str(tmp_path / "sweep")},
                                                              "overrides": {"task": ["seed=0"]}}})
    callback = SweepCallback(tracking_uri=store, experiment="contracts")
    base = [*FAST, "target=all", f"mlflow.tracking_uri={store}", "mlflow.experiment=contracts"]

    def job(overrides: list[str]) -> dict:
        return run_job(compose_run([*base, *overrides]), str(tmp_path / "sweep"), log=lambda *_: None)

    callback.on_multirun_start(sweep)
    try:
        trained = job([])
        scored = job(["mode=evaluate", "init_from=dataset:tiny"])
        failed = job(["debug.nan_at_step=1", "seed=1"])
    finally:
        callback.on_multirun_end(sweep)
    assert [trained["status"], scored["status"], failed["status"]] == ["finished", "finished", "failed"]
    client = MlflowClient(store)
    experiment = client.get_experiment_by_name("contracts").experiment_id
    return client.search_runs([experiment], max_results=100)


def test_every_tag_and_metric_real_runs_record_is_documented(recorded):
    tags = {k for run in recorded for k in run.data.tags if k.startswith(record.TAG)}
    tags = {record.children_tag("<status>") if k.startswith(record.CHILDREN_TAG) else k for k in tags}
    metrics = {metric_pattern(k) for run in recorded for k in run.data.metrics}
    # the runs reach the names that only some runs have
    assert {record.INIT_FROM_REF_TAG, record.FAILURE_TAG, record.STOPPED_TAG, record.KIND_TAG} <= tags
    assert {record.score_name("{split}", record.MEAN, "{metric}"), "cost/log_model_s"} <= metrics
    assert tags <= set(record_tags()), "a tag written outside motorsweep.record"
    assert [t for t in sorted(tags) if not documented(t)] == []
    assert [m for m in sorted(metrics) if not documented(m)] == []
    stopped = {run.data.tags[record.STOPPED_TAG] for run in recorded if record.STOPPED_TAG in run.data.tags}
    assert stopped and all(documented(v) for v in stopped)
