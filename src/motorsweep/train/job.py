"""One job of a sweep: data -> model -> training -> evaluation -> MLflow, from a plain config dict.

Only `motorsweep.__main__` touches Hydra; `run_job` takes the resolved configuration and can be called
from a test or a notebook. It types the configuration once (`config.typed`); every phase below reads
that typed view. It reads top to bottom as its phases: prepare (resolve what the config leaves open:
device, precision, the source run, the run's identity), resume-or-skip (a configuration that already
has a finished run is skipped), setup (model and normaliser), train, save, evaluate. What a run logs
is named in `motorsweep.record`.
"""

from __future__ import annotations

import random
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from motorsweep import STARTED_AT, record, tracking
from motorsweep.config import ConfigError, RunConfig, config_hash, plain, targets_of, typed, window_shortfall
from motorsweep.data import Normaliser, StoredDataset, WindowDataset, ensure_dataset
from motorsweep.data.normalise import kept_normalised_arrays
from motorsweep.data.store import DatasetError
from motorsweep.locks import file_lock, lock_path
from motorsweep.losses import make_loss
from motorsweep.models import build_model, diag_kernels, min_window
from motorsweep.record import load_run_model
from motorsweep.signals import INPUTS, channel_index
from motorsweep.train.evaluate import evaluate_split, split_metrics, write_split_arrays
from motorsweep.train.figures import close_figure, prediction_figure
from motorsweep.train.loop import NonFiniteLoss, TrainResult, fit, pick_device, precision_name


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def run_name(cfg: RunConfig) -> str:
    """model-wW-target-loss-sSEED: the loss too, so a loss sweep's runs are told apart in the MLflow UI."""
    return f"{cfg.model['name']}-w{cfg.window}-{cfg.target}-{cfg.loss['name']}-s{cfg.seed}"


def check(cfg: RunConfig) -> None:
    """Fail fast on a configuration that cannot run: before data is made or a run is opened."""
    targets_of(cfg.target)
    if cfg.mode not in ("train", "evaluate"):
        raise ValueError(f"mode={cfg.mode!r}: use train or evaluate")
    if cfg.mode == "evaluate" and not cfg.init_from:
        raise ValueError("mode=evaluate needs init_from=<MLflow run id> of the run to score")
    if short := window_shortfall(cfg.model, cfg.window, min_window):
        raise ValueError(f"model {short}; got window={cfg.window}")
    make_loss(cfg.loss)
    for split in cfg.eval.splits:
        if split not in ("train", "val", "test"):
            raise ValueError(f"eval.splits has {split!r}: use train, val or test")


def resolve_init_from(cfg: RunConfig) -> str | None:
    """The run id that `init_from` names.

    `init_from` is a run id, or `dataset:NAME`: the newest finished training run of the same model,
    window, loss, target and seed on dataset NAME that did not start from another run (what a sweep file
    can name before that run exists, e.g. the finetune sweep's `init_from: dataset:cpu`).
    """
    ref = cfg.init_from
    if not ref or not str(ref).startswith("dataset:"):
        return ref
    source = str(ref).split(":", 1)[1]
    want = {
        record.MODEL_TAG: cfg.model["name"],
        record.WINDOW_TAG: str(cfg.window),
        record.LOSS_TAG: cfg.loss["name"],
        record.TARGET_TAG: cfg.target,
        record.SEED_TAG: str(cfg.seed),
        record.DATASET_TAG: source,
        record.MODE_TAG: "train",
    }
    query = " and ".join(f"tags.`{k}` = '{v}'" for k, v in want.items())
    runs = [
        r
        for r in tracking.runs_frame(cfg.mlflow.experiment, filter_string=query)
        if r["status"] == "FINISHED" and record.INIT_FROM_TAG not in r["tags"]
    ]
    if not runs:
        raise ValueError(
            f"init_from={ref}: no finished training run of {run_name(cfg)} on dataset {source!r}; "
            "train it first (e.g. sweep=loss)"
        )
    return runs[0]["run_id"]  # newest first


