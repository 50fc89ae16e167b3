"""Data CLI: python -m motorsweep.data {generate,plot,info} [dataset=NAME] [Hydra overrides]

  generate   make the dataset under <root>/data/ (instant if it exists and verifies); print its folder
  plot       draw the paper's Figure 1 (first 40 s of an experiment, normalised); print the PNG path
  info       experiments and hours per split, per-channel min/max/mean with units

Bad input (a value, a key, a path, a damaged file) is one line on stderr and exit code 2.
Overrides: dataset.n_experiments=4; the paper's 70/30 split: dataset.split.val=0.3 dataset.split.test=0;
+dataset.sim.motor.J=0.09 (simulator keys need the +: the sim: node is empty by default);
experiment=exp0003, seconds=20 (plot); force=true (remake); verify=true (re-read every file's sha256;
by default only the files changed since they were last verified are read);
path=/a/dataset/folder (plot/info on a folder instead of dataset=NAME).
The root is the current directory or $MOTORSWEEP_HOME.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig, OmegaConf

from motorsweep import paths
from motorsweep.config import unknown_option_message
from motorsweep.data.generate import available_datasets, ensure_dataset
from motorsweep.data.store import DatasetError, open_dataset

COMMANDS = ("generate", "plot", "info")


def run(command: str, cfg: DictConfig) -> None:
    """One subcommand on a composed config; prints its result to stdout."""
    if command != "generate" and cfg.get("path"):
        ds = open_dataset(cfg.path, verify=cfg.verify or None)
    else:
        ds = ensure_dataset(
            OmegaConf.to_container(cfg.dataset, resolve=True),
            verify=cfg.verify or None,
            force=cfg.force and command == "generate",
        )
    if command == "generate":
        print(ds.path)
    elif command == "info":
        print(ds.summary())
    elif command == "plot":
        from motorsweep.data.plot import plot_experiment

        print(plot_experiment(ds, cfg.experiment, cfg.seconds))


def _fail(msg: str):
    """Bad input: one line saying what is wrong, a pointer to --help, exit code 2."""
    print(f"error: {msg}", file=sys.stderr)
    print("(python -m motorsweep.data --help lists the commands and overrides)", file=sys.stderr)
    sys.exit(2)


def _compose_problem(overrides: list[str]) -> str | None:
    """What stops Hydra composing these overrides, as one line (None: they compose). A misspelt key is
    named with its close spellings and the keys its node has, rather than Hydra's '+key' hint."""
    import difflib
    import re

    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        try:
            compose(config_name="data", overrides=overrides)
            return None
        except Exception as exc:  # Hydra's composition errors: reworded below, else their first line
            error = exc
        m = re.search(r"Could not override '([^']+)'", str(error))
        if not m:
            from motorsweep.__main__ import _hydra_message

            return _hydra_message(error)
        key = m.group(1)
        if key.startswith("dataset.sim."):
            return (f"{key}: simulator keys need a '+' (a dataset's sim: node lists only what it changes), "
                    f"e.g. +{key}=...")
        parent, _, leaf = key.rpartition(".")
        base = compose(config_name="data", overrides=[o for o in overrides if o.startswith("dataset=")])
        node = OmegaConf.select(base, parent) if parent else base
        known = [str(k) for k in node.keys()] if isinstance(node, DictConfig) else []
        close = difflib.get_close_matches(leaf, known, n=1)
        hint = f"did you mean {parent + '.' if parent else ''}{close[0]}? " if close else ""
        return f"unknown key {key}: {hint}{parent or 'the data CLI'}'s keys are {', '.join(known)}"


def main() -> None:
    argv = sys.argv[1:]
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        return
    if not argv or argv[0] not in COMMANDS:
        what = f"unknown command {argv[0]!r}" if argv else "no command"
        print(f"error: {what}; use one of {', '.join(COMMANDS)}\n\n{__doc__.strip()}", file=sys.stderr)
        sys.exit(2)
    command = argv[0]
    # An unknown dataset name: one line here rather than Hydra's multi-line composition error.
    for a in argv[1:]:
        if a.startswith("dataset="):
            name = a.split("=", 1)[1]
            if name not in available_datasets():
                _fail(
                    f"{unknown_option_message('dataset', name, available_datasets())} "
                    f"(or add {paths.CONF_DIR / 'dataset' / (name + '.yaml')})"
                )
    problem = _compose_problem(argv[1:])
    if problem:
        _fail(problem)
    sys.argv = [sys.argv[0], *argv[1:]]  # Hydra sees only the overrides

    @hydra.main(config_path=str(paths.CONF_DIR), config_name="data", version_base="1.3")
    def _hydra_entry(cfg: DictConfig) -> None:
        try:
            run(command, cfg)
        except (DatasetError, ValueError) as e:  # bad input: a value, a path, a damaged file
            _fail(str(e))

    _hydra_entry()


if __name__ == "__main__":
    main()
