"""The paper's claims tested on tracked runs: paired differences over seeds, a 95 % interval, a verdict.

Each claim compares two sides (a model, a loss, a family, a fine-tuned model) on one test metric. The
sides are paired by seed: side A's seed s against side B's seed s, trained on the same data with the same
budget. The difference d_s = A_s − B_s; its mean over n seeds, and a 95 % Student-t interval
mean ± t(0.975, n−1) · sd / √n (sd with ddof = 1).

Verdicts, for "A beats B" (lower is better for MAE and SMAPE, higher for R²):
  holds          the interval lies wholly on A's better side of 0
  contradicted   the interval lies wholly on A's worse side of 0
  inconclusive   the interval contains 0, fewer than 2 seeds pair up, or a compared run stopped at
                 its step cap instead of at a plateau (its model had not converged)
"Matches or beats" (non-inferiority, the diagonal vs the full recurrence) holds when the worse-side end of
the interval is within 5 % of side B's mean, and is contradicted when the whole interval is worse by more.

Each row also has the paired t-test's p-value, two-sided, so that p < 0.05 exactly where the interval
excludes 0 (for "matches or beats": twice the one-sided p against the margin, below 0.05 exactly where it
holds), and that p adjusted by Holm's method over the rows of the same claim and metric (C1: 13 models;
C2: its three parts), as a claim of several comparisons needs: a row whose interval excludes 0 while its
Holm p is 0.05 or more does not survive the correction. The verdicts follow the interval alone.

A side's value for one seed is the mean over i_d, i_q and torque of `test/<target>/<metric>`: from one
multi-output run (target=all), else from the three single-output runs of that seed. Models that ran at
several windows are compared at the window with the lowest validation SMAPE (mean over seeds), the
paper's selection rule.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from motorsweep import record
from motorsweep.models import MODELS, label
from motorsweep.report.collect import RunRecord
from motorsweep.report.tables import (
    Table,
    comparable_across_losses,
    finetune_selection,
    loss_options,
    one_protocol,
    pick_dataset,
    sig,
    to_html,
    to_latex,
    to_markdown,
)
from motorsweep.signals import TARGETS

DIAG = "encdec_diag_birnn_skip"
LOWER_IS_BETTER = {"mae": True, "smape": True, "smape_top_sc": True, "r2": False}
METRIC_LABEL = {"mae": "MAE", "smape": "SMAPE (%)", "smape_top_sc": "SMAPE, top-quartile SC (%)", "r2": "R²"}
NONINFERIORITY_MARGIN = 0.05  # of side B's mean
CAPPED = ("cap", "epochs")  # motorsweep.stopped values of a run that ran out of budget, not patience
CSV_COLUMNS = [
    "claim", "metric", "a", "b", "n_seeds", "mean_a", "mean_b", "diff", "ci_low", "ci_high",
    "verdict", "why", "n_capped", "paper_a", "paper_b", "run_ids", "p_value", "p_holm",
]  # fmt: skip

# The paper's printed numbers (its Tables 2-4), means over i_d, i_q and torque where it gives targets.
# They are context, not a target: some do not belong to the rows they are printed under.
_PAPER_T2 = {  # model: (MAE, SMAPE %, R²), validation split of the simulated data
    "ffnn_shallow": (77.76, 9.79, -0.59),
    "ffnn_deep": (78.91, 8.53, -0.39),
    "rnn_shallow": (77.97, 8.5, -0.3),
    "rnn_deep": (78.26, 7.76, -0.35),
    "lstm_shallow": (79.39, 6.41, -0.26),
    "lstm_deep": (79.58, 6.29, -0.11),
    "cnn_shallow": (79.51, 6.22, -0.13),
    "cnn_deep": (79.69, 6.13, -0.14),
    "encdec_shallow": (80.63, 5.02, 0.08),
    "encdec_deep": (81.21, 4.57, 0.29),
    "encdec_skip": (28.96, 3.71, 0.42),
    "encdec_rnn_skip": (28.18, 3.42, 0.43),
    "encdec_birnn_skip": (27.96, 3.31, 0.41),
    "encdec_diag_birnn_skip": (26.88, 1.09, 0.95),
}
_PAPER_T3 = {  # loss: per target (MAE, SMAPE %, R²)
    "mse": [(28.1351, 0.9702, 0.6572), (26.8912, 2.3925, 0.9507), (26.2321, 1.5839, 0.9247)],
    "tv_mse": [(27.9123, 0.4619, 0.9224), (26.5234, 1.9014, 0.9631), (26.1978, 0.9193, 0.9652)],
}
_PAPER_T4 = {  # side: per target (MAE, SMAPE %, R²), the real sensor test set
    "simulated": [(39.8392, 4.1029, 0.3829), (47.3818, 6.3729, 0.4113), (38.5628, 3.8128, 0.4997)],
    "fine-tuned": [(35.3167, 2.6429, 0.5637), (42.9472, 5.2841, 0.4936), (32.3819, 2.3891, 0.6017)],
}
_COL = {"mae": 0, "smape": 1, "r2": 2}


def _paper_mean(rows: list[tuple[float, float, float]], metric: str) -> float | None:
    if metric not in _COL:
        return None
    return float(np.mean([r[_COL[metric]] for r in rows]))


def t_quantile(p: float, df: int) -> float:
    """The p-quantile of Student's t with `df` degrees of freedom."""
    from scipy.stats import t

    return float(t.ppf(p, df))


