"""`python -m motorsweep [model=... window=... | -m sweeps]`: the thin Hydra entry point.

Before Hydra starts (and before torch or mlflow is imported), every job's configuration is composed and
checked (`motorsweep.config.validate`): a bad value, an unknown key, a window too short for the model,
a missing recordings folder, an unusable store. Each problem is one line naming key, value and what is
allowed; the process exits with code 2 and no traceback (HYDRA_FULL_ERROR=1 shows it). Errors found
later (a damaged dataset, a store that fails) are one line and exit code 2 too; a run that fails (a
non-finite loss) exits with code 1, and so does a sweep in which any job failed (each listed at the
end). Everything below takes the resolved plain dict (train/job.py).
"""

from __future__ import annotations

import os
import sys

from motorsweep import config, paths
from motorsweep.launch import fail_on_sigterm

config.register()
USAGE_EXIT = 2  # a configuration the run cannot start with (argparse's code for a usage error)
MAX_LISTED = 10  # problems printed for a multirun; the rest are counted


def _full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


def _say(lines: list[str]) -> None:
    for line in lines:
        print(f"error: {line}", file=sys.stderr)


def _hydra_message(exc: BaseException) -> str:
    """Hydra's composition errors as one line: an unknown key (with Hydra's '+' trap explained), an
    unknown group option (with the options), else the first line of its message."""
    import re

    text = str(exc)
    cause = str(exc.__cause__ or "")
    m = re.search(r"Could not override '([^']+)'", text)
    if m:
        key = m.group(1)
        value = re.search(rf"\+{re.escape(key)}=(\S+)", text)
        parent = key.rpartition(".")[0]
        known = _known_keys(parent)
        if known is not None:
            return config.unknown_key_message(key, value.group(1) if value else "?", known)
    m = re.search(r"Could not find '([^']+)/([^']+)'", text)
    if m:
        group, name = m.group(1), m.group(2)
        options = sorted(p.stem for p in (paths.CONF_DIR / group).glob("*.yaml"))
        return config.unknown_option_message(group, name, options)
    m = re.search(r"Multiple values for (\S+)\. To override a value use 'override \S+: (\S+)'", text)
    if m:  # `+group=NAME` for a group the defaults list already has (sweep: null, arm: null, ...)
        group, name = m.group(1), m.group(2)
        return f"+{group}={name}: {group} is in the defaults list, so it takes no '+': {group}={name}"
    m = re.match(r"Error merging override (\S+)", text)
    if m and cause:
        return f"{m.group(1)}: {cause.splitlines()[0]}"
    m = re.match(r"In '([^']+)': \w+ raised while composing config:\n(.+)", text)
    if m:  # a bad value or key inside a config file (a sweep or an arm): name the file and the key
        where, detail = f"conf/{m.group(1)}.yaml", m.group(2).strip()
        key = re.search(r"full_key: (\S+)", text)
        unknown = re.match(r"Key '[^']+' not in", detail)
        known = _known_keys(key.group(1).rpartition(".")[0]) if key and unknown else None
        if known is not None:
            from omegaconf import OmegaConf

            try:
                file = paths.CONF_DIR / f"{m.group(1)}.yaml"
                value = OmegaConf.select(OmegaConf.load(file), key.group(1), default="?")
            except Exception:  # the message stays useful without the value
                value = "?"
            return f"{where}: " + config.unknown_key_message(key.group(1), value, known, plus=None)
        return f"{where}: {key.group(1) + ': ' if key else ''}{detail}"
    first = next((ln.strip() for ln in (text + "\n" + cause).splitlines() if ln.strip()), type(exc).__name__)
    return first


def _known_keys(parent: str) -> list[str] | None:
    schemas = {"": config.RunConfig, "trainer": config.TrainerConfig, "eval": config.EvalConfig,
               "mlflow": config.MlflowConfig, "debug": config.DebugConfig}
    if parent in schemas:
        return config._fields(schemas[parent])
    return None


