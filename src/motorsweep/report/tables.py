"""The paper's Tables 1-4 from run records, and their Markdown, LaTeX (booktabs) and CSV writers.

A `Table` holds typed cells: text, an int, a `Stat` (mean ± std over seeds) or None (a dash). Every number
in a Stat is a value logged to MLflow, or a plain mean of such values (over the three targets, then over
seeds); nothing is recomputed from artifacts. Display rounds to 4 significant digits; the CSV keeps
Python's round-trip repr of every float, so a test (or a reader) can match it to the runs exactly.

Selection rules (they are also written into each table's caption):
  Table 2  per model, the window whose cells have the lowest validation SMAPE averaged over i_d, i_q and
           torque (and over seeds); a cell is one (model, window, seed) with a finished single-output run
           per target, or one multi-output run (target=all), which is marked and used only when a model
           has no complete single-output cell.
  Table 3  DiagBiRNN-Skip at W = 100, `mse` vs `tv_mse`, per target, on test.
  Table 4  DiagBiRNN-Skip on the sensor test split: evaluation runs of simulation-trained weights
           (mode=evaluate) vs fine-tuned runs (init_from set), per target.
Of several finished runs of one configuration (model, window, loss, target, seed) the newest counts.

Comparability (every table, also written into its caption): cells are compared only when their runs
were scored the same way and trained the same way: equal settings (the run's `motorsweep.settings`
tag: the configuration less model, window, target, seed, init_from, loss, mode and dataset, i.e.
eval.margin/step/max_experiments, eval.sc_window/sc_stride where not at their defaults, every shaping
trainer key, precision such as "cpu/fp32") and equal `{split}/n_steps` on the splits the table reads.
Of several settings in scope the one most finished runs share counts (ties: the newest run's); the
others are left out and counted in a note that names the setting that differs. CPU fp32 and GPU bf16
runs are never mixed.
"""

from __future__ import annotations

import csv
import html
import json
import math
import re
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from motorsweep import record
from motorsweep.models import MODELS, build_model, default_config, label, summarize
from motorsweep.report.collect import FAILED_STATES, RunRecord
from motorsweep.signals import TARGETS, UNITS

DASH = "—"
MULTI_MARK = "†"
DIAG = "encdec_diag_birnn_skip"
BENCHMARKS = [k for k, e in MODELS.items() if e.family != "encdec"]
ENCDECS = [k for k, e in MODELS.items() if e.family == "encdec"]
METRICS = ("mae", "smape", "r2")
METRIC_NAMES = {"mae": "MAE", "smape": "SMAPE (%)", "r2": "R²"}
FINETUNE_HINT = "run the `finetune` sweep (needs the sensor-domain dataset, dataset=sensor)"


# ---- cells ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stat:
    """Mean ± sample standard deviation (ddof = 1) of per-seed values; std is None for one seed."""

    mean: float
    std: float | None
    n: int

    @staticmethod
    def of(values: Iterable[float]) -> Stat | None:
        """None (a dash) for no values, or when one is not finite (the R² of a constant target)."""
        v = [float(x) for x in values]
        if not v or not all(math.isfinite(x) for x in v):
            return None
        return Stat(float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else None, len(v))


def sig(value: float, digits: int = 4) -> str:
    """Fixed-point text with `digits` significant digits: 27.9123 -> "27.91", 0.000123 -> "0.0001230"."""
    if value is None or not math.isfinite(value):
        return str(value)
    if value == 0:
        return "0"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(value))))
    text = f"{value:.{decimals}f}"
    return "0" if float(text) == 0 else text


def cell_text(cell: Any) -> str:
    """How a cell reads in Markdown (LaTeX escapes this text): dash, int, "27.91 ± 0.12"."""
    if cell is None:
        return DASH
    if isinstance(cell, Stat):
        return sig(cell.mean) if cell.std is None else f"{sig(cell.mean)} ± {sig(cell.std, 2)}"
    if isinstance(cell, float):
        return sig(cell)
    return str(cell)


# ---- the table object and its writers -------------------------------------------------------------------


