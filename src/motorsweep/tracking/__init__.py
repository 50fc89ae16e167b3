"""MLflow tracking: the one place in motorsweep that talks to MLflow.

  store   configure(tracking_uri) -> uri, ensure_experiment(name) -> id, SQLite retries
  runs    RunLogger (one job's run), flatten_config, git_commit, previous_runs (resume), runs_frame,
          run_tags, metric_history, download, load_model, key_params,
          log_dataset_input (the Dataset column), log_torch_model (the Models column),
          register_best (the model registry, alias @best)
  sweep   SweepCallback (Hydra: one parent run per multirun, named after the sweep),
          parent_run_id(sweep_dir), current_sweep()

The names a run is recorded under (motorsweep.* tags, metrics, artifacts) live in `motorsweep.record`.

Typical job:
    configure(cfg.mlflow.tracking_uri); exp = ensure_experiment(cfg.mlflow.experiment)
    if previous_runs(exp, h) is None:
        with RunLogger(exp, name, tags, parent_run_id(sweep_dir)) as run:
            run.log_params(flatten_config(cfg)); ...; run.log_metrics({"train/loss": l}, step=epoch)
"""

import os

# MLflow reads this when first imported; a sweep has no business phoning home (and often no network).
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
# Two "View run ... at: http://..." lines per finished run against a server; the parent run names the sweep.
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")

from motorsweep.tracking.runs import (  # noqa: E402
    KEY_PARAMS,
    STALE_AFTER_S,
    STALE_REASON,
    RunLogger,
    default_tags,
    download,
    failure_summary,
    flatten_config,
    git_commit,
    is_stale,
    key_params,
    load_model,
    log_dataset_input,
    log_torch_model,
    mark_stale,
    metric_history,
    previous_runs,
    register_best,
    run_tags,
    runs_frame,
)
from motorsweep.tracking.store import (  # noqa: E402
    PARENT_TAG,
    configure,
    ensure_experiment,
    lock_root,
    retry_locked,
)
from motorsweep.tracking.sweep import (  # noqa: E402
    PARENT_ENV,
    PARENT_FILE,
    SWEEP_ENV,
    SweepCallback,
    current_sweep,
    parent_run_id,
)

__all__ = [
    "KEY_PARAMS", "PARENT_ENV", "PARENT_FILE", "PARENT_TAG",
    "STALE_AFTER_S", "STALE_REASON", "SWEEP_ENV", "RunLogger", "SweepCallback",
    "configure", "current_sweep", "default_tags", "download", "ensure_experiment", "failure_summary",
    "flatten_config", "git_commit", "is_stale", "key_params", "load_model", "log_dataset_input",
    "log_torch_model", "mark_stale", "metric_history", "parent_run_id", "previous_runs", "register_best",
    "lock_root", "retry_locked", "run_tags", "runs_frame",
]
