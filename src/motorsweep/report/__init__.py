"""The paper's tables and figures rebuilt from tracked runs (reference §8): `python -m motorsweep.report`.

  collect  load_runs(tracking_uri, experiment, parent, sweeps, filter_string) -> Selection of RunRecords
  tables   table1() .. table4(records) -> Table; to_markdown, to_latex, write_csv, write_table
  figures  SC-SMAPE histograms, predicted vs true, metric vs window (PNG + PDF)
  build    build_report(selection, out_dir) -> Report (tables, figures, index.md)

In a notebook:
    from motorsweep import report
    sel = report.load_runs("sqlite:///mlflow.db", sweeps=["benchmarks", "encdec"])
    print(report.to_markdown(report.table2(sel.records)))
"""

import matplotlib

matplotlib.use("Agg")  # files only; never a window

from motorsweep.report.build import Report, build_report  # noqa: E402
from motorsweep.report.collect import RunRecord, Selection, load_runs, sources  # noqa: E402
from motorsweep.report.tables import (  # noqa: E402
    Stat,
    Table,
    sig,
    table1,
    table2,
    table3,
    table4,
    to_latex,
    to_markdown,
    write_csv,
    write_table,
)

__all__ = [
    "Report",
    "RunRecord",
    "Selection",
    "Stat",
    "Table",
    "build_report",
    "load_runs",
    "sig",
    "sources",
    "table1",
    "table2",
    "table3",
    "table4",
    "to_latex",
    "to_markdown",
    "write_csv",
    "write_table",
]