@dataclass
class Table:
    """A table with typed cells and footnotes.

    columns: flat header; groups: optional spanning header [(label, span), ...] over the columns ("" for
    none); rules: row indices a \\midrule goes before; notes: footnote texts; row_notes: row -> footnote
    numbers (1-based) shown after the row's first cell; row_runs: the MLflow run ids behind each row;
    extra: selections the figures reuse (not written)."""

    key: str
    title: str
    caption: str
    columns: list[str]
    rows: list[list[Any]] = field(default_factory=list)
    groups: list[tuple[str, int]] = field(default_factory=list)
    rules: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    row_notes: dict[int, list[int]] = field(default_factory=dict)
    row_runs: list[list[str]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)

    def note(self, text: str, row: int | None = None) -> int:
        """Add footnote `text` (reused if already there), attached to `row` when given; its number."""
        if text not in self.notes:
            self.notes.append(text)
        n = self.notes.index(text) + 1
        if row is not None and n not in self.row_notes.setdefault(row, []):
            self.row_notes[row].append(n)
        return n

    def add_row(self, cells: list[Any], runs: Iterable[str] = ()) -> int:
        self.rows.append(cells)
        self.row_runs.append(sorted(set(runs)))
        return len(self.rows) - 1

    def run_ids(self) -> set[str]:
        return {r for runs in self.row_runs for r in runs}

    def header(self) -> list[str]:
        """Flat column names with their group in front ("MSE loss MAE"), for Markdown and CSV."""
        if not self.groups:
            return list(self.columns)
        names, i = [], 0
        for group, span in self.groups:
            names += [f"{group} {c}".strip() for c in self.columns[i : i + span]]
            i += span
        return names + self.columns[i:]

    def display_rows(self) -> list[list[str]]:
        out = []
        for i, row in enumerate(self.rows):
            texts = [cell_text(c) for c in row]
            if self.row_notes.get(i):
                texts[0] += " " + "".join(f"[{n}]" for n in self.row_notes[i])
            out.append(texts)
        return out


def to_markdown(table: Table, heading: str = "###") -> str:
    """Title, caption, a pipe table and numbered notes."""
    lines = [f"{heading} {table.title}", "", table.caption, ""]
    header = table.header()
    numeric = {j for row in table.rows for j, c in enumerate(row) if isinstance(c, (int, float, Stat))}
    numeric |= {j for j, c in enumerate(table.columns) if c in ("Window", "Parameters", "Seeds")}
    # a column with no result yet (every cell a dash) is aligned as its numbers will be
    numeric |= {j for j in range(1, len(header)) if table.rows and all(row[j] is None for row in table.rows)}
    lines.append("| " + " | ".join(header) + " |")
    lines.append(
        "|" + "|".join(":---" if j == 0 or j not in numeric else "---:" for j in range(len(header))) + "|"
    )
    for texts in table.display_rows():
        lines.append("| " + " | ".join(t.replace("|", "\\|") for t in texts) + " |")
    if table.notes:
        lines.append("")
        lines += [f"[{i}] {n}  " for i, n in enumerate(table.notes, 1)]
    return "\n".join(lines) + "\n"


_NUMBER = re.compile(r"^[-−+]?(\d[\d,]*\.?\d*(e[-+]?\d+)?)( ± .*)?$|^—$|^-$")


def _align(text: str) -> str:
    """` class='n'` for a number cell (right-aligned, digits line up); text stays left-aligned."""
    return " class='n'" if _NUMBER.match(text.strip()) else ""


def to_html(table: Table) -> str:
    """The table as an HTML fragment: heading, caption, <table> (group header row when grouped), notes."""
    esc = html.escape
    parts = [f"<h3 id='{table.key}'>{esc(table.title)}</h3>", f"<p>{esc(table.caption)}</p>", "<table>"]
    if table.groups:
        parts.append(
            "<tr>" + "".join(f"<th colspan='{span}'>{esc(g)}</th>" for g, span in table.groups) + "</tr>"
        )
    parts.append("<tr>" + "".join(f"<th>{esc(c)}</th>" for c in table.columns) + "</tr>")
    for texts in table.display_rows():
        parts.append("<tr>" + "".join(f"<td{_align(t)}>{esc(t)}</td>" for t in texts) + "</tr>")
    parts.append("</table>")
    if table.notes:
        parts.append("<ol class='notes'>" + "".join(f"<li>{esc(n)}</li>" for n in table.notes) + "</ol>")
    return "\n".join(parts) + "\n"


_TEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
}
_TEX_UNICODE = {
    "±": r"$\pm$",
    "²": r"$^2$",
    "—": "--",
    "→": r"$\rightarrow$",
    "†": r"$^\dagger$",
    "×": r"$\times$",
    "·": r"$\cdot$",
    "≥": r"$\geq$",
    "–": "--",
    "`": "",
}


def tex_escape(text: str) -> str:
    out = "".join(_TEX_SPECIAL.get(ch, ch) for ch in str(text))
    for k, v in _TEX_UNICODE.items():
        out = out.replace(k, v)
    return out