@dataclass(frozen=True)
class Paired:
    """Mean of the paired differences A − B over seeds and its 95 % Student-t interval."""

    n: int
    diff: float
    ci_low: float
    ci_high: float

    @staticmethod
    def of(a: list[float], b: list[float], level: float = 0.95) -> Paired:
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        n = len(d)
        if n == 0:
            return Paired(0, math.nan, math.nan, math.nan)
        mean = float(d.mean())
        if n < 2:
            return Paired(n, mean, math.nan, math.nan)
        half = t_quantile(0.5 + level / 2, n - 1) * float(d.std(ddof=1)) / math.sqrt(n)
        return Paired(n, mean, mean - half, mean + half)


@dataclass
class SideValues:
    """One side of a comparison: per seed its value and the runs behind it; its label."""

    name: str
    values: dict[int, float] = field(default_factory=dict)
    runs: dict[int, list[str]] = field(default_factory=dict)
    capped: dict[int, bool] = field(default_factory=dict)
    detail: str = ""  # e.g. "W = 100" or "best of family per seed: ..."


@dataclass
class ClaimRow:
    claim: str
    text: str
    metric: str
    a: str
    b: str
    n_seeds: int
    mean_a: float
    mean_b: float
    diff: float
    ci_low: float
    ci_high: float
    verdict: str
    why: str
    n_capped: int
    paper_a: float | None
    paper_b: float | None
    run_ids: list[str]
    p_value: float = math.nan  # the paired t-test's (p_value())
    p_holm: float = math.nan  # p_value Holm-adjusted over the rows of the same claim and metric (holm())


# ---- sides ----------------------------------------------------------------------------------------------


def _newest(records: Iterable[RunRecord]) -> list[RunRecord]:
    """The newest finished run per (model, window, loss, target, seed, mode)."""
    seen: dict[tuple, RunRecord] = {}
    for r in sorted(records, key=lambda r: -r.start_time):
        if r.finished and r.seed is not None:
            seen.setdefault((r.model, r.window, r.loss, r.target, r.seed, r.mode), r)
    return list(seen.values())


def _per_seed(runs: list[RunRecord], split: str, metric: str) -> dict[int, tuple[float, list[RunRecord]]]:
    """seed -> (mean over the three targets of `<split>/<target>/<metric>`, runs used): a target=all run,
    else the three single-output runs; a seed with neither complete is left out."""
    out: dict[int, tuple[float, list[RunRecord]]] = {}
    for seed in sorted({r.seed for r in runs}):
        mine = [r for r in runs if r.seed == seed]
        multi = [r for r in mine if r.target == "all"]
        single: dict[str, RunRecord] = {}
        for r in mine:  # the first of a target: `_newest` lists the newest first
            if r.target in TARGETS:
                single.setdefault(r.target, r)
        per_target = {t: multi[0] for t in TARGETS} if multi else single
        if len(per_target) < len(TARGETS):
            continue
        try:
            values = [per_target[t].metrics[record.score_name(split, t, metric)] for t in TARGETS]
            value = float(np.mean(values))
        except KeyError:
            continue
        out[seed] = (value, list({r.run_id: r for r in per_target.values()}.values()))
    return out


