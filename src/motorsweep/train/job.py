"""One job of a sweep: data -> model -> training -> evaluation -> MLflow, from a plain config dict.

Only `motorsweep.__main__` touches Hydra; `run_job` takes the resolved configuration and can be called
from a test or a notebook. It reads top to bottom as its phases: prepare (resolve what the config leaves
open: device, precision, the source run, the run's identity), resume-or-skip (a configuration that
already has a finished run is skipped), setup (model and normaliser), train, save, evaluate.
"""

from __future__ import annotations

import json
import random
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from motorsweep import STARTED_AT, __version__, tracking
from motorsweep.config import EvalConfig, TrainerConfig, config_hash, run_settings, settings_key, targets_of
from motorsweep.data import Normaliser, StoredDataset, WindowDataset, ensure_dataset, normalised_arrays
from motorsweep.locks import file_lock, lock_path
from motorsweep.losses import make_loss
from motorsweep.models import build_model, diag_kernels, family, min_window
from motorsweep.signals import INPUTS, channel_index
from motorsweep.train.evaluate import evaluate_split
from motorsweep.train.figures import prediction_figure
from motorsweep.train.loop import NonFiniteLoss, TrainResult, fit, pick_device, precision_name

MODEL_STATE = "model/state_dict.pt"
MODEL_SPEC = "model/spec.json"
NORMALISER = "normaliser.json"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def run_name(cfg: dict) -> str:
    return f"{cfg['model']['name']}-w{cfg['window']}-{cfg['target']}-s{cfg['seed']}"


def check(cfg: dict) -> None:
    """Fail fast on a configuration that cannot run: before data is made or a run is opened."""
    targets_of(cfg["target"])
    if cfg["mode"] not in ("train", "evaluate"):
        raise ValueError(f"mode={cfg['mode']!r}: use train or evaluate")
    if cfg["mode"] == "evaluate" and not cfg.get("init_from"):
        raise ValueError("mode=evaluate needs init_from=<MLflow run id> of the run to score")
    smallest = min_window(cfg["model"])
    if cfg["window"] < smallest:
        raise ValueError(
            f"model {cfg['model']['name']} needs window >= {smallest}; got window={cfg['window']}"
        )
    make_loss(cfg["loss"])
    for split in cfg["eval"]["splits"]:
        if split not in ("train", "val", "test"):
            raise ValueError(f"eval.splits has {split!r}: use train, val or test")