def job_overrides(argv: list[str]) -> tuple[list[list[str]], bool]:
    """The override list of every job the command would run (one for a single run) and whether it is a
    multirun, expanding comma sweeps of the command line and of a sweep file's `hydra.sweeper.params`
    the way Hydra's basic sweeper does."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    multirun = any(a in ("-m", "--multirun") for a in argv)
    args = [a for a in argv if not a.startswith("-")]
    parser = OverridesParser.create()
    base = [o.input_line for o in parser.parse_overrides(args)
            if not o.is_sweep_override() and _is_group_override(o.input_line)]
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        head = compose("config", overrides=base, return_hydra_config=True)
    multirun = multirun or str(head.hydra.mode) == "RunMode.MULTIRUN"
    if not multirun:
        return [args], False
    params = [f"{k}={v}" for k, v in (head.hydra.sweeper.params or {}).items()]
    overrides = parser.parse_overrides([*params, *args])
    return BasicSweeper.split_arguments(overrides, None)[0], True


def _is_group_override(line: str) -> bool:
    """A config-group choice (model=..., sweep=..., hydra/launcher=...) or a hydra.* setting: part of
    what a job's configuration is composed from; anything else is a value set on the composed config."""
    key = line.split("=", 1)[0].lstrip("+~")
    return key.startswith("hydra") or ("." not in key and (paths.CONF_DIR / key.split("/")[0]).is_dir())


# Groups whose composed YAML lists every key their dataclass has (a test checks it): a key added to them
# with `+` is a misspelling. dataset is open (its sim: node takes simulator keys with `+`).
CLOSED_GROUPS = ("model", "loss")
_ABSENT = object()


def _typed_values(cfg, lines: list[str], parser) -> dict[str, object]:
    """Apply value overrides (`key=v`, `+key=v`, `++key=v`) to composed config `cfg` as Hydra would
    (type checks and unknown keys included) and return {dotted key: the value as set, plain}."""
    from omegaconf import OmegaConf, open_dict
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    out: dict[str, object] = {}
    for line in lines:
        ov = parser.parse_override(line)
        key, value = ov.key_or_group, ov.value()
        parent = key.rpartition(".")[0]
        if (ov.is_add() and key.split(".")[0] in CLOSED_GROUPS
                and OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT):
            node = OmegaConf.select(cfg, parent)
            known = [str(k) for k in node.keys()]
            raise config.ConfigError(config.unknown_key_message(key, line.split("=", 1)[1], known, plus=True))
        try:
            if ov.is_add() or ov.is_force_add():
                with open_dict(cfg):
                    OmegaConf.update(cfg, key, value, merge=False, force_add=True)
            else:
                OmegaConf.update(cfg, key, value, merge=False)
        except (ConfigAttributeError, ConfigKeyError):
            # name the first key of the path that does not exist (`dataset.columns.torq` of
            # `dataset.columns.torq.column`), with its parent's keys
            parts = key.split(".")
            depth = len(parts) - 1
            while depth and not hasattr(OmegaConf.select(cfg, ".".join(parts[:depth])), "keys"):
                depth -= 1
            node = OmegaConf.select(cfg, ".".join(parts[:depth])) if depth else cfg
            known = [str(k) for k in node.keys()] if hasattr(node, "keys") else []
            plus = ov.is_add() or ov.is_force_add()
            missing = ".".join(parts[: depth + 1])
            message = config.unknown_key_message(missing, line.split("=", 1)[1], known, plus)
            raise config.ConfigError(message) from None
        except ValueError as exc:  # OmegaConf's ValidationError: a value of the wrong type
            raise config.ConfigError(f"{line}: {str(exc).splitlines()[0]}") from None
        node = OmegaConf.select(cfg, key)
        out[key] = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    return out