def _side(name: str, chosen: dict[int, tuple[float, list[RunRecord]]], detail: str = "") -> SideValues:
    side = SideValues(name, detail=detail)
    for seed, (value, runs) in chosen.items():
        side.values[seed] = value
        side.runs[seed] = [r.run_id for r in runs]
        side.capped[seed] = any(r.stopped in CAPPED for r in runs)
    return side


def best_window(runs: list[RunRecord], model: str) -> int | None:
    """The window of `model` with the lowest validation SMAPE (mean over targets, then seeds)."""
    scores = {}
    for w in sorted({r.window for r in runs if r.model == model and r.window is not None}):
        vals = _per_seed([r for r in runs if r.model == model and r.window == w], "val", "smape")
        if vals:
            scores[w] = float(np.mean([v for v, _ in vals.values()]))
    return min(scores, key=lambda w: (scores[w], w)) if scores else None


def model_side(runs: list[RunRecord], model: str, metric: str) -> SideValues:
    """A model's per-seed test values at its best window (trained runs on simulation)."""
    runs = one_protocol([r for r in runs if r.model == model])
    w = best_window(runs, model)
    mine = [r for r in runs if r.window == w]
    return _side(label(model), _per_seed(mine, "test", metric), f"W = {w}" if w is not None else "")


def family_side(runs: list[RunRecord], models: list[str], name: str, metric: str) -> SideValues:
    """Per seed, the family member with the lowest validation SMAPE (at its best window): its test value.
    A seed counts only when every member was scored at it: the best of part of a family is not the
    family's best (a sweep of a few arms leaves the row without seeds, and the detail names who is
    missing)."""
    side = SideValues(name)
    picks, missing = [], set()
    member = {m: one_protocol([r for r in runs if r.model == m]) for m in models}
    windows = {m: best_window(member[m], m) for m in models}  # one per member, not per seed
    for seed in sorted({r.seed for r in runs if r.model in models}):
        scored = []
        for m in models:
            mine = [r for r in member[m] if r.window == windows[m] and r.seed == seed]
            val, test = _per_seed(mine, "val", "smape"), _per_seed(mine, "test", metric)
            if seed in val and seed in test:
                scored.append((val[seed][0], m, test[seed]))
            else:
                missing.add(m)
        if len(scored) == len(models):
            _, m, (value, used) = min(scored, key=lambda x: x[0])
            side.values[seed], side.runs[seed] = value, [r.run_id for r in used]
            side.capped[seed] = any(r.stopped in CAPPED for r in used)
            picks.append(f"seed {seed}: {label(m)}")
    details = ["best on validation per seed (" + "; ".join(picks) + ")"] if picks else []
    if missing:
        names = ", ".join(label(m) for m in models if m in missing)
        details.append(f"seeds where not every member ran are left out; missing at some: {names}")
    side.detail = "; ".join(details)
    return side


# ---- verdicts ---------------------------------------------------------------------------------------------


def verdict(
    p: Paired, metric: str, noninferior: bool = False, mean_b: float = math.nan, n_capped: int = 0
) -> tuple[str, str]:
    """(verdict, why) for the claim "A beats B" (or "A matches or beats B" when `noninferior`)."""
    if p.n < 2:
        return "inconclusive", f"{p.n} paired seed{'s' * (p.n != 1)}: no interval"
    if not (math.isfinite(p.ci_low) and math.isfinite(p.ci_high)):
        return "inconclusive", f"{p.n} paired seeds, a value not finite (e.g. R² of a constant target)"
    sign = -1.0 if LOWER_IS_BETTER[metric] else 1.0
    # better-side and worse-side ends of the interval, as "how much A is better than B"
    gain_low, gain_high = sorted((sign * p.ci_low, sign * p.ci_high))
    if noninferior:
        margin = NONINFERIORITY_MARGIN * abs(mean_b)
        if gain_low > -margin:
            result = "holds", f"worse by at most {sig(-gain_low, 3)} < 5 % of B ({sig(margin, 3)})"
        elif gain_high < -margin:
            result = "contradicted", f"worse by more than 5 % of B ({sig(margin, 3)})"
        else:
            result = "inconclusive", "the interval reaches past the 5 % margin"
    elif gain_low > 0:
        result = "holds", "the interval excludes 0 on A's better side"
    elif gain_high < 0:
        result = "contradicted", "the interval excludes 0 on A's worse side"
    else:
        result = "inconclusive", "the interval contains 0"
    if n_capped and result[0] != "inconclusive":
        return "inconclusive", f"{n_capped} run(s) hit the step cap ({result[0]} otherwise)"
    if n_capped:
        return "inconclusive", result[1] + f"; {n_capped} run(s) hit the step cap"
    return result