def load_run_model(run_id: str, device: torch.device | str = "cpu"):
    """A finished run's best model and normaliser: (model, normaliser, spec dict)."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = json.loads(Path(tracking.download(run_id, MODEL_SPEC, tmp)).read_text())
        state = torch.load(
            tracking.download(run_id, MODEL_STATE, tmp), map_location=device, weights_only=True
        )
        normaliser = Normaliser.load(tracking.download(run_id, NORMALISER, tmp))
    model = build_model(spec["model"], spec["window"], spec["in_channels"], spec["out_channels"])
    model.load_state_dict(state)
    return model.to(device), normaliser, spec


def resolve_init_from(cfg: dict) -> str | None:
    """The run id that `init_from` names.

    `init_from` is a run id, or `dataset:NAME`: the newest finished training run of the same model,
    window, loss, target and seed on dataset NAME that did not start from another run (what a sweep file
    can name before that run exists, e.g. the finetune sweep's `init_from: dataset:cpu`).
    """
    ref = cfg.get("init_from")
    if not ref or not str(ref).startswith("dataset:"):
        return ref
    source = str(ref).split(":", 1)[1]
    want = {
        "model": cfg["model"]["name"],
        "window": str(cfg["window"]),
        "loss": cfg["loss"]["name"],
        "target": cfg["target"],
        "seed": str(cfg["seed"]),
        "dataset": source,
        "mode": "train",
    }
    query = " and ".join(f"tags.`motorsweep.{k}` = '{v}'" for k, v in want.items())
    runs = [
        r
        for r in tracking.runs_frame(cfg["mlflow"]["experiment"], filter_string=query)
        if r["status"] == "FINISHED" and "motorsweep.init_from" not in r["tags"]
    ]
    if not runs:
        raise ValueError(
            f"init_from={ref}: no finished training run of {run_name(cfg)} with loss "
            f"{want['loss']} on dataset {source!r}; train it first (e.g. +sweep=loss)"
        )
    return runs[0]["run_id"]  # newest first


def _flat_scores(split: str, scores) -> dict[str, float]:
    out = {}
    for target, values in scores.metrics.items():
        for name, v in values.items():
            out[f"{split}/{target}/{name}"] = float(v)
    for name in ("mae", "rmse", "smape", "r2", "smape_top_sc"):
        vals = [values[name] for values in scores.metrics.values() if name in values]
        if len(vals) == len(scores.metrics):
            out[f"{split}/mean/{name}"] = float(np.mean(vals))
    out[f"{split}/n_steps"] = float(scores.n_steps)
    return out


@dataclass
class Job:
    """One configuration with everything its config leaves open resolved (what `prepare` returns).

    precision: what training autocasts to (fp32 | bf16 | fp16; an evaluation run scores in fp32);
    init_run: the run id `init_from` resolves to (None: a fresh model);
    identity: {"init_from", "device", "precision", ...}, hashed with the config into `config_hash`."""

    cfg: dict
    trainer: TrainerConfig
    eval: EvalConfig
    targets: list[str]
    device: torch.device
    precision: str
    init_run: str | None
    dataset: StoredDataset
    identity: dict
    config_hash: str
    experiment_id: str
    started_at: float  # time.time() when the job began: the origin of its `cost/first_batch_s`

    @property
    def name(self) -> str:
        return run_name(self.cfg)


def not_applicable(cfg: dict, log=print) -> dict | None:
    """In a sweep with `skip_unsupported_window`, a window the model does not accept ends here."""
    smallest = min_window(cfg["model"])
    if cfg.get("skip_unsupported_window") and cfg["window"] < smallest:
        log(f"not applicable: {run_name(cfg)} ({cfg['model']['name']} needs window >= {smallest})")
        return {"status": "not_applicable", "run_id": None, "metrics": {}}
    return None


def prepare(cfg: dict) -> Job:
    """Check the config and resolve what it leaves open, before a run is opened.

    The configuration hash covers the resolved source run (not `dataset:NAME`: retraining the source
    makes a new identity), the device type and the autocast dtype (a GPU bf16 run is not a CPU fp32 run).
    """
    started_at = time.time()
    check(cfg)
    tcfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainerConfig), cfg["trainer"]))
    ecfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EvalConfig), cfg["eval"]))
    tracking.configure(cfg["mlflow"]["tracking_uri"])
    experiment_id = tracking.ensure_experiment(cfg["mlflow"]["experiment"])
    device = pick_device(tcfg.device)
    # an evaluation run only scores, in float32 (evaluate_split runs no autocast)
    precision = precision_name(device, tcfg.amp) if cfg["mode"] == "train" else "fp32"
    init_run = resolve_init_from(cfg)
    ds = ensure_dataset(cfg["dataset"])
    # the dataset's content digest: a regenerated dataset with other bytes is a new run
    identity = {
        "init_from": init_run,
        "device": device.type,
        "precision": precision,
        "dataset_digest": ds.content_digest,
    }
    return Job(
        cfg,
        tcfg,
        ecfg,
        targets_of(cfg["target"]),
        device,
        precision,
        init_run,
        ds,
        identity,
        config_hash(cfg, identity),
        experiment_id,
        started_at,
    )


def resume_or_skip(job: Job, log=print) -> dict | None:
    """The finished run of this identity as a "skipped" result, or None when the job must run."""
    previous = tracking.previous_runs(job.experiment_id, job.config_hash)
    if previous is None or job.cfg.get("force"):
        return None
    log(f"skip {job.name}: finished run {previous.info.run_id} has configuration hash {job.config_hash}")
    return {"status": "skipped", "run_id": previous.info.run_id, "metrics": dict(previous.data.metrics)}


def setup(job: Job):
    """Seeds, threads and the model to train or score: (model on the device, normaliser, precision of
    the weights: this run's when it trains, the source run's when it only scores)."""
    if job.trainer.threads:
        torch.set_num_threads(job.trainer.threads)
        diag_kernels.set_threads(job.trainer.threads)  # the recurrence kernels share the budget
    seed_everything(job.cfg["seed"])
    # Gradients through a recurrence decay like u**k (the diagonal RNN starts at |u| ~ 0.01) and reach
    # float32's denormal range within a few dozen steps, where x86 arithmetic is ~100x slower: the
    # convolutions' backward got 3-4x slower. Flushing denormals to zero changes no meaningful digit.
    torch.set_flush_denormal(True)
    cfg = job.cfg
    if not job.init_run:
        normaliser = Normaliser.from_dataset(job.dataset, "train")  # min/max from the manifest: no pass
        model = build_model(cfg["model"], cfg["window"], len(INPUTS), len(job.targets))
        return model.to(job.device), normaliser, job.precision
    model, normaliser, spec = load_run_model(job.init_run, job.device)
    if spec["window"] != cfg["window"] or spec["model"]["name"] != cfg["model"]["name"]:
        raise ValueError(
            f"init_from={job.init_run} is a {spec['model']['name']} at window "
            f"{spec['window']}; this run asks for {cfg['model']['name']} at {cfg['window']}"
        )
    weights = job.precision if cfg["mode"] == "train" else spec.get("precision", "unrecorded")
    return model, normaliser, weights


def run_tags(job: Job, weights_precision: str) -> dict[str, str]:
    """The run's tags (names in CONTRACTS.md, "Tracking"): what the report selects and compares by."""
    cfg = job.cfg
    settings = run_settings(cfg, f"{job.device.type}/{weights_precision}")
    tags = {
        "motorsweep.model": cfg["model"]["name"],
        "motorsweep.family": family(cfg["model"]["name"]),
        "motorsweep.window": str(cfg["window"]),
        "motorsweep.loss": cfg["loss"]["name"],
        "motorsweep.dataset": cfg["dataset"]["name"],
        "motorsweep.target": cfg["target"],
        "motorsweep.seed": str(cfg["seed"]),
        tracking.CONFIG_HASH_TAG: job.config_hash,
        "motorsweep.git_commit": tracking.git_commit() or "unknown",
        "motorsweep.version": __version__,
        "motorsweep.mode": cfg["mode"],
        "motorsweep.dataset_path": str(job.dataset.path),
        "motorsweep.dataset_digest": job.dataset.content_digest,
        tracking.DEVICE_TAG: job.device.type,
        tracking.PRECISION_TAG: weights_precision,
        tracking.SETTINGS_TAG: json.dumps(settings, sort_keys=True, default=str),
        tracking.SETTINGS_HASH_TAG: settings_key(settings),
    }
    sweep = cfg.get("sweep") or tracking.current_sweep()  # a sweep file's name, else the parent's
    if sweep:
        tags[tracking.SWEEP_TAG] = str(sweep)
    if job.init_run:
        tags[tracking.INIT_FROM_TAG] = job.init_run
        if job.init_run != cfg["init_from"]:
            tags["motorsweep.init_from_ref"] = str(cfg["init_from"])
    return tags


def train(job: Job, run, model, normaliser: Normaliser, log=print) -> TrainResult:
    """Fit `model` on the train split (normalised with `normaliser`, the source run's when fine-tuning)
    with early stopping on the whole validation loss; log each epoch and the run's costs. Raises
    NonFiniteLoss (the caller marks the run failed)."""
    cfg, tcfg = job.cfg, job.trainer
    norm_split = {s: normalised_arrays(job.dataset, s, normaliser) for s in ("train", "val")}
    in_idx, tgt_idx = channel_index(list(INPUTS)), channel_index(job.targets)
    train_ds = WindowDataset(norm_split["train"], in_idx, tgt_idx, cfg["window"], tcfg.train_stride)
    val_ds = WindowDataset(norm_split["val"], in_idx, tgt_idx, cfg["window"], 1)
    log_times: list[float] = []

    def on_epoch(rec: dict) -> None:
        t = time.perf_counter()
        run.log_metrics({k: v for k, v in rec.items() if k != "epoch"}, step=rec["epoch"])
        log_times.append(time.perf_counter() - t)

    result = fit(
        model,
        make_loss(cfg["loss"]),
        train_ds,
        val_ds,
        tcfg,
        job.device,
        cfg["seed"],
        on_epoch=on_epoch,
        nan_at_step=cfg["debug"]["nan_at_step"],
        log=log,
    )
    epoch_s = float(np.mean([r["epoch_time_s"] for r in result.history]))
    run.log_metrics(
        {
            "best_epoch": float(result.best_epoch),
            "best/val/loss": result.best_val_loss,
            "epochs_run": float(result.epochs_run),
            # fixed cost of this job: its own start to its first batch (store, dataset, model)
            "cost/first_batch_s": result.first_batch_at - job.started_at,
            # process start (or $MOTORSWEEP_T0, set by the bench) to first batch: imports included for
            # the first job of a process, every earlier job too for the later ones
            "cost/process_first_batch_s": result.first_batch_at - STARTED_AT,
            "cost/epoch_s": epoch_s,
            "cost/epoch_log_s": float(np.mean(log_times)),
            "cost/log_fraction": float(np.mean(log_times)) / max(epoch_s, 1e-9),
        }
    )
    run.set_tags({"motorsweep.stopped": result.stopped})
    return result


def save(job: Job, run, model, normaliser, weights_precision: str, tmp: Path) -> None:
    """The weights, their spec (what `load_run_model` rebuilds the model from) and the normaliser."""
    spec = {
        "model": job.cfg["model"],
        "window": job.cfg["window"],
        "in_channels": len(INPUTS),
        "out_channels": len(job.targets),
        "inputs": list(INPUTS),
        "targets": job.targets,
        "precision": weights_precision,  # what an evaluation of these weights reports
    }
    torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, tmp / "state_dict.pt")
    (tmp / "spec.json").write_text(json.dumps(spec, indent=1))
    run.log_artifact(tmp / "state_dict.pt", "model")
    run.log_artifact(tmp / "spec.json", "model")
    # an MLflow model too (the UI's Models column, mlflow.pytorch.load_model), its input example a
    # window of the training split as the model sees it
    ds = job.dataset
    x0 = ds.load(ds.experiment_ids("train")[0])[: job.cfg["window"], channel_index(list(INPUTS))]
    tracking.log_torch_model(run, model, spec, normaliser.transform(x0, INPUTS).T[None])
    normaliser.save(tmp / NORMALISER)
    run.log_artifact(tmp / NORMALISER)


