"""Tables + figures + index page under one folder: `build_report(selection, out_dir)`."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from motorsweep.report import figures as figs
from motorsweep.report import tables as tabs
from motorsweep.report.collect import FAILED_STATES, FINISHED, Selection, sources


@dataclass
class Report:
    """What `build_report` wrote: tables by key, figures, the index, and every file path."""

    out_dir: Path
    tables: dict[str, tabs.Table]
    figures: list[figs.FigureResult]
    index: Path
    files: list[Path] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


def _where(selection: Selection, run_ids: set[str]) -> str:
    """ "from 36 runs: sweep benchmarks (parent 1a2b3c4d…, 36 runs)" for the runs a table or figure used."""
    if not run_ids:
        return "from no runs"
    used = [r for r in selection.records if r.run_id in run_ids]
    parts = []
    for s in sources(selection, used):
        if s["runs"]:
            parent = f"parent {s['parent_run_id'][:8]}" if s["parent_run_id"] != "(none)" else "no parent run"
            parts.append(f"sweep {s['sweep']} ({parent}, {s['runs']} run{'s' * (s['runs'] > 1)})")
    return f"from {len(used)} run{'s' * (len(used) > 1)}: " + "; ".join(parts)


def _index(selection: Selection, report: Report, out_dir: Path) -> Path:
    lines = [
        "# motorsweep report",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} from `{selection.tracking_uri}`, "
        f"{selection.source}.",
        "",
    ]
    recs = selection.records
    if selection.problem:
        lines += [f"**No runs read: {selection.problem}.** Every table shows dashes.", ""]
    n_failed = sum(r.status in FAILED_STATES for r in recs)
    n_running = sum(r.status == "RUNNING" for r in recs)
    lines += [
        "## Runs read",
        "",
        f"{len(recs)} runs: {sum(r.status == FINISHED for r in recs)} finished, {n_failed} failed, "
        f"{n_running} running.",
        "",
    ]
    rows = sources(selection)
    if rows:
        lines += [
            "| sweep | parent run | parent status | runs | finished | failed | running |",
            "|:---|:---|:---|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {s['sweep']} | `{s['parent_run_id']}` | {s['status'] or '—'} | {s['runs']} | "
            f"{s['finished']} | {s['failed']} | {s['running']} |"
            for s in rows
        ]
        lines.append("")
    lines += ["## Tables", ""]
    for table in report.tables.values():
        lines.append(tabs.to_markdown(table, "###"))
        where = "from the model code" if table.key == "table1" else _where(selection, table.run_ids())
        lines += [
            f"Source: {where}. Files: [{table.key}.md]({table.key}.md) · [{table.key}.tex]({table.key}.tex)"
            f" · [{table.key}.csv]({table.key}.csv)",
            "",
        ]
    lines += ["## Figures", ""]
    for fig in report.figures:
        lines += [f"### {fig.title}", ""]
        if fig.missing:
            lines += [f"Not drawn: {fig.missing}", ""]
            continue
        png, pdf = fig.files
        lines += [
            fig.caption,
            "",
            f"![{fig.title}]({png.name})",
            "",
            f"Source: {_where(selection, set(fig.run_ids))}. Files: [{png.name}]({png.name}) · "
            f"[{pdf.name}]({pdf.name})",
            "",
        ]
        lines += [f"Note: {n}" for n in fig.notes] + ([""] if fig.notes else [])
    path = out_dir / "index.md"
    path.write_text("\n".join(lines))
    return path


def build_report(
    selection: Selection,
    out_dir: str | Path,
    loss: str = "tv_mse",
    dataset: str | None = None,
    window: int = 100,
) -> Report:
    """Write Tables 1-4 (.md, .tex, .csv), the figures (.png, .pdf) and index.md under `out_dir`.

    loss: the loss of the Table 2 runs (the paper trains every model with tv_mse); dataset: the simulated
    dataset of Tables 2 and 3 (default: the one with most finished runs); window: Table 3's window and the
    window of Table 1's parameter counts."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    recs = selection.records
    tables = {
        "table1": tabs.table1(window),
        "table2": tabs.table2(recs, loss, dataset),
        "table3": tabs.table3(recs, window, dataset),
        "table4": tabs.table4(recs),
    }
    files: list[Path] = []
    for table in tables.values():
        files += tabs.write_table(table, out_dir)
    seconds["tables"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    figures = figs.all_figures(tables, out_dir)
    for f in figures:
        files += f.files
    seconds["figures"] = time.perf_counter() - t0
    report = Report(out_dir, tables, figures, out_dir / "index.md", files, seconds)
    files.append(_index(selection, report, out_dir))
    return report
