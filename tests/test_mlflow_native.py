"""Runs as MLflow's own tools show them: the dataset as an input, the model as an MLflow model, the source."""

from __future__ import annotations

import json

import mlflow
import mlflow.pytorch
import torch
from mlflow import MlflowClient

from conftest import compose_run
from motorsweep import paths, tracking

FAST = ["dataset=tiny", "trainer=smoke", "eval.max_experiments=1", "eval.step=4"]


def test_a_finished_run_reads_back_with_mlflow_alone_and_registers_as_best(home, store, tmp_path):
    from motorsweep.record import load_run_model
    from motorsweep.report import build_report, load_runs
    from motorsweep.report.__main__ import register_table2
    from motorsweep.train.job import run_job

    cfg = compose_run(["model=cnn_shallow", "window=60", "target=all", f"mlflow.tracking_uri={store}", *FAST])
    out = run_job(cfg)
    assert out["status"] == "finished"
    client = MlflowClient(store)
    run = client.get_run(out["run_id"])

    inputs = {i.dataset.name: i for i in run.inputs.dataset_inputs}
    assert set(inputs) == {"tiny-train", "tiny-val", "tiny-test"}
    folder = run.data.tags["motorsweep.dataset_path"]
    manifest = json.loads((paths.Path(folder) / "manifest.json").read_text())
    for split, entry in inputs.items():
        assert entry.dataset.digest == manifest["hash"][:12]
        assert json.loads(entry.dataset.source)["uri"] == folder
        assert [t.value for t in entry.tags if t.key == "mlflow.data.context"] == [split.split("-")[1]]

    mlflow.set_tracking_uri(store)
    model = mlflow.pytorch.load_model(f"runs:/{out['run_id']}/model")
    ours, normaliser, spec = load_run_model(out["run_id"])
    x = torch.randn(2, 3, 60)
    with torch.no_grad():
        assert torch.equal(model.eval()(x), ours.eval()(x))
    info = mlflow.models.get_model_info(f"runs:/{out['run_id']}/model")
    assert info.signature.inputs.to_dict()[0]["tensor-spec"]["shape"] == (-1, 3, 60)
    assert [o.model_id for o in run.outputs.model_outputs]  # the Models column
    assert run.data.tags["mlflow.source.name"] == "python -m motorsweep"
    assert run.data.tags.get("mlflow.source.git.commit") == tracking.git_commit()
    assert set(run.data.params) == set(tracking.KEY_PARAMS) and run.data.params["window"] == "60"
    assert 0 < run.data.metrics["cost/log_model_s"] < 10

    # the optional registry step: Table 2's best run of the row, by name and alias
    table2 = build_report(load_runs(store), tmp_path / "report").tables["table2"]
    registered = register_table2(table2, store, log=lambda _: None)
    assert registered == [("motorsweep-cnn_shallow-all", "1", out["run_id"])]
    assert register_table2(table2, store, log=lambda _: None)[0][1] == "1"  # again: no new version
    best = mlflow.pytorch.load_model("models:/motorsweep-cnn_shallow-all@best")
    with torch.no_grad():
        assert torch.equal(best.eval()(x), ours.eval()(x))


def test_load_run_model_still_reads_runs_with_only_the_state_dict(home, store, tmp_path):
    from motorsweep.data import Normaliser, ensure_dataset
    from motorsweep.models import build_model
    from motorsweep.record import load_run_model

    tracking.configure(store)
    exp = tracking.ensure_experiment("old")
    model = build_model({"name": "rnn_shallow"}, 20)
    spec = {"model": {"name": "rnn_shallow"}, "window": 20, "in_channels": 3, "out_channels": 1}
    torch.save(model.state_dict(), tmp_path / "state_dict.pt")
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    normaliser = Normaliser.from_dataset(ensure_dataset("tiny", progress=False), "train")
    normaliser.save(tmp_path / "normaliser.json")
    with tracking.RunLogger(exp, "old-layout") as run:
        run.log_artifact(tmp_path / "state_dict.pt", "model")
        run.log_artifact(tmp_path / "spec.json", "model")
        run.log_artifact(tmp_path / "normaliser.json")
    back, _, spec_back = load_run_model(run.run_id)
    assert spec_back["window"] == 20
    for a, b in zip(model.state_dict().values(), back.state_dict().values(), strict=True):
        assert torch.equal(a, b)