def evaluate(job: Job, run, model, normaliser, tmp: Path, log=print) -> dict[str, float]:
    """Score every split of `eval.splits` in physical units; log the final metrics, the SC-SMAPE pairs
    and the prediction example. Returns the final metrics ({split}/{target}/{metric}, {split}/n_steps)."""
    ecfg, targets = job.eval, job.targets
    final: dict[str, float] = {}
    for split in ecfg.splits:
        exps = job.dataset.arrays(split)
        if ecfg.max_experiments is not None:
            exps = exps[: ecfg.max_experiments]
        if not exps:
            log(f"  {split}: no experiments, not scored")
            continue
        scores = evaluate_split(
            model,
            exps,
            normaliser,
            list(INPUTS),
            targets,
            job.cfg["window"],
            job.device,
            ecfg.margin,
            ecfg.step,
            ecfg.batch_size,
            ecfg.sc_window,
            ecfg.sc_stride,
            example_steps=int(ecfg.figure_seconds * 250),
        )
        final.update(_flat_scores(split, scores))
        log(
            f"  {split}: "
            + "  ".join(
                f"{t} MAE {m['mae']:.4g} SMAPE {m['smape']:.3g}% R2 {m['r2']:.4g}"
                for t, m in scores.metrics.items()
            )
        )
        arrays = {}
        for t, (sc, sm) in scores.sc_pairs.items():
            arrays[f"{t}/sc"], arrays[f"{t}/smape"] = sc, sm
        if arrays:
            np.savez_compressed(tmp / f"sc_smape_{split}.npz", **arrays)
            run.log_artifact(tmp / f"sc_smape_{split}.npz", "eval")
        if scores.example is not None:
            ex = scores.example
            np.savez_compressed(
                tmp / f"prediction_{split}.npz",
                steps=ex["steps"],
                true=ex["true"],
                pred=ex["pred"],
                targets=np.array(targets),
            )
            run.log_artifact(tmp / f"prediction_{split}.npz", "eval")
            if split == ecfg.splits[-1]:
                title = f"{job.name} ({split}, first experiment)"
                fig = prediction_figure(ex, title, ecfg.figure_seconds)
                run.log_figure(fig, f"eval/prediction_{split}.png")
    run.log_metrics(final)
    return final