def p_value(p: Paired, metric: str, noninferior: bool = False, mean_b: float = math.nan) -> float:
    """The paired t-test's p-value, read off the 95 % interval (so it agrees with `verdict`): two-sided for
    a difference of 0; for "matches or beats", twice the one-sided p of "worse by the 5 % margin or more".
    NaN where the interval is."""
    if p.n < 2 or not (math.isfinite(p.ci_low) and math.isfinite(p.ci_high)):
        return math.nan
    from scipy.stats import t

    se = (p.ci_high - p.ci_low) / (2 * t_quantile(0.975, p.n - 1))
    if noninferior:  # H0: A worse than B by the margin or more; its statistic, as "A's gain + margin"
        sign = -1.0 if LOWER_IS_BETTER[metric] else 1.0
        excess = sign * p.diff + NONINFERIORITY_MARGIN * abs(mean_b)
        if se == 0:
            return 0.0 if excess > 0 else 1.0
        return min(1.0, 2 * float(t.sf(excess / se, p.n - 1)))
    if se == 0:
        return 0.0 if p.diff != 0 else 1.0
    return float(2 * t.sf(abs(p.diff) / se, p.n - 1))


def holm(ps: list[float]) -> list[float]:
    """Holm's step-down adjustment of `ps` (NaNs stay NaN and do not count among the comparisons)."""
    order = sorted((i for i, x in enumerate(ps) if math.isfinite(x)), key=lambda i: ps[i])
    out, running = [math.nan] * len(ps), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * ps[i]))
        out[i] = running
    return out


def _adjust_within_claims(rows: list[ClaimRow]) -> list[ClaimRow]:
    """Set each row's p_holm over the rows of its claim (C2a-c as one) and metric."""
    families: dict[tuple[str, str], list[ClaimRow]] = {}
    for r in rows:
        families.setdefault((r.claim.rstrip("abc"), r.metric), []).append(r)
    for family in families.values():
        for r, adjusted in zip(family, holm([r.p_value for r in family]), strict=True):
            r.p_holm = adjusted
    return rows


def compare(
    claim: str,
    text: str,
    a: SideValues,
    b: SideValues,
    metric: str,
    paper: tuple = (None, None),
    noninferior: bool = False,
) -> ClaimRow:
    """One claims row: the seeds both sides have, paired."""
    seeds = sorted(set(a.values) & set(b.values))
    va, vb = [a.values[s] for s in seeds], [b.values[s] for s in seeds]
    p = Paired.of(va, vb)
    mean_b = float(np.mean(vb)) if vb else math.nan
    n_capped = sum(a.capped.get(s, False) for s in seeds) + sum(b.capped.get(s, False) for s in seeds)
    v, why = verdict(p, metric, noninferior, mean_b, n_capped)
    runs = sorted({rid for s in seeds for rid in a.runs[s] + b.runs[s]})
    name_a = a.name + (f" ({a.detail})" if a.detail else "")
    name_b = b.name + (f" ({b.detail})" if b.detail else "")
    return ClaimRow(
        claim, text, metric, name_a, name_b, p.n, float(np.mean(va)) if va else math.nan, mean_b,
        p.diff, p.ci_low, p.ci_high, v, why, n_capped, paper[0], paper[1], runs,
        p_value(p, metric, noninferior, mean_b),
    )  # fmt: skip


