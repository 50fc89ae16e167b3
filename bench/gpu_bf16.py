"""bf16 autocast against float32 on the smoke sweep: is bf16 exact enough for each of the 14 models?

    python bench/gpu_bf16.py [--device cuda] [--models all] [--dataset tiny] [--trainer smoke] [--seed 0]

The demo sweep's jobs (all 14 models at W = 100, all three targets, the smoke trainer, the TV-MSE loss,
the tiny dataset, generated here if missing), each trained twice from the same seed, once in float32
and once under bf16 autocast, then scored in float32 on the test split. Prints the mean test MAE,
SMAPE and R^2 of both and their difference, and each training's wall time. No MLflow: it runs the
trainer and the scoring directly, so an offline CUDA machine needs only what bench/gpu_check.sh needs.
On CPU the bf16 column autocasts where the CPU has bf16 in hardware (`trainer.cpu_amp`); elsewhere both
columns are float32 (a dry run: they agree exactly). `--trainer study` trains to the plateau, which is
the comparison that counts: the smoke trainer's few steps leave models whose metrics move a lot with
any change of round-off.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch
from omegaconf import OmegaConf

from motorsweep import paths
from motorsweep.config import EvalConfig, TrainerConfig
from motorsweep.data import Normaliser, WindowDataset, ensure_dataset, normalised_arrays
from motorsweep.losses import make_loss
from motorsweep.models import MODELS, build_model
from motorsweep.signals import INPUTS, TARGETS, channel_index
from motorsweep.train.evaluate import evaluate_split
from motorsweep.train.loop import fit, precision_name

WINDOW = 100


def trainer(device: str, amp: bool, name: str = "smoke") -> TrainerConfig:
    """conf/trainer/<name>.yaml as a TrainerConfig, on `device`, autocast (on CPU too) as asked."""
    node = OmegaConf.load(paths.CONF_DIR / "trainer" / f"{name}.yaml")
    cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainerConfig), node))
    cfg.device, cfg.amp, cfg.cpu_amp, cfg.progress = device, amp, amp, False
    return cfg


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--models", default="all", help="comma-separated model keys, or all")
    ap.add_argument("--dataset", default="tiny")
    ap.add_argument("--trainer", default="smoke", help="a conf/trainer preset: smoke, cpu, study, ...")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("gpu_bf16: no CUDA device", file=sys.stderr)
        return 2
    device = torch.device(args.device)
    keys = list(MODELS) if args.models == "all" else args.models.split(",")
    ds = ensure_dataset(args.dataset)
    normaliser = Normaliser.from_dataset(ds, "train")
    loss_fn = make_loss({"name": "tv_mse"})  # conf/loss/tv_mse.yaml fills its options
    in_idx, tgt_idx = channel_index(list(INPUTS)), channel_index(list(TARGETS))
    arrays = {s: normalised_arrays(ds, s, normaliser) for s in ("train", "val")}
    tcfgs = {amp: trainer(args.device, amp, args.trainer) for amp in (False, True)}
    train_ds = WindowDataset(arrays["train"], in_idx, tgt_idx, WINDOW, tcfgs[False].train_stride)
    val_ds = WindowDataset(arrays["val"], in_idx, tgt_idx, WINDOW, 1)
    test = ds.arrays("test")
    names = [precision_name(device, amp, cpu=amp) for amp in (False, True)]
    print(
        f"{args.dataset} dataset, W = {WINDOW}, targets {', '.join(TARGETS)}, {args.trainer} trainer, "
        f"seed {args.seed}, device {device}: mean over the targets of the test split's metrics"
    )
    head = f"{'model':<24}"
    for metric in ("MAE", "SMAPE %", "R2"):
        head += f" | {metric + ' ' + names[0]:>13} {names[1]:>8} {'diff':>8}"
    print(head + f" | {'train s ' + names[0]:>12} {names[1]:>6}")
    print("-" * len(head))
    for key in keys:
        scores, secs = {}, {}
        for amp in (False, True):
            torch.manual_seed(args.seed)
            model = build_model({"name": key}, WINDOW, len(INPUTS), len(TARGETS))
            t0 = time.perf_counter()
            fit(
                model, loss_fn, train_ds, val_ds, tcfgs[amp], device, args.seed, log=lambda _: None
            )  # best weights
            secs[amp] = time.perf_counter() - t0
            s = evaluate_split(
                model, test, normaliser, EvalConfig(), window=WINDOW, targets=TARGETS, device=device
            )
            scores[amp] = {
                m: float(np.mean([v[m] for v in s.metrics.values()])) for m in ("mae", "smape", "r2")
            }
        line = f"{key:<24}"
        for m in ("mae", "smape", "r2"):
            a, b = scores[False][m], scores[True][m]
            line += f" | {a:13.4g} {b:8.4g} {b - a:+8.2g}"
        print(line + f" | {secs[False]:12.1f} {secs[True]:6.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