def check_source_run(cfg: RunConfig, run_id: str) -> None:
    """The run `init_from` names must be this run's model and window, and (scoring) its target, or
    (fine-tuning) as many outputs: ConfigError naming both sides and the fix, before a run is opened."""
    tags = tracking.run_tags(run_id)
    if tags is None:
        store = cfg.mlflow.tracking_uri or "the default store"
        raise ConfigError(f"init_from={run_id}: run not found in {store} (mlflow.tracking_uri)")
    source = {"model": tags.get(record.MODEL_TAG), "window": tags.get(record.WINDOW_TAG),
              "target": tags.get(record.TARGET_TAG)}
    wanted = {"model": cfg.model["name"], "window": str(cfg.window), "target": cfg.target}
    keys = ["model", "window"]
    if cfg.mode == "evaluate":
        keys.append("target")  # a model scored on another target than it predicts gives nonsense silently
    elif source["target"] and len(targets_of(source["target"])) != len(targets_of(cfg.target)):
        keys.append("target")  # fine-tuning needs as many outputs
    wrong = [k for k in keys if source[k] is not None and source[k] != wanted[k]]
    if wrong:
        raise ConfigError(
            f"init_from={run_id} is a run of {source['model']} at window {source['window']} for target "
            f"{source['target']}; this run asks for {', '.join(f'{k}={wanted[k]}' for k in wrong)}: set "
            + " ".join(f"{k}={source[k]}" for k in wrong)
        )


@dataclass
class Job:
    """One configuration with everything its config leaves open resolved (what `prepare` returns).

    precision: what training autocasts to (fp32 | bf16 | fp16; an evaluation run scores in fp32);
    init_run: the run id `init_from` resolves to (None: a fresh model);
    identity: {"init_from", "device", "precision", ...}, hashed with the config into `config_hash`."""

    cfg: RunConfig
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


def not_applicable(cfg: RunConfig, log=print) -> dict | None:
    """In a sweep with `skip_unsupported_window`, a window the model does not accept ends here."""
    short = cfg.skip_unsupported_window and window_shortfall(cfg.model, cfg.window, min_window)
    if short:
        log(f"not applicable: {run_name(cfg)} ({short})")
        return {"status": "not_applicable", "run_id": None, "metrics": {}}
    return None


def prepare(cfg: RunConfig) -> Job:
    """Check the config and resolve what it leaves open, before a run is opened.

    The configuration hash covers the resolved source run (not `dataset:NAME`: retraining the source
    makes a new identity), the device type and the autocast dtype (a GPU bf16 run is not a CPU fp32 run).
    """
    started_at = time.time()
    check(cfg)
    tracking.configure(cfg.mlflow.tracking_uri)
    experiment_id = tracking.ensure_experiment(cfg.mlflow.experiment)
    device = pick_device(cfg.trainer.device)
    # an evaluation run only scores, in float32 (evaluate_split runs no autocast)
    trainer = cfg.trainer
    precision = precision_name(device, trainer.amp, trainer.cpu_amp) if cfg.mode == "train" else "fp32"
    init_run = resolve_init_from(cfg)
    if init_run:
        check_source_run(cfg, init_run)
    ds = ensure_dataset(cfg.dataset)
    check_dataset_fits(cfg, ds)
    # the dataset's content digest: a regenerated dataset with other bytes is a new run
    identity = {
        "init_from": init_run,
        "device": device.type,
        "precision": precision,
        "dataset_digest": ds.content_digest,
    }
    return Job(
        cfg,
        targets_of(cfg.target),
        device,
        precision,
        init_run,
        ds,
        identity,
        config_hash(plain(cfg), identity),
        experiment_id,
        started_at,
    )


def check_dataset_fits(cfg: RunConfig, ds: StoredDataset) -> None:
    """DatasetError, before a run opens, when an experiment the run reads is too short for it (training
    and validation experiments must hold a window, scored ones more than 2·eval.margin samples; a
    recording is named by its file), or when an evaluation run would score nothing (a split of
    eval.splits without experiments)."""

    def named(exp_id: str) -> str:
        source = ds.experiment(exp_id).get("source_file")
        return f"experiment {exp_id}" + (f" (from {source})" if source else "")

    def n_samples(exp_id: str) -> int:
        return int(ds.experiment(exp_id)["n_samples"])

    where = f"dataset {ds.path.name}"
    if cfg.mode == "train":
        for split in ("train", "val"):
            for exp_id in ds.experiment_ids(split):
                if n_samples(exp_id) < cfg.window:
                    raise DatasetError(
                        f"{where}: {named(exp_id)} of the {split} split has {n_samples(exp_id)} samples, "
                        f"fewer than window={cfg.window}; use a shorter window or leave the file out"
                    )
    margin = cfg.eval.margin
    for split in cfg.eval.splits:
        ids = ds.experiment_ids(split)[: cfg.eval.max_experiments]
        if not ids and cfg.mode == "evaluate":
            raise DatasetError(
                f"{where} has no {split} experiments, so eval.splits={list(cfg.eval.splits)} scores nothing; "
                f"choose a split that has experiments (python -m motorsweep.data info) or change "
                f"dataset.split"
            )
        for exp_id in ids:
            if n_samples(exp_id) <= 2 * margin:
                raise DatasetError(
                    f"{where}: {named(exp_id)} of the {split} split has {n_samples(exp_id)} samples, too "
                    f"short to score with eval.margin={margin} (needs more than {2 * margin}); use a "
                    f"smaller eval.margin or leave the file out"
                )


