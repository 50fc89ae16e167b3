"""One job of a sweep: data -> model -> training -> evaluation -> MLflow, from a plain config dict.

Only `motorsweep.__main__` touches Hydra; this function takes the resolved configuration and can be
called from a test or a notebook. A configuration that already has a finished run is skipped.
"""

from __future__ import annotations

import json
import random
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from motorsweep import STARTED_AT, __version__, tracking
from motorsweep.config import EvalConfig, TrainerConfig, config_hash, targets_of
from motorsweep.data import Normaliser, WindowDataset, ensure_dataset, normalised_arrays
from motorsweep.losses import make_loss
from motorsweep.models import build_model, family, min_window
from motorsweep.signals import INPUTS, channel_index
from motorsweep.train.evaluate import evaluate_split
from motorsweep.train.figures import prediction_figure
from motorsweep.train.loop import NonFiniteLoss, fit, pick_device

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
    for name in ("mae", "rmse", "smape", "r2"):
        vals = [values[name] for values in scores.metrics.values()]
        out[f"{split}/mean/{name}"] = float(np.mean(vals))
    out[f"{split}/n_steps"] = float(scores.n_steps)
    return out


def run_job(cfg: dict, sweep_dir: str | None = None, log=print) -> dict:
    """Train (or evaluate) one configuration and log it to MLflow.

    cfg: the resolved run configuration (see motorsweep.config.RunConfig). Returns
    {"status": "finished" | "skipped" | "failed" | "not_applicable", "run_id", "metrics", "reason"}.
    """
    job_started_at = time.time()  # the origin of this job's `cost/first_batch_s`
    smallest = min_window(cfg["model"])
    if cfg.get("skip_unsupported_window") and cfg["window"] < smallest:
        log(f"not applicable: {run_name(cfg)} ({cfg['model']['name']} needs window >= {smallest})")
        return {"status": "not_applicable", "run_id": None, "metrics": {}}
    check(cfg)
    tcfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainerConfig), cfg["trainer"]))
    ecfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(EvalConfig), cfg["eval"]))
    targets = targets_of(cfg["target"])
    chash = config_hash(cfg)

    tracking.configure(cfg["mlflow"]["tracking_uri"])
    experiment_id = tracking.ensure_experiment(cfg["mlflow"]["experiment"])
    previous = tracking.previous_runs(experiment_id, chash)
    if previous is not None and not cfg.get("force"):
        log(f"skip {run_name(cfg)}: finished run {previous.info.run_id} has configuration hash {chash}")
        return {"status": "skipped", "run_id": previous.info.run_id, "metrics": dict(previous.data.metrics)}

    if tcfg.threads:
        torch.set_num_threads(tcfg.threads)
    seed_everything(cfg["seed"])
    # Gradients through a recurrence decay like u**k (the diagonal RNN starts at |u| ~ 0.01) and reach
    # float32's denormal range within a few dozen steps, where x86 arithmetic is ~100x slower: the
    # convolutions' backward got 3-4x slower. Flushing denormals to zero changes no meaningful digit.
    torch.set_flush_denormal(True)
    device = pick_device(tcfg.device)
    ds = ensure_dataset(cfg["dataset"])

    init_run = resolve_init_from(cfg)
    if init_run:
        model, normaliser, spec = load_run_model(init_run, device)
        if spec["window"] != cfg["window"] or spec["model"]["name"] != cfg["model"]["name"]:
            raise ValueError(
                f"init_from={init_run} is a {spec['model']['name']} at window "
                f"{spec['window']}; this run asks for {cfg['model']['name']} at {cfg['window']}"
            )
    else:
        normaliser = Normaliser.from_dataset(ds, "train")  # min/max from the manifest: no pass over the data
        model = build_model(cfg["model"], cfg["window"], len(INPUTS), len(targets))
    model.to(device)
    n_params = sum(p.numel() for p in model.parameters())

    tags = {
        "motorsweep.model": cfg["model"]["name"],
        "motorsweep.family": family(cfg["model"]["name"]),
        "motorsweep.window": str(cfg["window"]),
        "motorsweep.loss": cfg["loss"]["name"],
        "motorsweep.dataset": cfg["dataset"]["name"],
        "motorsweep.target": cfg["target"],
        "motorsweep.seed": str(cfg["seed"]),
        "motorsweep.config_hash": chash,
        "motorsweep.git_commit": tracking.git_commit() or "unknown",
        "motorsweep.version": __version__,
        "motorsweep.mode": cfg["mode"],
        "motorsweep.dataset_path": str(ds.path),
    }
    if cfg.get("sweep"):
        tags["motorsweep.sweep"] = str(cfg["sweep"])
    if init_run:
        tags["motorsweep.init_from"] = init_run
        if init_run != cfg["init_from"]:
            tags["motorsweep.init_from_ref"] = str(cfg["init_from"])

    with tracking.RunLogger(
        experiment_id, run_name(cfg), tags, parent_run_id=tracking.parent_run_id(sweep_dir)
    ) as run:
        run.log_params(tracking.flatten_config(cfg))
        run.log_metrics({"n_params": float(n_params)})
        run.log_dict(cfg, "config.json")
        log(f"run {run.run_id}: {run_name(cfg)} on {device}, {n_params:,} parameters, dataset {ds.path.name}")

        if cfg["mode"] == "train":
            norm_split = {s: normalised_arrays(ds, s, normaliser) for s in ("train", "val")}
            in_idx, tgt_idx = channel_index(list(INPUTS)), channel_index(targets)
            train_ds = WindowDataset(norm_split["train"], in_idx, tgt_idx, cfg["window"], tcfg.train_stride)
            val_ds = WindowDataset(norm_split["val"], in_idx, tgt_idx, cfg["window"], 1)
            log_times: list[float] = []

            def on_epoch(rec: dict) -> None:
                t = time.perf_counter()
                run.log_metrics({k: v for k, v in rec.items() if k != "epoch"}, step=rec["epoch"])
                log_times.append(time.perf_counter() - t)

            try:
                result = fit(
                    model,
                    make_loss(cfg["loss"]),
                    train_ds,
                    val_ds,
                    tcfg,
                    device,
                    cfg["seed"],
                    on_epoch=on_epoch,
                    nan_at_step=cfg["debug"]["nan_at_step"],
                    log=log,
                )
            except NonFiniteLoss as err:
                run.fail(f"non-finite loss: {err}")
                log(f"run {run.run_id} failed: {err}")
                return {"status": "failed", "run_id": run.run_id, "metrics": {}, "reason": str(err)}
            epoch_s = float(np.mean([r["epoch_time_s"] for r in result.history]))
            run.log_metrics(
                {
                    "best_epoch": float(result.best_epoch),
                    "best/val/loss": result.best_val_loss,
                    "epochs_run": float(result.epochs_run),
                    # fixed cost of this job: its own start to its first batch (store, dataset, model)
                    "cost/first_batch_s": result.first_batch_at - job_started_at,
                    # process start (or $MOTORSWEEP_T0, set by the bench) to first batch: imports included
                    # for the first job of a process, every earlier job too for the later ones
                    "cost/process_first_batch_s": result.first_batch_at - STARTED_AT,
                    "cost/epoch_s": epoch_s,
                    "cost/epoch_log_s": float(np.mean(log_times)),
                    "cost/log_fraction": float(np.mean(log_times)) / max(epoch_s, 1e-9),
                }
            )
            run.set_tags({"motorsweep.stopped": result.stopped})

        with tempfile.TemporaryDirectory() as tmp:
            spec = {
                "model": cfg["model"],
                "window": cfg["window"],
                "in_channels": len(INPUTS),
                "out_channels": len(targets),
                "inputs": list(INPUTS),
                "targets": targets,
            }
            torch.save(
                {k: v.detach().cpu() for k, v in model.state_dict().items()}, Path(tmp) / "state_dict.pt"
            )
            (Path(tmp) / "spec.json").write_text(json.dumps(spec, indent=1))
            run.log_artifact(Path(tmp) / "state_dict.pt", "model")
            run.log_artifact(Path(tmp) / "spec.json", "model")
            normaliser.save(Path(tmp) / NORMALISER)
            run.log_artifact(Path(tmp) / NORMALISER)

            final: dict[str, float] = {}
            for split in ecfg.splits:
                exps = ds.arrays(split)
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
                    cfg["window"],
                    device,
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
                    np.savez_compressed(Path(tmp) / f"sc_smape_{split}.npz", **arrays)
                    run.log_artifact(Path(tmp) / f"sc_smape_{split}.npz", "eval")
                if scores.example is not None:
                    np.savez_compressed(
                        Path(tmp) / f"prediction_{split}.npz",
                        steps=scores.example["steps"],
                        true=scores.example["true"],
                        pred=scores.example["pred"],
                        targets=np.array(targets),
                    )
                    run.log_artifact(Path(tmp) / f"prediction_{split}.npz", "eval")
                    if split == ecfg.splits[-1]:
                        fig = prediction_figure(
                            scores.example,
                            f"{run_name(cfg)} ({split}, first experiment)",
                            ecfg.figure_seconds,
                        )
                        run.log_figure(fig, f"eval/prediction_{split}.png")
            run.log_metrics(final)
        return {"status": "finished", "run_id": run.run_id, "metrics": final}