def to_latex(table: Table) -> str:
    """A booktabs `table*` like the paper's: bold header (a spanning group row with \\cmidrule when the
    table has groups), \\midrule between row blocks, caption and label, notes in small print below."""
    ncol = len(table.columns)
    lines = [
        r"\begin{table*}[ht]",
        r"  \centering",
        r"  \begin{tabular}{l" + "c" * (ncol - 1) + "}",
        r"    \toprule",
    ]
    if table.groups:
        cells, rules, col = [], [], 1
        for group, span in table.groups:
            if group:
                cells.append(rf"\multicolumn{{{span}}}{{c}}{{\textbf{{{tex_escape(group)}}}}}")
                rules.append(rf"\cmidrule(lr){{{col}-{col + span - 1}}}")
            else:
                cells += [""] * span
            col += span
        cells += [""] * (ncol - (col - 1))
        lines.append("    " + " & ".join(cells) + r" \\")
        lines.append("    " + " ".join(rules))
    lines.append("    " + " & ".join(rf"\textbf{{{tex_escape(c)}}}" for c in table.columns) + r" \\")
    lines.append(r"    \midrule")
    for i, texts in enumerate(table.display_rows()):
        if i in table.rules and i > 0:
            lines.append(r"    \midrule")
        lines.append("    " + " & ".join(tex_escape(t) for t in texts) + r" \\")
    lines += [r"    \bottomrule", r"  \end{tabular}"]
    if table.notes:
        # \par between notes, not \\: "\\ [2]" would read [2] as a line-spacing argument
        notes = "".join(rf"[{i}] {tex_escape(n)}\par " for i, n in enumerate(table.notes, 1))
        lines.append(r"  \par\smallskip{\footnotesize " + notes + "}")
    lines += [
        rf"  \caption{{{tex_escape(table.title)}. {tex_escape(table.caption)}}}",
        rf"  \label{{tab:{table.key}}}",
        r"\end{table*}",
    ]
    return "\n".join(lines) + "\n"


def _csv_value(cell: Any) -> list[str]:
    if isinstance(cell, Stat):
        return [repr(cell.mean), "" if cell.std is None else repr(cell.std)]
    if cell is None:
        return [""]
    if isinstance(cell, float):
        return [repr(cell)]
    return [str(cell)]


def write_csv(table: Table, path: Path) -> None:
    """One line per row; a Stat column becomes two (`X`, `X std`), full precision; then the row's notes
    and the MLflow run ids it came from."""
    stat_cols = {j for row in table.rows for j, c in enumerate(row) if isinstance(c, Stat)}
    header = []
    for j, name in enumerate(table.header()):
        header += [name, f"{name} std"] if j in stat_cols else [name]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header + ["notes", "run_ids"])
        for i, row in enumerate(table.rows):
            values = []
            for j, c in enumerate(row):
                v = _csv_value(c)
                values += (v + [""] * (2 - len(v))) if j in stat_cols else v[:1]
            notes = " | ".join(table.notes[n - 1] for n in table.row_notes.get(i, []))
            w.writerow(values + [notes, " ".join(table.row_runs[i])])


