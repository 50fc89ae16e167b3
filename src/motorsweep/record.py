"""What a run leaves in MLflow: its tag names, metric names and artifact layout, written and read here.

Training writes a run's record (`run_tags`, `save_run_model`), the tracking store selects runs by it
(configuration hash, sweep parents) and the report reads it back (`load_run_model`, the same names), so
each name is spelt once, in this module; docs/CONTRACTS.md lists them (a test keeps the two equal).
Nothing heavy is imported at the top: the report and the store read the names without torch or Hydra.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

# -- tags: every motorsweep.* tag a run or a sweep's parent run carries

TAG = "motorsweep."
# what the run is: the axes the report's tables select and compare by
MODEL_TAG = TAG + "model"  # a models key, e.g. encdec_diag_birnn_skip
FAMILY_TAG = TAG + "family"  # ffnn | rnn | lstm | cnn | encdec
WINDOW_TAG = TAG + "window"  # input length W in samples, as text
LOSS_TAG = TAG + "loss"  # mse | tv_mse
DATASET_TAG = TAG + "dataset"  # the dataset config's name: tiny, cpu, sim, sensor, ...
TARGET_TAG = TAG + "target"  # i_d | i_q | torque | all
SEED_TAG = TAG + "seed"
MODE_TAG = TAG + "mode"  # train | evaluate
SWEEP_TAG = TAG + "sweep"  # the sweep's name (a sweep file's `sweep:`), on its parent and its jobs
INIT_FROM_TAG = TAG + "init_from"  # the resolved source run id of a fine-tune or evaluation run
INIT_FROM_REF_TAG = TAG + "init_from_ref"  # `init_from` as configured when it was `dataset:NAME`
# its identity: what `previous_runs` finds a finished configuration by
CONFIG_HASH_TAG = TAG + "config_hash"  # config.config_hash of the config and what the run resolved
DATASET_PATH_TAG = TAG + "dataset_path"  # the dataset's folder
DATASET_DIGEST_TAG = TAG + "dataset_digest"  # StoredDataset.content_digest
DEVICE_TAG = TAG + "device"  # resolved device type: cpu | cuda
PRECISION_TAG = TAG + "precision"  # the weights' autocast dtype: fp32 | bf16 | fp16
SETTINGS_TAG = TAG + "settings"  # JSON {dotted key: value}: what a table holds equal between its cells
SETTINGS_HASH_TAG = TAG + "settings_hash"  # config.settings_key of the settings, for a search
DATASET_FOLDER_SETTING = "dataset.folder"  # the settings' key of the dataset's folder name (<name>-<hash12>)
# how it went
STOPPED_TAG = TAG + "stopped"  # why training ended: early_stopping | plateau | epochs (TrainResult.stopped)
FAILURE_TAG = TAG + "failure"  # one line: why the run (or a sweep's jobs) failed
# who recorded it: every run, the sweep parents too (tracking.default_tags)
HOST_TAG = TAG + "host"
PID_TAG = TAG + "pid"  # with the host: a RUNNING run whose process is gone is stale
HEARTBEAT_TAG = TAG + "heartbeat"  # unix seconds of the last log_metrics call (at most once a minute)
VERSION_TAG = TAG + "version"  # motorsweep.__version__
GIT_TAG = TAG + "git_commit"  # HEAD of the checkout ("unknown" on a job outside git)
# a sweep's parent run
KIND_TAG = TAG + "kind"  # PARENT_KIND on a sweep's parent run; jobs leave it unset
PARENT_KIND = "parent"
SWEEP_DIR_TAG = TAG + "sweep_dir"  # the sweep's hydra.sweep.dir
OVERRIDES_TAG = TAG + "overrides"  # the command line's overrides (with the name: how a rerun finds it)
ATTEMPTS_TAG = TAG + "attempts"  # how many times the sweep was started
CHILDREN_TAG = TAG + "children."  # + a status (finished, failed, killed, running): how many children


def children_tag(status: str) -> str:
    """`motorsweep.children.<status>`: the parent's count of children that ended `status` (lower case)."""
    return CHILDREN_TAG + status


# -- metrics

# What each split's scoring logs, per target and as the mean over the run's targets: regression
# metrics in physical units (metrics.regression_metrics) and the SMAPE of the most complex windows.
SCORES = ("mae", "rmse", "smape", "r2", "smape_top_sc")
MEAN = "mean"  # the target segment of a mean over the run's targets
N_PARAMS = "n_params"  # the model's parameter count


def score_name(split: str, target: str, metric: str) -> str:
    """`{split}/{target}/{metric}`, e.g. `test/i_d/mae`; target MEAN for the mean over the run's targets
    (`test/mean/mae`). The final metrics the report's tables read."""
    return f"{split}/{target}/{metric}"


def steps_name(split: str) -> str:
    """`{split}/n_steps`: how many time steps the split's scores cover (what comparable runs share)."""
    return f"{split}/n_steps"


# -- artifacts

CONFIG_FILE = "config.json"  # the whole resolved configuration
MODEL_STATE = "model/state_dict.pt"  # the best weights (a CPU state dict)
MODEL_SPEC = "model/spec.json"  # what load_run_model rebuilds the module from
NORMALISER = "normaliser.json"  # data.Normaliser.save
MLFLOW_MODEL = "model"  # the MLflow model (tracking.log_torch_model): mlflow.pytorch.load_model