def resume_or_skip(job: Job, log=print) -> dict | None:
    """The finished run of this identity as a "skipped" result, or None when the job must run."""
    previous = tracking.previous_runs(job.experiment_id, job.config_hash)
    if previous is None or job.cfg.force:
        return None
    log(f"skip {job.name}: finished run {previous.info.run_id} has configuration hash {job.config_hash}")
    return {"status": "skipped", "run_id": previous.info.run_id, "metrics": dict(previous.data.metrics)}


def setup(job: Job):
    """Seeds, threads and the model to train or score: (model on the device, normaliser, precision of
    the weights: this run's when it trains, the source run's when it only scores)."""
    threads = job.cfg.trainer.threads
    if threads:
        torch.set_num_threads(threads)
        diag_kernels.set_threads(threads)  # the recurrence kernels share the budget
    seed_everything(job.cfg.seed)
    # Gradients through a recurrence decay like u**k (the diagonal RNN starts at |u| ~ 0.01) and reach
    # float32's denormal range within a few dozen steps, where x86 arithmetic is ~100x slower: the
    # convolutions' backward got 3-4x slower. Flushing denormals to zero changes no meaningful digit.
    torch.set_flush_denormal(True)
    cfg = job.cfg
    if not job.init_run:
        normaliser = Normaliser.from_dataset(job.dataset, "train")  # min/max from the manifest: no pass
        model = build_model(cfg.model, cfg.window, len(INPUTS), len(job.targets))
        return model.to(job.device), normaliser, job.precision
    model, normaliser, spec = load_run_model(job.init_run, job.device)
    if spec["window"] != cfg.window or spec["model"]["name"] != cfg.model["name"]:
        raise ValueError(
            f"init_from={job.init_run} is a run of {spec['model']['name']} at window "
            f"{spec['window']}; this run asks for {cfg.model['name']} at {cfg.window}"
        )
    weights = job.precision if cfg.mode == "train" else spec.get("precision", "unrecorded")
    return model, normaliser, weights