# ---- the claims -------------------------------------------------------------------------------------------

STUDY_SWEEP = "claims"
NO_RUNS = (
    "No claim has two seeds to pair yet (claims.md lists what the runs give): `make study` (or "
    "`python -m motorsweep sweep=claims`) runs every side with three seeds."
)


def study_runs(records: list[RunRecord]) -> list[RunRecord]:
    """The runs the claims are tested on: those of the claims sweep when there are any (one budget, one
    dataset, the same seeds on every side), else all."""
    mine = [r for r in records if r.sweep == STUDY_SWEEP]
    return mine or records


def stop_note(records: list[RunRecord]) -> str | None:
    """How the trained runs the claims compare ended (`motorsweep.stopped`), e.g. "How the 48 trained runs
    ended: 0 by early stopping, 14 at a plateau at the step cap, 34 at the step cap while still improving";
    None when none trained. `records`: the comparable runs (`comparable_runs`), of which, as the claims
    do, only the newest finished run of each configuration counts."""
    newest = [r for sensor in (False, True) for r in _newest(x for x in records if x.sensor == sensor)]
    trained = [r for r in newest if r.mode == "train" and r.stopped]
    if not trained:
        return None
    capped = sum(r.stopped in CAPPED for r in trained)
    plateau = sum(r.stopped == "plateau" for r in trained)
    early = sum(r.stopped == "early_stopping" for r in trained)
    runs = f"{len(trained)} trained run{'s' * (len(trained) > 1)}"
    return (f"How the {runs} ended: {early} by early stopping, {plateau} at a plateau "
            f"at the step cap, {capped} at the step cap while still improving (capped).")


def comparable_runs(records: list[RunRecord], dataset: str | None, notes: Table) -> list[RunRecord]:
    """The runs both sides of every claim may come from: on simulation, one dataset and the runs trained
    and scored alike (the report's comparability rule: equal settings and `{split}/n_steps`); on the
    sensor domain, evaluation and fine-tune runs scored alike. What is left out is noted on `notes`."""
    sim = [r for r in records if r.mode == "train" and not r.init_from and not r.sensor]
    dataset, ds_note = pick_dataset(sim, dataset)
    if ds_note:
        notes.note(ds_note)
    sim = comparable_across_losses(notes, [r for r in sim if r.dataset == dataset], ("val", "test"),
                                   who="simulation")
    variant = loss_options(r for r in sim if r.loss == "tv_mse")
    if variant:
        notes.note(f"The TV-weighted MSE runs compared were trained with {variant}.")
    # C4 fine-tunes the DiagBiRNN-Skip that C1 and C3 compare: the sensor runs at its window, paired by
    # source run as Table 4 pairs them
    diag = one_protocol(_newest(r for r in sim if r.loss == "tv_mse" and r.model == DIAG))
    window = best_window(diag, DIAG)
    if window is None:  # no simulation runs to choose by: the window most sensor runs have
        counts = Counter(r.window for r in records if r.model == DIAG and r.sensor and r.finished)
        window = max(sorted(counts, key=str), key=lambda w: counts[w]) if counts else None
    _, evaluated, tuned, _, ds_note = finetune_selection(notes, records, window, who="sensor domain")
    if ds_note:
        notes.note(f"sensor domain: {ds_note}")
    return sim + evaluated + tuned