def sc_smape_artifact(split: str) -> str:
    """The split's SC-SMAPE pairs: npz with `{target}/sc` and `{target}/smape` (one value per window)."""
    return f"eval/sc_smape_{split}.npz"


def prediction_artifact(split: str) -> str:
    """The split's first experiment: npz with steps (N,), true and pred (N, targets), targets (names)."""
    return f"eval/prediction_{split}.npz"


def prediction_figure_artifact(split: str) -> str:
    """The prediction figure (train/figures.py), drawn for the last split of `eval.splits`."""
    return f"eval/prediction_{split}.png"


# -- writing and reading


def run_tags(cfg, *, config_hash: str, device: str, precision: str, dataset, init_run: str | None
             ) -> dict[str, str]:
    """A job's tags, set when its run opens. cfg: the typed run configuration (config.RunConfig);
    device: the device type (cpu | cuda); precision: the weights' (this run's when it trains, the source
    run's when it only scores); dataset: the opened StoredDataset; init_run: the resolved source run
    (None: a fresh model). The sweep is the sweep file's name, else the running sweep's (its parent's)."""
    from motorsweep import __version__, config
    from motorsweep.models import family
    from motorsweep.tracking import current_sweep, git_commit

    settings = config.run_settings(config.plain(cfg), f"{device}/{precision}", Path(str(dataset.path)).name)
    tags = {
        MODEL_TAG: cfg.model["name"],
        FAMILY_TAG: family(cfg.model["name"]),
        WINDOW_TAG: str(cfg.window),
        LOSS_TAG: cfg.loss["name"],
        DATASET_TAG: cfg.dataset["name"],
        TARGET_TAG: cfg.target,
        SEED_TAG: str(cfg.seed),
        CONFIG_HASH_TAG: config_hash,
        GIT_TAG: git_commit() or "unknown",
        VERSION_TAG: __version__,
        MODE_TAG: cfg.mode,
        DATASET_PATH_TAG: str(dataset.path),
        DATASET_DIGEST_TAG: dataset.content_digest,
        DEVICE_TAG: device,
        PRECISION_TAG: precision,
        SETTINGS_TAG: json.dumps(settings, sort_keys=True, default=str),
        SETTINGS_HASH_TAG: config.settings_key(settings),
    }
    sweep = cfg.sweep or current_sweep()
    if sweep:
        tags[SWEEP_TAG] = str(sweep)
    if init_run:
        tags[INIT_FROM_TAG] = init_run
        if init_run != cfg.init_from:
            tags[INIT_FROM_REF_TAG] = str(cfg.init_from)
    return tags


def model_spec(model_cfg: dict, window: int, targets: list[str], precision: str) -> dict[str, Any]:
    """What `load_run_model` rebuilds a model from (MODEL_SPEC): its config, window, channels, inputs,
    targets and the weights' precision (what an evaluation of these weights reports)."""
    from motorsweep.signals import INPUTS

    return {
        "model": model_cfg,
        "window": window,
        "in_channels": len(INPUTS),
        "out_channels": len(targets),
        "inputs": list(INPUTS),
        "targets": list(targets),
        "precision": precision,
    }


def save_run_model(run, model, normaliser, spec: dict[str, Any], example) -> None:
    """Store a trained model in its run: the weights (MODEL_STATE) and their spec (MODEL_SPEC), the MLflow
    model (MLFLOW_MODEL, with `example` (B, C_in, W) float32 normalised inputs as its input example) and
    the normaliser (NORMALISER). run: a tracking.RunLogger."""
    import torch

    from motorsweep import tracking

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, folder / "state_dict.pt")
        (folder / "spec.json").write_text(json.dumps(spec, indent=1))
        run.log_artifact(folder / "state_dict.pt", str(Path(MODEL_STATE).parent))
        run.log_artifact(folder / "spec.json", str(Path(MODEL_SPEC).parent))
        tracking.log_torch_model(run, model, spec, example)
        normaliser.save(folder / NORMALISER)
        run.log_artifact(folder / NORMALISER)


def load_run_model(run_id: str, device="cpu"):
    """A finished run's best model (on `device`), its normaliser and its spec dict: (model, normaliser,
    spec). Reads MODEL_STATE and MODEL_SPEC, which every run has (older runs only
    those), not the MLflow model."""
    import torch

    from motorsweep import tracking
    from motorsweep.data import Normaliser
    from motorsweep.models import build_model

    with tempfile.TemporaryDirectory() as tmp:
        spec = json.loads(Path(tracking.download(run_id, MODEL_SPEC, tmp)).read_text())
        weights = tracking.download(run_id, MODEL_STATE, tmp)
        state = torch.load(weights, map_location=device, weights_only=True)
        normaliser = Normaliser.load(tracking.download(run_id, NORMALISER, tmp))
    model = build_model(spec["model"], spec["window"], spec["in_channels"], spec["out_channels"])
    model.load_state_dict(state)
    return model.to(device), normaliser, spec
