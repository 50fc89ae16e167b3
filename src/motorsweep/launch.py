"""What sweeps on a cluster need from motorsweep, on both sides of the submission.

- `needs_submission(cfg)`, for the launcher: a job whose configuration already has a finished run (or
  whose window its model does not accept) would start, find that out and return; on a cluster that
  costs a queue wait and an allocation each, so the launcher leaves such jobs out. The same checks as
  `run_job`'s.
- `fail_on_sigterm()`, for the job: SIGTERM (scancel, a time limit, preemption) becomes an exception,
  so the job's run ends KILLED with the reason instead of staying RUNNING.
- `sacct_works()`: whether job states can come from SLURM's accounting (else the launcher uses squeue).

The Hydra plugin `hydra_plugins.motorsweep_launcher` and `motorsweep.__main__` call these.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
from collections.abc import Iterator, Mapping
from typing import Any


def needs_submission(cfg: Mapping[str, Any]) -> tuple[bool, str]:
    """(submit?, why) for one job. cfg: the job's resolved run configuration (motorsweep.config.resolved).

    Not submitted: a window its model does not accept in a sweep that skips those
    (`skip_unsupported_window`), and a configuration with a FINISHED run in its store (unless
    `force`), found by the identity `run_job` computes (`prepare`: so the dataset is generated here,
    once, before any job starts). On the way, runs of that configuration left RUNNING by a dead process
    are marked FAILED (`tracking.previous_runs`), exactly as the job itself would. The identity holds
    the device: one that finished on a GPU node is found by its job, not from a CPU-only head node."""
    from motorsweep import tracking
    from motorsweep.config import typed, window_shortfall
    from motorsweep.data import DatasetError
    from motorsweep.models import min_window
    from motorsweep.train.job import prepare, run_name

    run = typed(dict(cfg))
    name = run_name(run)
    short = run.skip_unsupported_window and window_shortfall(run.model, run.window, min_window)
    if short:
        return False, f"{name}: not applicable ({short})"
    if run.force:
        return True, f"{name}: force=true"
    try:
        job = prepare(run)
    except (ValueError, DatasetError) as err:  # e.g. init_from's source not trained yet: the job says so
        return True, f"{name}: {err}"
    previous = tracking.previous_runs(job.experiment_id, job.config_hash)
    if previous is not None:
        return False, f"{name}: finished run {previous.info.run_id}"
    return True, f"{name}: no finished run"


class Terminated(BaseException):
    """SIGTERM reached a job. A BaseException, like KeyboardInterrupt: libraries that wrap an
    `Exception` raised inside their calls (MLflow's HTTP client does) pass it through unchanged, and the
    job's run ends KILLED (`RunLogger`) with `motorsweep.failure = Terminated: SIGTERM ...`."""


@contextlib.contextmanager
def fail_on_sigterm() -> Iterator[None]:
    """Inside the block, SIGTERM raises `Terminated` in the main thread; the previous handler comes
    back on leaving (a no-op when entered from another thread: handlers belong to the main thread).

    Without it the process dies with its run left RUNNING until a rerun on the same host, or a
    heartbeat timeout on another, marks it stale. submitit ignores SIGTERM in its jobs (and waits for
    SLURM's SIGKILL, KillWait seconds later), so this is entered inside the task, after submitit has
    set its handlers. The job then writes no result; the launcher reports it with its stderr.

    The exception, and Ctrl-C's KeyboardInterrupt, wait for a call into the tracking store to return
    (`tracking.store.store_call`): raised inside its commit they would leave the store locked and the
    run's KILLED record stuck behind the lock. A second Ctrl-C, or a second SIGTERM, does not wait."""
    from motorsweep.tracking.store import raise_between_store_calls

    def on_sigterm(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process outright
        reason = "SIGTERM: the job was cancelled, ran out of time or was preempted"
        raise_between_store_calls(Terminated(reason))

    def on_sigint(signum, frame):
        raise_between_store_calls(KeyboardInterrupt())

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, on_sigterm)
    # Only Python's own Ctrl-C handler is replaced: one that a launcher installed stays its business.
    interrupt = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if interrupt:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        if interrupt:
            signal.signal(signal.SIGINT, signal.default_int_handler)


def sacct_works() -> bool:
    """Whether `sacct` answers (it fails with 'accounting storage is disabled' without slurmdbd)."""
    try:
        proc = subprocess.run(["sacct", "-n", "-X", "-o", "JobID", "-j", "1"], capture_output=True,
                              timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    return proc.returncode == 0