def _with_values(plain: dict, values: dict[str, object]) -> dict:
    """A copy of the resolved config `plain` with dotted `values` set."""
    import json

    out = json.loads(json.dumps(plain))
    for key, value in values.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def preflight(argv: list[str]) -> list[str]:
    """The problems of every job of this command, one line each (empty: all good). Composes each job's
    configuration (once per distinct set of group choices, then the values set on a copy) and checks it
    with `config.validate` (no torch, no mlflow: about a second); the store is checked once. The model
    and loss groups are checked by the job."""
    import copy

    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    problems: list[str] = []
    try:
        jobs, multirun = job_overrides(argv)
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        if _full_error():
            raise
        return [_hydra_message(exc)]
    parser = OverridesParser.create()
    composed: dict[tuple[str, ...], object] = {}
    seen: set[str] = set()
    store_checked = False
    with initialize_config_dir(config_dir=str(paths.CONF_DIR), version_base="1.3"):
        for overrides in jobs:
            label = " ".join(o for o in overrides if "=" in o and not o.startswith(("hydra", "sweep=")))
            groups = tuple(o for o in overrides if _is_group_override(o))
            values = [o for o in overrides if not _is_group_override(o)]
            try:
                if any(v.startswith("~") for v in values):  # a deletion: let Hydra compose it all
                    groups, values = tuple(overrides), []
                if groups not in composed:  # composed once per set of group choices (a model, ...)
                    try:
                        base = compose("config", overrides=list(groups))
                        composed[groups] = (base, config.resolved(base), copy.deepcopy(base))
                    except (HydraException, OmegaConfBaseException, ValueError) as exc:
                        composed[groups] = exc
                if isinstance(composed[groups], BaseException):
                    raise composed[groups]
                _, plain, scratch = composed[groups]
                # each value is type-checked on the scratch copy, then set on a plain copy
                cfg = _with_values(plain, _typed_values(scratch, values, parser))
                config.validate(cfg, store=not store_checked)
                store_checked = True
            except (HydraException, OmegaConfBaseException, ValueError) as exc:
                if _full_error():
                    raise
                line = exc.args[0] if isinstance(exc, config.ConfigError) else _hydra_message(exc)
                if line in seen:
                    continue
                seen.add(line)
                problems.append(f"{line} [job: {label}]" if multirun else line)
                if "tracking_uri" in line:
                    store_checked = True
    return problems


def main() -> None:
    argv = sys.argv[1:]
    if not any(a in ("-h", "--help", "--hydra-help", "--info", "-c", "--cfg") or a.startswith("--info")
               for a in argv):
        problems = preflight(argv)
        if problems:
            _say(problems[:MAX_LISTED])
            if len(problems) > MAX_LISTED:
                _say([f"... and {len(problems) - MAX_LISTED} more problems"])
            print("(python -m motorsweep --help lists the groups; docs/reference.md explains the values)",
                  file=sys.stderr)
            sys.exit(USAGE_EXIT)
        if sys.stderr.isatty():  # the imports below take seconds before a run prints its first line
            print("motorsweep: the command checks out; loading torch and MLflow (about 10 s on 2 cores)",
                  file=sys.stderr, flush=True)
    _hydra_main()


def _run(cfg) -> dict:
    """The task Hydra calls per job: a later error (a damaged dataset, a failing store) is one line and
    exit code 2; a run that failed is exit code 1 for a single run (a multirun goes on)."""
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    multirun = hc.mode.name == "MULTIRUN"
    plain = config.resolved(cfg)
    try:
        config.validate(plain, store=False)
        config.validate_groups(plain)
        from motorsweep.train.job import run_job

        with fail_on_sigterm():  # a cancelled job's run ends KILLED, not RUNNING
            result = run_job(plain, sweep_dir=hc.sweep.dir if multirun else None)
    except Exception as exc:
        if _full_error():
            raise
        line = later_error(exc)
        if line is None:
            raise
        _say([line])
        sys.exit(USAGE_EXIT)
    if result["status"] == "failed" and not multirun:
        _say([f"run {result['run_id']} failed: {result.get('reason', 'see its motorsweep.failure tag')}"])
        sys.exit(1)
    return result


def later_error(exc: BaseException) -> str | None:
    """One line for the errors a run meets after start-up that are the user's to fix, else None (a bug:
    the traceback is kept). Names the dataset, store file or server as the exception does."""
    from motorsweep.data.store import DatasetError

    if isinstance(exc, (config.ConfigError, DatasetError)):
        return str(exc).splitlines()[0]
    text = str(exc)
    if isinstance(exc, ConnectionError) or "Max retries exceeded" in text or "Connection refused" in text:
        return f"tracking store unreachable: {text.splitlines()[0]}"
    if "file is not a database" in text or "database disk image is malformed" in text:
        import mlflow

        from motorsweep.tracking import store

        return (f"the MLflow store {store.sqlite_path(mlflow.get_tracking_uri())} is not a usable SQLite "
                f"database ({text.splitlines()[0][:200]})")
    if isinstance(exc, ValueError) and ("init_from" in text or "window" in text):
        return text.splitlines()[0]
    return None


def _hydra_main() -> None:
    import hydra

    hydra.main(version_base="1.3", config_path=str(paths.CONF_DIR), config_name="config")(_run)()
    if "mlflow" in sys.modules:  # a sweep ran (a preflight error exits before anything is imported)
        from motorsweep.tracking.sweep import last_sweep_failures

        if last_sweep_failures():  # listed on stderr by the sweep's callback
            sys.exit(1)


if __name__ == "__main__":
    main()