def claims(
    records: list[RunRecord], dataset: str | None = None, notes: Table | None = None
) -> list[ClaimRow]:
    """Rows for C1-C5 from `records`, compared only where comparable (`comparable_runs`; its notes go on
    `notes` when given)."""
    records = comparable_runs(records, dataset, notes if notes is not None else claims_table([]))
    tv = _newest(r for r in records if not r.sensor and r.loss == "tv_mse")
    rows: list[ClaimRow] = []
    diag = {m: model_side(tv, DIAG, m) for m in ("mae", "smape")}

    def paper2(model: str, metric: str) -> float | None:
        return _PAPER_T2[model][_COL[metric]] if metric in _COL else None

    c1 = "DiagBiRNN-Skip has lower test SMAPE and MAE than every other model"
    for other in MODELS:
        if other == DIAG:
            continue
        for m in ("smape", "mae"):
            rows.append(compare("C1", c1, diag[m], model_side(tv, other, m), m,
                                (paper2(DIAG, m), paper2(other, m))))  # fmt: skip
    c2 = [
        ("C2a", "recurrent skips beat plain skips", "encdec_rnn_skip", "encdec_skip", False),
        ("C2b", "bidirectional beats unidirectional", "encdec_birnn_skip", "encdec_rnn_skip", False),
        ("C2c", "diagonal recurrence matches or beats full recurrence with fewer parameters",
         DIAG, "encdec_birnn_skip", True),
    ]  # fmt: skip
    for cid, text, a, b, nonin in c2:
        for m in ("smape", "mae"):
            rows.append(compare(cid, text, model_side(tv, a, m), model_side(tv, b, m), m,
                                (paper2(a, m), paper2(b, m)), noninferior=nonin))  # fmt: skip
    mse = _newest(r for r in records if not r.sensor and r.loss == "mse")
    c3 = "the TV-weighted MSE beats MSE for DiagBiRNN-Skip"
    for m in ("smape", "mae", "r2", "smape_top_sc"):
        a = model_side(tv, DIAG, m)
        b = model_side(mse, DIAG, m)
        a.name, b.name = "DiagBiRNN-Skip, tv_mse", "DiagBiRNN-Skip, mse"
        rows.append(compare("C3", c3, a, b, m, (_paper_mean(_PAPER_T3["tv_mse"], m),
                                                _paper_mean(_PAPER_T3["mse"], m))))  # fmt: skip
    rows += finetune_rows(records)
    benchmarks = [k for k, e in MODELS.items() if e.family != "encdec"]
    encdecs = [k for k, e in MODELS.items() if e.family == "encdec"]
    c5 = "the encoder-decoder family beats the benchmark networks"
    for m in ("smape", "mae"):
        rows.append(
            compare(
                "C5",
                c5,
                family_side(tv, encdecs, "best encoder-decoder", m),
                family_side(tv, benchmarks, "best benchmark", m),
                m,
                (min(paper2(k, m) for k in encdecs), min(paper2(k, m) for k in benchmarks)),
            )
        )
    return _adjust_within_claims(rows)


def finetune_rows(records: list[RunRecord]) -> list[ClaimRow]:
    """C4: fine-tuned (init_from set) vs simulation-trained weights scored as they are (mode=evaluate) on
    the sensor domain's test split, paired by seed. `records`: what `comparable_runs` kept, whose sensor
    runs are Table 4's selection (`finetune_selection`: one window, one dataset, paired by source run).
    The simulation-trained side's runs only score their source's weights, so none is capped; the source's
    own stop is not counted either: C4 asks whether fine-tuning improves the model it starts from."""
    sensor = [r for r in records if r.model == DIAG and r.sensor]
    evaluated = _newest(r for r in sensor if r.mode == "evaluate")
    tuned = _newest(r for r in sensor if r.mode == "train" and r.init_from)
    text = "fine-tuning on the sensor domain beats the simulation-trained model on its test split"
    out = []
    for m in ("smape", "mae", "r2"):
        a = _side("fine-tuned", _per_seed(tuned, "test", m))
        b = _side("simulation-trained", _per_seed(evaluated, "test", m))
        out.append(compare("C4", text, a, b, m, (_paper_mean(_PAPER_T4["fine-tuned"], m),
                                                 _paper_mean(_PAPER_T4["simulated"], m))))  # fmt: skip
    return out


# ---- output -----------------------------------------------------------------------------------------------