def run_job(cfg: dict, sweep_dir: str | None = None, log=print) -> dict:
    """Train (or evaluate) one configuration and log it to MLflow.

    cfg: the resolved run configuration (see motorsweep.config.RunConfig). Returns
    {"status": "finished" | "skipped" | "failed" | "not_applicable", "run_id", "metrics", "reason"}.
    The dataset is opened (checksums and values verified) before anything is logged. One configuration
    hash runs in one process at a time: another process waits, then finds the finished run and skips.
    """
    if (done := not_applicable(cfg, log)) is not None:
        return done
    job = prepare(cfg)
    with file_lock(lock_path(job.config_hash), waiting=log):
        return run_prepared(job, sweep_dir, log)


def run_prepared(job: Job, sweep_dir: str | None = None, log=print) -> dict:
    """run_job once the job is prepared and its lock held: skip, or set up, train, save and evaluate."""
    cfg = job.cfg
    if (done := resume_or_skip(job, log)) is not None:
        return done
    model, normaliser, weights_precision = setup(job)
    n_params = sum(p.numel() for p in model.parameters())
    parent = tracking.parent_run_id(sweep_dir)
    with tracking.RunLogger(job.experiment_id, job.name, run_tags(job, weights_precision), parent) as run:
        run.log_params(tracking.key_params(cfg))
        tracking.log_dataset_input(run, job.dataset)
        run.log_metrics({"n_params": float(n_params)})
        run.log_dict(cfg, "config.json")
        log(
            f"run {run.run_id}: {job.name} on {job.device} ({job.precision}), {n_params:,} parameters, "
            f"dataset {job.dataset.path.name}"
        )
        if cfg["mode"] == "train":
            try:
                train(job, run, model, normaliser, log)
            except NonFiniteLoss as err:
                run.fail(f"non-finite loss: {err}")
                log(f"run {run.run_id} failed: {err}")
                return {"status": "failed", "run_id": run.run_id, "metrics": {}, "reason": str(err)}
        with tempfile.TemporaryDirectory() as tmp:
            save(job, run, model, normaliser, weights_precision, Path(tmp))
            final = evaluate(job, run, model, normaliser, Path(tmp), log)
    return {"status": "finished", "run_id": run.run_id, "metrics": final}