def train(job: Job, run, model, normaliser: Normaliser, log=print) -> TrainResult:
    """Fit `model` on the train split (normalised with `normaliser`, the source run's when fine-tuning)
    with early stopping on the validation loss of a fixed draw of val_windows windows; log each epoch and
    the run's costs. Raises NonFiniteLoss (the caller marks the run failed)."""
    cfg, tcfg = job.cfg, job.cfg.trainer
    # kept for the process's next job on this dataset (a sweep's worker): read-only from here on
    norm_split = {s: kept_normalised_arrays(job.dataset, s, normaliser) for s in ("train", "val")}
    in_idx, tgt_idx = channel_index(list(INPUTS)), channel_index(job.targets)
    train_ds = WindowDataset(norm_split["train"], in_idx, tgt_idx, cfg.window, tcfg.train_stride)
    val_ds = WindowDataset(norm_split["val"], in_idx, tgt_idx, cfg.window, 1)
    log_times: list[float] = []

    def on_epoch(rec: dict) -> None:
        t = time.perf_counter()
        run.log_metrics({k: v for k, v in rec.items() if k != "epoch"}, step=rec["epoch"])
        log_times.append(time.perf_counter() - t)

    result = fit(
        model,
        make_loss(cfg.loss),
        train_ds,
        val_ds,
        tcfg,
        job.device,
        cfg.seed,
        on_epoch=on_epoch,
        nan_at_step=cfg.debug.nan_at_step,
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
    run.set_tags({record.STOPPED_TAG: result.stopped})
    return result


def save(job: Job, run, model, normaliser, weights_precision: str) -> None:
    """The model in its run (`record.save_run_model`), its MLflow model's input example a window of the
    training split as the model sees it."""
    ds, window = job.dataset, job.cfg.window
    x0 = ds.load(ds.experiment_ids("train")[0])[:window, channel_index(list(INPUTS))]
    spec = record.model_spec(job.cfg.model, window, job.targets, weights_precision)
    record.save_run_model(run, model, normaliser, spec, normaliser.transform(x0, INPUTS).T[None])


def evaluate(job: Job, run, model, normaliser, log=print) -> dict[str, float]:
    """Score every split of `eval.splits` in physical units; log the final metrics, the SC-SMAPE pairs
    and the prediction example. Returns the final metrics (`evaluate.split_metrics`)."""
    ecfg = job.cfg.eval
    final: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for split in ecfg.splits:
            exps = job.dataset.arrays(split)
            if ecfg.max_experiments is not None:
                exps = exps[: ecfg.max_experiments]
            if not exps:
                log(f"  {split}: no experiments, not scored")
                continue
            scores = evaluate_split(
                model, exps, normaliser, ecfg, window=job.cfg.window, targets=job.targets, device=job.device
            )
            final.update(split_metrics(split, scores))
            log(
                f"  {split}: "
                + "  ".join(
                    f"{t} MAE {m['mae']:.4g} SMAPE {m['smape']:.3g}% R2 {m['r2']:.4g}"
                    for t, m in scores.metrics.items()
                )
            )
            for path in write_split_arrays(split, scores, Path(tmp)):
                run.log_artifact(path, path.parent.relative_to(tmp).as_posix())
            if scores.example is not None and split == ecfg.splits[-1]:
                title = f"{job.name} ({split}, first experiment)"
                fig = prediction_figure(scores.example, title, ecfg.figure_seconds)
                run.log_figure(fig, record.prediction_figure_artifact(split))
                close_figure(fig)
    run.log_metrics(final)
    return final


def run_job(cfg: dict, sweep_dir: str | None = None, log=print) -> dict:
    """Train (or evaluate) one configuration and log it to MLflow.

    cfg: the resolved run configuration (`config.resolved`), typed here (`config.typed`); log: where the
    progress lines go. Returns {"status": "finished" | "skipped" | "failed" | "not_applicable", "run_id",
    "metrics"}, and "reason" (the error's message) when failed. The dataset is opened (checksums and
    values verified) before anything is logged. One configuration hash runs in one process at a time:
    another process waits, then finds the finished run and skips.
    """
    cfg = typed(cfg)
    if (done := not_applicable(cfg, log)) is not None:
        return done
    job = prepare(cfg)
    with file_lock(lock_path(job.config_hash, tracking.lock_root(cfg.mlflow.tracking_uri)), waiting=log):
        return run_prepared(job, sweep_dir, log)


def run_prepared(job: Job, sweep_dir: str | None = None, log=print) -> dict:
    """run_job once the job is prepared and its lock held: skip, or set up, train, save and evaluate."""
    cfg = job.cfg
    if (done := resume_or_skip(job, log)) is not None:
        return done
    model, normaliser, weights_precision = setup(job)
    n_params = sum(p.numel() for p in model.parameters())
    parent = tracking.parent_run_id(sweep_dir)
    tags = record.run_tags(cfg, config_hash=job.config_hash, device=job.device.type,
                           precision=weights_precision, dataset=job.dataset, init_run=job.init_run)
    with tracking.RunLogger(job.experiment_id, job.name, tags, parent) as run:
        run.log_params(tracking.key_params(plain(cfg)))
        tracking.log_dataset_input(run, job.dataset)
        run.log_metrics({record.N_PARAMS: float(n_params)})
        run.log_dict(plain(cfg), record.CONFIG_FILE)
        log(
            f"run {run.run_id}: {job.name} on {job.device} ({job.precision}), {n_params:,} parameters, "
            f"dataset {job.dataset.path.name}"
        )
        if cfg.mode == "train":
            try:
                train(job, run, model, normaliser, log)
            except NonFiniteLoss as err:
                run.fail(f"non-finite loss: {err}")
                log(f"run {run.run_id} failed: {err}")
                return {"status": "failed", "run_id": run.run_id, "metrics": {}, "reason": str(err)}
        save(job, run, model, normaliser, weights_precision)
        final = evaluate(job, run, model, normaliser, log)
    return {"status": "finished", "run_id": run.run_id, "metrics": final}