def write_table(table: Table, out_dir: Path) -> list[Path]:
    """`<key>.md`, `<key>.tex`, `<key>.csv` under out_dir; the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, tex, csv_path = (out_dir / f"{table.key}.{ext}" for ext in ("md", "tex", "csv"))
    md.write_text(to_markdown(table, "#"))
    tex.write_text(to_latex(table))
    write_csv(table, csv_path)
    return [md, tex, csv_path]


# ---- shared selection helpers ---------------------------------------------------------------------------


def pick_dataset(records: list[RunRecord], requested: str | None) -> tuple[str | None, str | None]:
    """The dataset a table shows: `requested`, else the one with most finished runs (numbers from two
    datasets are not comparable). Returns (dataset, note about the runs on other datasets or None)."""
    counts = Counter(r.dataset for r in records if r.finished)
    if requested is None:
        requested = max(sorted(counts), key=lambda d: counts[d]) if counts else None
    others = {d: n for d, n in counts.items() if d != requested}
    if not others:
        return requested, None
    listed = ", ".join(f"{d} ({n} finished)" for d, n in sorted(others.items()))
    return requested, f"Runs on other datasets left out: {listed}; choose one with --dataset."


def status_notes(table: Table, records: list[RunRecord]) -> None:
    """Footnotes for the runs in a table's scope that did not feed it: FAILED/KILLED (with their reasons
    counted) and still RUNNING."""
    failed = [r for r in records if r.status in FAILED_STATES]
    if failed:
        reasons = Counter((r.failure or "no reason recorded")[:80] for r in failed)
        listed = "; ".join(f"{n}× {why}" for why, n in reasons.most_common())
        table.note(f"{len(failed)} failed run{'s' * (len(failed) > 1)} left out ({listed}).")
    running = [r for r in records if r.status == "RUNNING"]
    if running:
        table.note(
            f"{len(running)} run{'s' * (len(running) > 1)} still RUNNING skipped "
            f"(not finished, or left by a dead process)."
        )


def latest(records: list[RunRecord], key: Callable[[RunRecord], Any]) -> tuple[list[RunRecord], int]:
    """The newest finished run per key (records come newest first); and how many older ones were dropped."""
    seen: dict[Any, RunRecord] = {}
    for r in sorted(records, key=lambda r: -r.start_time):
        if r.finished:
            seen.setdefault(key(r), r)
    return list(seen.values()), sum(r.finished for r in records) - len(seen)


COMPARABLE_RULE = (
    "Cells compared only when scored and trained alike: equal eval settings (margin, step, "
    "max_experiments, and the signal-complexity window and stride where set away from 100 and 10), "
    "equal numbers of scored steps ({split}/n_steps), equal trainer settings and "
    "precision (the run's motorsweep.settings tag: its configuration less model, window, target, seed, "
    "init_from, loss, mode and dataset, but with the model and loss options that differ from their "
    "defaults and the dataset's folder)."
)


def _settings_text(settings: dict[str, Any], keys: Iterable[str]) -> str:
    return ", ".join(f"{k}={settings.get(k, 'unset')}" for k in keys)


def comparable(
    t: Table,
    records: list[RunRecord],
    splits: Iterable[str],
    keys: Callable[[str], bool] = lambda key: True,
    who: str = "",
) -> list[RunRecord]:
    """The runs of `records` a table may compare: the finished runs whose settings (those `keys` selects)
    equal the reference settings, and whose `{split}/n_steps` equal the reference count on each of
    `splits`; unfinished runs pass (status_notes counts them). The reference is what most finished runs
    share (ties: the newest run's). Runs left out are counted in a note on `t` that names the differing
    setting ("eval.margin=50 where this table has eval.margin=100"); `who` prefixes it."""
    finished = sorted((r for r in records if r.finished), key=lambda r: -r.start_time)
    if not finished:
        return records

    def picked(r: RunRecord) -> dict[str, Any]:
        return {k: v for k, v in r.settings.items() if keys(k)}

    def key_of(r: RunRecord) -> str:
        return json.dumps(picked(r), sort_keys=True, default=str)

    counts = Counter(key_of(r) for r in finished)
    order = list(dict.fromkeys(key_of(r) for r in finished))  # newest first
    # runs logged before settings were recorded are the reference only when no run has settings (a run
    # that has them may still pick none: the loss options of a default loss)
    recorded = {key_of(r) for r in finished if r.settings}
    ref = max(order, key=lambda k: (k in recorded, counts[k], -order.index(k)))
    ref_settings = json.loads(ref)
    prefix = f"{who}: " if who else ""
    differs: Counter[str] = Counter()
    for r in finished:
        if not r.settings and key_of(r) != ref:
            differs["no settings recorded (logged by an older motorsweep; run its configuration again)"] += 1
        elif key_of(r) != ref:
            mine = picked(r)
            diff = sorted(k for k in set(mine) | set(ref_settings) if mine.get(k) != ref_settings.get(k))
            theirs, ours = _settings_text(mine, diff[:2]), _settings_text(ref_settings, diff[:2])
            differs[f"{theirs} where this table has {ours}"] += 1
    kept = [r for r in records if not r.finished or key_of(r) == ref]
    for why, n in differs.most_common():
        t.note(f"{prefix}{n} finished run{'s' * (n > 1)} not comparable left out: {why}.")
    for split in splits:
        name = record.steps_name(split)
        steps = Counter(r.metrics[name] for r in kept if r.finished and name in r.metrics)
        if len(steps) < 2:
            continue
        ref_steps = max(steps, key=lambda v: (steps[v], v))
        other = [r for r in kept if r.finished and r.metrics.get(name, ref_steps) != ref_steps]
        kept = [r for r in kept if r not in other]
        listed = ", ".join(f"{int(v)}" for v in sorted({r.metrics[name] for r in other}))
        t.note(
            f"{prefix}{len(other)} finished run(s) scored on another number of {split} steps left out "
            f"({listed} where this table has {int(ref_steps)})."
        )
    if keys("precision"):
        t.extra.setdefault("precision", set()).add(ref_settings.get("precision", "unrecorded"))
    return kept


TABLE4_RULE = (
    "The two sides are compared only when scored alike (equal eval settings and test/n_steps) from "
    "weights of one precision; the fine-tuned runs also share their trainer settings (an evaluation run "
    "trains nothing)."
)


def _loss_option(key: str) -> bool:
    return key.startswith("loss.")


def comparable_across_losses(
    t: Table, records: list[RunRecord], splits: Iterable[str], who: str = ""
) -> list[RunRecord]:
    """`comparable` for cells that differ by loss (Table 3, the claims): every setting but the loss's
    options agrees across the losses, and within each loss its options agree too (of several, the one
    most runs share), so a loss variant (`loss.floor=0`) never passes for its name's default, yet can be
    compared with another loss (`loss.per_target=true` against `mse`)."""
    kept = comparable(t, records, splits, keys=lambda key: not _loss_option(key), who=who)
    out: list[RunRecord] = []
    for loss in sorted({r.loss for r in kept}, key=str):
        side = f"{who}, {loss}" if who else str(loss)
        out += comparable(t, [r for r in kept if r.loss == loss], (), keys=_loss_option, who=side)
    return out


def loss_options(runs: Iterable[RunRecord]) -> str:
    """The loss options away from their defaults that `runs` (one loss, made uniform by
    `comparable_across_losses`) were trained with, as "loss.per_target=True"; "" for the defaults."""
    options = {k: v for r in runs if r.finished for k, v in r.settings.items() if _loss_option(k)}
    return ", ".join(f"{k}={v}" for k, v in sorted(options.items()))


def precision_caption(t: Table, rule: str = COMPARABLE_RULE) -> None:
    """Append the comparability rule and the precision the table's runs used to its caption."""
    seen = t.extra.get("precision", set())  # empty: the table has no finished run
    used = sorted(p for p in seen if p != "unrecorded") or (["unrecorded"] if seen else [DASH])
    t.caption += f" {rule} Precision (device/autocast dtype): {', '.join(used)}."


def _target_label(target: str) -> str:
    return f"{target} ({UNITS[target].replace('*', '·')})"


# ---- Table 1 --------------------------------------------------------------------------------------------


def table1(window: int = 100) -> Table:
    """The 14 architectures from the model code: `summarize(build_model(defaults, window))`."""
    t = Table(
        "table1",
        "Table 1: Architectures of the benchmark models and the encoder-decoder variants",
        f"Read from the model modules (motorsweep.models.summarize), not typed; parameters with one "
        f"output channel at W = {window} (the feed-forward counts grow with W: 3·W inputs).",
        ["Model", "Family", "Architecture", "Input", "Output", "Parameters"],
    )
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # 14 one-window forwards: on a shared machine more threads only contend (10x)
    try:
        for key in MODELS:
            if key == ENCDECS[0]:
                t.rules.append(len(t.rows))
            s = summarize(build_model(default_config(key), window))
            t.add_row(
                [label(key), MODELS[key].family, s["architecture"], s["input"], s["output"], int(s["params"])]
            )
    finally:
        torch.set_num_threads(threads)
    return t


# ---- Table 2 --------------------------------------------------------------------------------------------


def _seed_scores(cell: dict[str, Any]) -> dict[str, Any] | None:
    """Scores of one (model, window, seed) cell: {"criterion", "mae", "smape", "r2", "n_params", "runs",
    "by_target": {target: run_id}}, or None when a metric is missing.
    cell: {"single": {target: run}} or {"multi": run}."""
    if "multi" in cell:
        run = cell["multi"]
        per_target = {t: run for t in TARGETS}
    else:
        per_target = cell["single"]
    try:
        crit = float(np.mean([per_target[t].metrics[record.score_name("val", t, "smape")] for t in TARGETS]))
        scores = {
            m: float(np.mean([per_target[t].metrics[record.score_name("test", t, m)] for t in TARGETS]))
            for m in METRICS
        }
        n_params = per_target[TARGETS[0]].metrics[record.N_PARAMS]
    except KeyError:
        return None
    return {
        "criterion": crit,
        **scores,
        "n_params": int(n_params),
        "runs": sorted({r.run_id for r in per_target.values()}),
        "by_target": {t: per_target[t].run_id for t in TARGETS},
    }


def reads_single_output(runs: list[RunRecord]) -> bool:
    """Whether one model's runs are read in the paper's protocol, one model per target: some (window,
    seed) has a finished single-output run for each target. Else its multi-output (target=all) runs are
    read. Table 2 and the claims both decide by this, so they read the same runs."""
    have: dict[tuple, set[str]] = {}
    for r in runs:
        if r.target in TARGETS and r.finished:
            have.setdefault((r.window, r.seed), set()).add(r.target)
    return any(len(targets) == len(TARGETS) for targets in have.values())


def one_protocol(runs: list[RunRecord]) -> list[RunRecord]:
    """One model's runs of the output protocol it is read in (`reads_single_output`)."""
    if reads_single_output(runs):
        return [r for r in runs if r.target in TARGETS]
    return [r for r in runs if r.target == "all"]


def table2(records: list[RunRecord], loss: str = "tv_mse", dataset: str | None = None) -> Table:
    """Benchmark results: the 14 models in the paper's order (see the module docstring for the rule)."""
    scope = [
        r
        for r in records
        if r.model in MODELS
        and r.mode == "train"
        and not r.init_from
        and not r.sensor
        and r.window is not None
    ]
    other_loss = Counter(r.loss for r in scope if r.loss != loss and r.finished)
    scope = [r for r in scope if r.loss == loss]
    dataset, ds_note = pick_dataset(scope, dataset)
    pool = [r for r in scope if r.dataset == dataset]
    t = Table(
        "table2",
        "Table 2: Benchmark results",
        "Per model, the window W with the lowest validation SMAPE averaged over i_d, i_q and torque (and "
        "over seeds); scores on the test split averaged over the three targets (MAE mixes A and N·m, as "
        "in the paper); mean ± sample std over the n seeds that ran. Parameters of the single-output model "
        f"(one per target, the paper's protocol; a row marked † shows its multi-output run's). Loss {loss}, "
        f"dataset {dataset or DASH}.",
        ["Model", "Window", "Parameters", "Seeds", "MAE", "SMAPE (%)", "R²"],
    )
    runs, n_dupes = latest(
        comparable(t, pool, ("val", "test")), lambda r: (r.model, r.window, r.target, r.seed)
    )

    # (model, window, seed) -> {"single": {target: run}, "multi": run}
    cells: dict[tuple, dict[str, Any]] = {}
    for r in runs:
        c = cells.setdefault((r.model, r.window, r.seed), {})
        if r.target == "all":
            c["multi"] = r
        elif r.target in TARGETS:
            c.setdefault("single", {})[r.target] = r

    best: dict[str, dict[str, Any]] = {}
    curves: dict[str, dict[int, dict[str, float]]] = {}
    for key in MODELS:
        if key == ENCDECS[0]:
            t.rules.append(len(t.rows))
        sweep = "benchmarks" if key in BENCHMARKS else "encdec"
        candidates: dict[str, dict[int, list]] = {"single": {}, "multi": {}}
        incomplete = []
        for (model, window, seed), c in sorted(cells.items(), key=lambda kv: (kv[0][1], kv[0][2] or 0)):
            if model != key:
                continue
            if len(c.get("single", {})) == len(TARGETS):
                scores = _seed_scores({"single": c["single"]})
                if scores is not None:
                    candidates["single"].setdefault(window, []).append({"seed": seed, **scores})
                else:
                    incomplete.append(f"W={window} seed {seed}: a run lacks a val or test score")
            elif "single" in c:
                incomplete.append(f"W={window} seed {seed}: only {', '.join(sorted(c['single']))}")
            if "multi" in c:
                scores = _seed_scores({"multi": c["multi"]})
                if scores is not None:
                    candidates["multi"].setdefault(window, []).append({"seed": seed, **scores})
        protocol = "single" if reads_single_output([r for r in runs if r.model == key]) else "multi"
        chosen = candidates[protocol]
        name = label(key) + (f" {MULTI_MARK}" if protocol == "multi" and chosen else "")
        if not chosen:
            row = t.add_row([name] + [None] * 6)
            had = [r for r in pool if r.model == key and r.finished]
            if had:
                t.note(
                    f"{label(key)}: no complete cell (a seed needs a finished run for each of i_d, i_q, "
                    f"torque, or one target=all run): {'; '.join(incomplete[:4])}; run the `{sweep}` "
                    f"sweep.",
                    row,
                )
            else:
                t.note(f"No finished run; run the `{sweep}` sweep.", row)
            continue
        curves[key] = {
            w: {
                **{m: float(np.mean([s[m] for s in seeds])) for m in (*METRICS, "criterion")},
                "runs": [rid for s in seeds for rid in s["runs"]],
            }
            for w, seeds in chosen.items()
        }
        window = min(chosen, key=lambda w: (curves[key][w]["criterion"], w))
        seeds = chosen[window]
        best[key] = {"window": window, "protocol": protocol, "seeds": seeds}
        row = t.add_row(
            [name, window, seeds[0]["n_params"], len(seeds)]
            + [Stat.of(s[m] for s in seeds) for m in METRICS],
            [rid for s in seeds for rid in s["runs"]],
        )
        if protocol == "multi":
            t.note(
                f"{MULTI_MARK} One multi-output run (target=all) per seed: no complete single-output "
                f"cell; its parameters are the 3-output model's.",
                row,
            )
        if incomplete:
            t.note(f"{label(key)}: incomplete cells not counted: {'; '.join(incomplete[:4])}.", row)
    status_notes(t, pool)
    if n_dupes:
        t.note(f"{n_dupes} older finished run(s) of a configuration that ran again left out (newest counts).")
    if other_loss:
        listed = ", ".join(f"{k} ({n})" for k, n in sorted(other_loss.items()))
        t.note(f"Finished runs with another loss left out: {listed}; Table 3 compares the losses.")
    if ds_note:
        t.note(ds_note)
    precision_caption(t)
    t.extra.update({"best": best, "curves": curves, "dataset": dataset, "loss": loss})
    return t


# ---- Tables 3 and 4: one row per target, two groups of runs side by side -------------------------------


def _per_target(t: Table, groups: dict[str, list[RunRecord]], hint: str) -> dict[tuple[str, str], list]:
    """Fill `t` with one row per target: for each group, seeds and test MAE/SMAPE/R² as mean ± std.
    Single-target runs count; a group with none for a target falls back to target=all runs (marked).
    Returns {(group, target): [runs used]}."""
    used: dict[tuple[str, str], list[RunRecord]] = {}
    for name, recs in groups.items():
        runs, n_dupes = latest(recs, lambda r: (r.target, r.seed))
        for target in TARGETS:
            chosen = [r for r in runs if r.target == target]
            if not chosen:
                chosen = [r for r in runs if r.target == "all"]
            used[(name, target)] = [
                r for r in chosen if all(record.score_name("test", target, m) in r.metrics for m in METRICS)
            ]
            if len(used[(name, target)]) < len(chosen):
                t.note(
                    f"{name}: {len(chosen) - len(used[(name, target)])} run(s) without test scores for "
                    f"{target} left out."
                )
        if n_dupes:
            t.note(f"{name}: {n_dupes} older finished run(s) of a configuration that ran again left out.")
    for target in TARGETS:
        cells: list[Any] = [_target_label(target)]
        ids: list[str] = []
        multi = False
        for name in groups:
            runs = sorted(used[(name, target)], key=lambda r: r.seed if r.seed is not None else -1)
            ids += [r.run_id for r in runs]
            multi |= any(r.target == "all" for r in runs)
            cells.append(len(runs) if runs else None)
            cells += [Stat.of(r.metrics[record.score_name("test", target, m)] for r in runs) for m in METRICS]
        if multi:  # marked as Table 2 marks such a row
            cells[0] = f"{cells[0]} {MULTI_MARK}"
        row = t.add_row(cells, ids)
        if multi:
            t.note(
                f"{MULTI_MARK} from multi-output runs (target=all): no single-output run of this target.", row
            )
        for name in groups:
            if not used[(name, target)]:
                t.note(f"{name}: no finished run; {hint}.", row)
    return used


def table3(records: list[RunRecord], window: int = 100, dataset: str | None = None) -> Table:
    """DiagBiRNN-Skip at `window`, trained with MSE vs TV-weighted MSE, per target, on test."""
    scope = [
        r
        for r in records
        if r.model == DIAG
        and r.mode == "train"
        and not r.init_from
        and not r.sensor
        and r.window == window
        and r.loss in ("mse", "tv_mse")
    ]
    dataset, ds_note = pick_dataset(scope, dataset)
    pool = [r for r in scope if r.dataset == dataset]
    cols = ["Seeds", "MAE", "SMAPE (%)", "R²"]
    t = Table(
        "table3",
        "Table 3: MSE vs TV-weighted MSE loss",
        f"DiagBiRNN-Skip at W = {window} trained with each loss; test split, per target; mean ± sample "
        f"std over the seeds that ran. Dataset {dataset or DASH}.",
        ["Quantity", *cols, *cols],
        groups=[("", 1), ("MSE loss", 4), ("TV-weighted MSE loss", 4)],
    )
    both = comparable_across_losses(t, pool, ("test",))
    groups = {
        "MSE loss": [r for r in both if r.loss == "mse"],
        "TV-weighted MSE loss": [r for r in both if r.loss == "tv_mse"],
    }
    used = _per_target(t, groups, "run the `loss` sweep")
    variant = loss_options(r for runs in used.values() for r in runs if r.loss == "tv_mse")
    if variant:
        t.note(f"The TV-weighted MSE runs were trained with {variant}.")
    status_notes(t, pool)
    if ds_note:
        t.note(ds_note)
    precision_caption(t)
    t.extra.update({"runs": used, "dataset": dataset, "window": window})
    return t


def _scoring(key: str) -> bool:
    """Settings both sides of Table 4 share: how the test split was scored, on which data, and the weights'
    precision (an evaluation run trains nothing, so it has no trainer settings)."""
    return key.startswith("eval.") or key in ("precision", record.DATASET_FOLDER_SETTING)


def pair_by_source(t: Table, evaluated: list[RunRecord], tuned: list[RunRecord]):
    """Table 4's two sides, paired: for each (target, seed), the evaluation run and the fine-tuned run
    that start from one source run (their `motorsweep.init_from`); of several such pairs the newest.
    Returns (evaluated, tuned) with one run each per paired (target, seed); counts the rest in notes."""
    newest: dict[tuple, dict[str, RunRecord]] = {}
    for side, runs in (("evaluate", evaluated), ("train", tuned)):
        for r in sorted((r for r in runs if r.finished), key=lambda r: -r.start_time):
            newest.setdefault((r.target, r.seed, r.init_from), {}).setdefault(side, r)
    best: dict[tuple, dict[str, RunRecord]] = {}
    for (target, seed, _), pair in newest.items():
        if len(pair) == 2:
            when = max(r.start_time for r in pair.values())
            if (target, seed) not in best or when > max(r.start_time for r in best[(target, seed)].values()):
                best[(target, seed)] = pair
    used = {r.run_id for pair in best.values() for r in pair.values()}
    unpaired = [r for r in (*evaluated, *tuned) if r.finished and r.run_id not in used]
    lone = [r for r in unpaired if (r.target, r.seed) not in best]
    if lone:
        t.note(
            f"{len(lone)} finished run(s) without a counterpart from the same source run (init_from) "
            "left out: both sides of a row start from one simulation-trained run."
        )
    if len(unpaired) > len(lone):
        t.note(
            f"{len(unpaired) - len(lone)} run(s) of older source runs or pairs left out (newest pair counts)."
        )
    pairs = sorted(best.values(), key=lambda p: (p["evaluate"].target, p["evaluate"].seed or 0))
    return [p["evaluate"] for p in pairs], [p["train"] for p in pairs]


def finetune_selection(
    t: Table, records: list[RunRecord], window: int, loss: str = "tv_mse", dataset: str | None = None,
    who: str = "",
) -> tuple[list[RunRecord], list[RunRecord], list[RunRecord], str | None, str | None]:
    """The runs Table 4 and claim C4 compare: DiagBiRNN-Skip on the sensor domain at `window`, from a
    source trained with `loss`, on one dataset (`pick_dataset`); scored alike, the fine-tunes also trained
    alike (`comparable`); an evaluation and a fine-tune run per (target, seed) that start from one source
    run (`pair_by_source`). What is left out is noted on `t` (`who` prefixes the notes). Returns (every
    run in scope on that dataset, evaluated, tuned, the dataset, its note or None)."""
    scope = [
        r
        for r in records
        if r.model == DIAG
        and r.sensor
        and r.window == window
        and r.loss == loss
        and r.init_from
        and r.mode in ("evaluate", "train")
    ]
    dataset, ds_note = pick_dataset(scope, dataset)
    pool = [r for r in scope if r.dataset == dataset]
    both = comparable(t, pool, ("test",), keys=_scoring, who=who)
    tuned = comparable(t, [r for r in both if r.mode == "train"], (),
                       who=f"{who}, fine-tuned model" if who else "Fine-tuned model")  # fmt: skip
    evaluated, tuned = pair_by_source(t, [r for r in both if r.mode == "evaluate"], tuned)
    return pool, evaluated, tuned, dataset, ds_note


def table4(
    records: list[RunRecord], window: int = 100, loss: str = "tv_mse", dataset: str | None = None
) -> Table:
    """DiagBiRNN-Skip at `window`, trained with `loss`, on the sensor domain's test split: simulation-
    trained weights scored there (mode=evaluate) vs the same weights fine-tuned there (mode=train,
    init_from set), per target; the two sides of a row start from one source run."""
    cols = ["Seeds", "MAE", "SMAPE (%)", "R²"]
    t = Table("table4", "Table 4: Simulated vs fine-tuned model on the sensor domain", "",
              ["Quantity", *cols, *cols], groups=[("", 1), ("Simulated model", 4), ("Fine-tuned model", 4)])
    pool, evaluated, tuned, dataset, ds_note = finetune_selection(t, records, window, loss, dataset)
    t.caption = (
        f"DiagBiRNN-Skip at W = {window} (loss {loss}) on the sensor-domain test split, per target: the "
        "model trained on simulation (evaluation runs, mode=evaluate) and the same model fine-tuned on the "
        "sensor domain's fine-tuning split; a row pairs the two runs that start from one simulation-trained "
        f"run (init_from); mean ± sample std over seeds. Dataset {dataset or DASH}."
    )
    groups = {"Simulated model": evaluated, "Fine-tuned model": tuned}
    used = _per_target(t, groups, FINETUNE_HINT)
    status_notes(t, pool)
    if ds_note:
        t.note(ds_note)
    if not pool:
        t.notes = [n for n in t.notes if "no finished run" not in n]
        t.row_notes = {}
        t.note(f"No sensor-domain runs yet: {FINETUNE_HINT}.")
    precision_caption(t, TABLE4_RULE)
    t.extra.update({"runs": used, "dataset": dataset, "window": window, "loss": loss})
    return t
