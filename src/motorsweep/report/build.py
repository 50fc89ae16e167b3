"""Tables, figures and index pages (index.md, index.html) in one folder: `build_report(selection, out)`."""

from __future__ import annotations

import html
import time
from dataclasses import dataclass, field
from pathlib import Path

from motorsweep.report import claims as claims_mod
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
    claims: list[claims_mod.ClaimRow] = field(default_factory=list)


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
    lines += ["## The paper's claims", ""]
    if any(r.n_seeds >= 2 for r in report.claims):
        lines += [
            claims_mod.summary(report.claims).split("\n", 2)[2],
            "Table and intervals: [claims.md](claims.md) · [claims.tex](claims.tex) · "
            "[claims.csv](claims.csv)",
            "",
        ]
    else:
        lines += [f"{claims_mod.NO_RUNS}", ""]
    n_failed = sum(r.status in FAILED_STATES for r in recs)
    n_running = sum(r.status == "RUNNING" for r in recs)
    n_finished = sum(r.status == FINISHED for r in recs)
    lines += [
        "## Runs read",
        "",
        f"{len(recs)} run{'' if len(recs) == 1 else 's'}: {n_finished} finished, {n_failed} failed, "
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
    lines += ["## Figure 1: the data", ""]
    fig1 = figure1_files(selection, out_dir)
    for png in fig1:
        ds_name, exp = png.stem.rsplit("_", 1)
        lines += [f"![Figure 1, {png.stem}]({png.relative_to(out_dir).as_posix()})", "",
                  f"Dataset {ds_name}, experiment {exp}: the first seconds of every channel, normalised.", ""]
    if not fig1:
        lines += [f"Not drawn: {_figure1_hint(selection)} draws it.", ""]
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


_STYLE = (
    "body{font-family:sans-serif;max-width:75em;margin:2em auto;padding:0 1em}table{border-collapse:collapse}"
    "td,th{padding:.2em .6em;border-bottom:1px solid #ccc;text-align:left;vertical-align:top}"
    "td.n{text-align:right;font-variant-numeric:tabular-nums}"
    "img{max-width:100%}.notes{font-size:90%}code{font-size:90%}"
)


def figure1_files(selection: Selection, out_dir: Path) -> list[Path]:
    """The paper's Figure 1 of each dataset the runs used, as `python -m motorsweep.data plot` wrote it
    under `<out_dir>/figures/<dataset folder>_<experiment>.png` (none when it was not drawn)."""
    names = sorted({r.dataset for r in selection.records if r.dataset})
    found: list[Path] = []
    for name in names:
        found += sorted((out_dir / "figures").glob(f"{name}-*_*.png"))
    return found


def _figure1_hint(selection: Selection) -> str:
    names = sorted({r.dataset for r in selection.records if r.dataset}) or ["tiny"]
    return " ".join(f"`python -m motorsweep.data plot dataset={n}`" for n in names)


def _index_html(selection: Selection, report: Report, out_dir: Path) -> Path:
    """index.html: the same content as index.md for a browser (tables as HTML, figures inline)."""
    esc = html.escape
    parts = [
        f"<!doctype html><meta charset='utf-8'><title>motorsweep report</title><style>{_STYLE}</style>",
        "<h1>motorsweep report</h1>",
        f"<p>Generated {time.strftime('%Y-%m-%d %H:%M:%S')} from <code>{esc(selection.tracking_uri)}</code>,"
        f" {esc(selection.source)}.</p>",
    ]
    if selection.problem:
        parts.append(f"<p><b>No runs read: {esc(selection.problem)}.</b> Every table shows dashes.</p>")
    parts.append("<h2>The paper's claims</h2>")
    if any(r.n_seeds >= 2 for r in report.claims):
        parts.append(claims_mod.html_section(report.claims))
    else:
        parts.append(f"<p>{esc(claims_mod.NO_RUNS)}</p>")
    parts.append(
        "<h2>Runs read</h2><table><tr><th>sweep</th><th>parent run</th><th>parent status</th><th>runs"
        "</th><th>finished</th><th>failed</th><th>running</th></tr>"
    )
    for s in sources(selection):
        parts.append(
            "<tr>"
            + "".join(
                f"<td{' class=n' if k in ('runs', 'finished', 'failed', 'running') else ''}>"
                f"{esc(str(s[k]) or '—')}</td>"
                for k in ("sweep", "parent_run_id", "status", "runs", "finished", "failed", "running")
            )
            + "</tr>"
        )
    parts.append("</table><h2>Figure 1: the data</h2>")
    fig1 = figure1_files(selection, out_dir)
    for png in fig1:
        rel = png.relative_to(out_dir).as_posix()
        ds_name, exp = png.stem.rsplit("_", 1)
        parts += [f"<img src='{esc(rel)}' alt='Figure 1, {esc(png.stem)}'>",
                  f"<p>Dataset {esc(ds_name)}, experiment {esc(exp)}: the first seconds of every channel, "
                  f"normalised.</p>"]
    if not fig1:
        parts.append(f"<p>Not drawn: {esc(_figure1_hint(selection).replace('`', ''))} draws it.</p>")
    parts.append("<h2>Tables</h2>")
    for table in report.tables.values():
        where = "from the model code" if table.key == "table1" else _where(selection, table.run_ids())
        links = " · ".join(f"<a href='{table.key}.{e}'>{table.key}.{e}</a>" for e in ("md", "tex", "csv"))
        parts += [tabs.to_html(table), f"<p>Source: {esc(where)}. Files: {links}</p>"]
    parts.append("<h2>Figures</h2>")
    for fig in report.figures:
        parts.append(f"<h3>{esc(fig.title)}</h3>")
        if fig.missing:
            parts.append(f"<p>Not drawn: {esc(fig.missing)}</p>")
            continue
        png, pdf = fig.files
        parts += [
            f"<p>{esc(fig.caption)}</p>",
            f"<img src='{png.name}' alt='{esc(fig.title)}'>",
            f"<p>Source: {esc(_where(selection, set(fig.run_ids)))}. Files: <a href='{png.name}'>"
            f"{png.name}</a> · <a href='{pdf.name}'>{pdf.name}</a></p>",
        ]
        parts += [f"<p>Note: {esc(n)}</p>" for n in fig.notes]
    path = out_dir / "index.html"
    path.write_text("\n".join(parts) + "\n")
    return path


def build_report(
    selection: Selection,
    out_dir: str | Path,
    loss: str = "tv_mse",
    dataset: str | None = None,
    window: int = 100,
) -> Report:
    """Write Tables 1-4 (.md, .tex, .csv), the figures (.png, .pdf), index.md and index.html under `out_dir`.

    loss: the loss of the Table 2 runs (the paper trains every model with tv_mse); dataset: the simulated
    dataset of Tables 2 and 3 and of the claims (default: the one with most finished runs); window: Table
    3's window and the window of Table 1's parameter counts."""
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
    figures = figs.all_figures(tables, out_dir, {r.run_id: r.artifact_uri for r in recs})
    for f in figures:
        files += f.files
    seconds["figures"] = time.perf_counter() - t0
    scratch = claims_mod.claims_table([])  # collects what the claims' selection leaves out
    study = claims_mod.comparable_runs(claims_mod.study_runs(recs), dataset, scratch)  # what the claims pair
    claim_rows = claims_mod.claims(study, dataset)
    stops = claims_mod.stop_note(study)
    notes = [*scratch.notes, *([stops] if stops and claim_rows else [])]
    files += claims_mod.write_claims(claim_rows, out_dir, notes)[1]
    report = Report(out_dir, tables, figures, out_dir / "index.md", files, seconds, claim_rows)
    files += [_index(selection, report, out_dir), _index_html(selection, report, out_dir)]
    return report
