"""`python -m motorsweep.report`: Tables 1-4, the figures and an index page from the runs of a store.

Examples:
  python -m motorsweep.report                                     # every run of the root's store
  python -m motorsweep.report --sweep benchmarks --sweep encdec   # runs tagged with these sweeps
  python -m motorsweep.report --parent 1a2b3c... --out /tmp/rep   # one sweep's children
  python -m motorsweep.report --filter "tags.\\`motorsweep.dataset\\` = 'cpu'"
  python -m motorsweep.report --register                          # also: Table 2's best runs -> registry

--register: for every Table 2 row, the seed with the lowest validation SMAPE at the row's window is
registered in the MLflow model registry as `motorsweep-<model>-<target>` (one per target; `-all` for a
multi-output run) with alias `best`: mlflow.pytorch.load_model("models:/motorsweep-<model>-i_q@best").
"""

from __future__ import annotations

import argparse
import sys
import time

from motorsweep import paths


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m motorsweep.report",
        description=__doc__.split("\n")[0].split(": ", 1)[1],
        epilog=__doc__.split("\n", 2)[2],
        formatter_class=argparse.RawTextHelpFormatter,
    )
    p.add_argument("--tracking-uri", default=None, help="MLflow store (default: sqlite:///<root>/mlflow.db)")
    p.add_argument("--experiment", default="motorsweep", help="experiment name (default: motorsweep)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--parent", metavar="RUN_ID", help="only the children of this sweep parent run")
    which.add_argument(
        "--sweep",
        metavar="NAME",
        action="append",
        default=[],
        help="only runs tagged motorsweep.sweep=NAME (repeat for several); a job skipped because\n"
        "another sweep already ran it keeps that sweep's tag, so name both: --sweep encdec --sweep loss",
    )
    which.add_argument("--filter", metavar="CLAUSE", help="an MLflow search clause, e.g. \"tags.x = 'y'\"")
    p.add_argument("--out", default=None, help="output folder (default: <root>/reports)")
    p.add_argument("--loss", default="tv_mse", help="loss of the Table 2 runs (default: tv_mse, the paper's)")
    p.add_argument(
        "--dataset", default=None, help="dataset of Tables 2 and 3 (default: the one with most finished runs)"
    )
    p.add_argument("--register", action="store_true",
                   help="register the best run of each Table 2 row (per target) with alias @best")
    return p.parse_args(argv)


def register_table2(table2, tracking_uri: str, log=print) -> list[tuple[str, str, str]]:
    """Register Table 2's best runs in the store at `tracking_uri` (see --register); returns
    [(name, version, run_id)]. A run without an MLflow model (older runs) is reported and skipped."""
    from motorsweep import tracking
    from motorsweep.models import label

    tracking.configure(tracking_uri)
    done = []
    for key, best in table2.extra.get("best", {}).items():
        seed = min(best["seeds"], key=lambda s: s["criterion"])
        by_target = seed["by_target"]
        runs = {"all": by_target[next(iter(by_target))]} if best["protocol"] == "multi" else by_target
        for target, run_id in runs.items():
            name = f"motorsweep-{key}-{target}"
            desc = (f"{label(key)} for {target}: Table 2's best window W = {best['window']}, seed "
                    f"{seed['seed']} (lowest validation SMAPE)")
            try:
                version = tracking.register_best(run_id, name, "best", desc)
            except ValueError as exc:
                log(f"not registered: {name}: {exc}")
                continue
            log(f"registered {name} version {version} @best (run {run_id})")
            done.append((name, version, run_id))
    return done


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    t0 = time.perf_counter()
    from motorsweep.report import build_report, load_runs

    selection = load_runs(
        args.tracking_uri, args.experiment, parent=args.parent, sweeps=args.sweep, filter_string=args.filter
    )
    if selection.problem:
        print(f"warning: {selection.problem}; the tables show dashes", file=sys.stderr)
    t_read = time.perf_counter() - t0
    report = build_report(selection, args.out or paths.reports_dir(), loss=args.loss, dataset=args.dataset)
    n = len(selection.records)
    print(f"read {n} run{'' if n == 1 else 's'} ({selection.source}) from {selection.tracking_uri}")
    for path in report.files:
        print(f"wrote {path}")
    for fig in report.figures:
        if fig.missing:
            print(f"not drawn: {fig.key}: {fig.missing}")
    if args.register:
        register_table2(report.tables["table2"], selection.tracking_uri)
    print(
        f"report in {time.perf_counter() - t0:.1f} s (read {t_read:.1f} s, tables "
        f"{report.seconds['tables']:.1f} s, figures {report.seconds['figures']:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