def claims_table(rows: list[ClaimRow], notes: Iterable[str] = ()) -> Table:
    """The claims as a report table; `notes`: what the selection left out (`comparable_runs`)."""
    t = Table(
        "claims",
        "The paper's claims, tested",
        "Paired by seed (same data and budget on both sides); diff = mean over seeds of A − B on the test "
        "split (mean over i_d, i_q, torque); 95 % interval from Student's t over seeds. A claim holds only "
        "when its interval excludes 0 on A's better side and no compared run hit its step cap; 'matches "
        "or beats' allows A to be worse by under 5 % of B. Paper: the paper's printed values (Table 2: "
        "validation; Tables 3-4: means over the three quantities), for context only. Its MAE values "
        "(26-81) give no unit and do not fit its own SMAPE: at 1-10 % SMAPE they would need signals of "
        "800-2,500 in size, where the 4 kW motor's currents are near 10 A and its torque near 25 N·m "
        "(ours are in A and N·m). p: the paired t-test's (below 0.05 where the interval excludes 0; for "
        "'matches or beats', where it holds), and in brackets adjusted by Holm's method over the rows of "
        "the same claim and metric (C1: 13 models; C2: its three parts).",
        ["Claim", "Metric", "A", "B", "Seeds", "A mean", "B mean", "A − B", "95 % CI", "p (Holm)",
         "Verdict", "Paper A", "Paper B"],
    )  # fmt: skip
    for n in notes:
        t.note(n)
    for r in rows:
        ci = f"[{sig(r.ci_low, 3)}, {sig(r.ci_high, 3)}]" if math.isfinite(r.ci_low) else "—"
        pv = f"{_p_text(r.p_value)} ({_p_text(r.p_holm)})" if math.isfinite(r.p_value) else "—"
        row = t.add_row(
            [r.claim, METRIC_LABEL[r.metric], r.a, r.b, r.n_seeds, _num(r.mean_a), _num(r.mean_b),
             _num(r.diff), ci, pv, r.verdict, r.paper_a, r.paper_b],
            r.run_ids,
        )  # fmt: skip
        if r.verdict == "inconclusive" or r.n_capped:
            t.note(r.why, row)
    return t


def _p_text(p: float) -> str:
    return "<0.001" if p < 0.001 else sig(p, 2)


def _num(x: float) -> float | None:
    return x if math.isfinite(x) else None


def write_claims(rows: list[ClaimRow], out_dir: Path, notes: Iterable[str] = ()) -> tuple[Table, list[Path]]:
    """claims.md, claims.tex, claims.csv (CSV_COLUMNS, full precision, run ids) under out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    table = claims_table(rows, notes)
    md, tex, path = out_dir / "claims.md", out_dir / "claims.tex", out_dir / "claims.csv"
    md.write_text(to_markdown(table, "#") + "\n" + summary(rows) + "\n")
    tex.write_text(to_latex(table))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            w.writerow(
                [r.claim, r.metric, r.a, r.b, r.n_seeds, repr(r.mean_a), repr(r.mean_b), repr(r.diff),
                 repr(r.ci_low), repr(r.ci_high), r.verdict, r.why, r.n_capped,
                 "" if r.paper_a is None else repr(r.paper_a), "" if r.paper_b is None else repr(r.paper_b),
                 " ".join(r.run_ids), repr(r.p_value), repr(r.p_holm)]
            )  # fmt: skip
    return table, [md, tex, path]


def summary(rows: list[ClaimRow]) -> str:
    """One line per claim: its verdict over its rows (holds only if every row holds)."""
    lines = ["## Verdict per claim", ""]
    for cid in dict.fromkeys(r.claim for r in rows):
        mine = [r for r in rows if r.claim == cid]
        verdicts = {r.verdict for r in mine}
        overall = (
            "holds" if verdicts == {"holds"} else "contradicted" if "contradicted" in verdicts
            else "inconclusive"
        )  # fmt: skip
        counts = ", ".join(
            f"{sum(r.verdict == v for r in mine)} {v}"
            for v in ("holds", "contradicted", "inconclusive")
            if any(r.verdict == v for r in mine)
        )
        lines.append(f"- **{cid}** ({mine[0].text}): **{overall}** — {counts} of {len(mine)} rows.")
    return "\n".join(lines) + "\n"


def html_section(rows: list[ClaimRow]) -> str:
    """The per-claim verdicts, then the claims table, as an HTML fragment for the top of index.html."""
    import html as _html

    items = "".join(
        f"<li>{_html.escape(line[2:])}</li>" for line in summary(rows).splitlines() if line.startswith("- ")
    )
    return f"<ul>{items.replace('**', '')}</ul>\n" + to_html(claims_table(rows))  # verdicts first
