"""submitit's Hydra launchers with three changes that matter on a cluster.

1. Before submitting, every job's configuration is composed and checked (`motorsweep.launch
   .needs_submission`): one with a finished run, or a window its model does not accept, is left out
   and named in the log. Running an interrupted sweep again submits only what is left.
2. After submitting, every job is waited for, and one that ended without a result (cancelled, out of
   time, its node lost) becomes a failed job whose error names the SLURM job and ends with its
   stderr. submitit's own launcher raises at the first such job and stops watching the rest.
3. Job states come from `sacct`, or from `squeue` where accounting is off (`SqueueWatcher`):
   without it every state reads UNKNOWN and a job that died without a result is waited for forever.

The job side (`__call__`: compose the job's config, run the task) is submitit's launcher's, unchanged.
"""

from __future__ import annotations

import getpass
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from omegaconf import OmegaConf, open_dict

try:
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
    from hydra_plugins.hydra_submitit_launcher.submitit_launcher import LocalLauncher, SlurmLauncher
    from submitit.slurm.slurm import SlurmInfoWatcher
except ImportError:  # no `launchers` extra: nothing to extend (Hydra would warn on every start)
    LocalLauncher = SlurmLauncher = SlurmInfoWatcher = None

log = logging.getLogger(__name__)

ERROR_TAIL_LINES = 40  # of a dead job's stderr, quoted in the sweep's error
SQUEUE_EVERY_S = 10  # at most this long between two squeue calls while jobs run


class _Motorsweep:
    """Mixed in ahead of submitit's launchers (which provide `config`, `hydra_context`, `params`)."""

    def _pending(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int
                 ) -> list[tuple[int, list[str]]]:
        """(job number, overrides) of the jobs that have work left; the others are logged."""
        from motorsweep import config as run_config
        from motorsweep.launch import needs_submission

        todo = []
        for i, overrides in enumerate(job_overrides):
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):  # Hydra's node is filled in on the job's side; the run config is the rest
                del cfg["hydra"]
            submit, why = needs_submission(run_config.resolved(cfg))
            if submit:
                todo.append((initial_job_idx + i, list(overrides)))
            else:
                log.info(f"\t#{initial_job_idx + i} not submitted: {why}")
        if not todo:
            log.info(f"none of the {len(job_overrides)} jobs has work left: nothing submitted")
        elif len(todo) < len(job_overrides):
            log.info(f"submitting {len(todo)} of {len(job_overrides)} jobs (the others have nothing to do)")
        return todo

    def _executor(self):
        """submitit's executor with the preset's parameters (as in submitit's own launcher)."""
        import submitit

        init_keys = {"submitit_folder", "max_num_timeout"}
        init = {"folder": self.params["submitit_folder"]}
        if "max_num_timeout" in self.params:
            init[f"{self._EXECUTOR}_max_num_timeout"] = self.params["max_num_timeout"]
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, **init)
        base = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{k if k in base else f"{self._EXECUTOR}_{k}": v
                                      for k, v in self.params.items() if k not in init_keys})
        return executor

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        todo = self._pending(job_overrides, initial_job_idx)
        if not todo:
            return []
        executor = self._executor()
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        log.info(f"Submitit '{self._EXECUTOR}' sweep output dir : {sweep_dir}")
        for idx, overrides in todo:
            log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
        # Job numbers are those of the whole sweep, so job k keeps its folder `<sweep dir>/k` on a rerun.
        params = [(overrides, "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state())
                  for idx, overrides in todo]
        jobs = executor.map_array(self, *zip(*params, strict=True))
        self._watch(jobs)
        log.info(f"submitted {len(jobs)} job(s): {' '.join(j.job_id for j in jobs)}")
        return [_outcome(job, overrides) for job, (_, overrides) in zip(jobs, todo, strict=True)]

    def _watch(self, jobs: list) -> None:
        """Give the jobs a squeue-based state watcher where sacct does not work."""
        if self._EXECUTOR != "slurm":
            return
        from motorsweep.launch import sacct_works

        if sacct_works():
            return
        watcher = SqueueWatcher(delay_s=SQUEUE_EVERY_S)
        for job in jobs:
            job.watcher = watcher
            watcher.register_job(job.job_id)


def _outcome(job: Any, overrides: Sequence[str]) -> JobReturn:
    """The JobReturn a finished job sent back; a job that died without one gets a failed JobReturn
    whose error says which job, in what state, and ends with its stderr."""
    import submitit

    try:
        return job.results()[0]
    except (submitit.core.utils.UncompletedJobError, submitit.core.utils.FailedJobError) as exc:
        lines = str(exc).splitlines()
        cut = ["..."] if len(lines) > ERROR_TAIL_LINES + 2 else []
        tail = lines[:2] + cut + lines[2:][-ERROR_TAIL_LINES:]
        ret = JobReturn(overrides=list(overrides))
        ret.status = JobStatus.FAILED
        ret.return_value = RuntimeError(
            f"job {job.job_id} ({' '.join(filter_overrides(overrides))}) ended without a result "
            f"(state {job.state}):\n" + "\n".join(tail))
        return ret


if SlurmLauncher is not None:
    class SqueueWatcher(SlurmInfoWatcher):
        """submitit's job-state watcher reading `squeue --states=all` instead of `sacct`.

        squeue still lists jobs that ended less than MinJobAge seconds ago (300 by default): enough for a
        sweep that is watching them. One call lists every job of the user that the controller remembers,
        array tasks one per line (`12_0`, `12_1`); `squeue -j` would fail for all if one id were forgotten."""

        def _make_command(self) -> list[str] | None:
            if not self._registered - self._finished:
                return None
            return ["squeue", "--states=all", "--array", "--noheader", "--format=%i|%T",
                    "--user", getpass.getuser()]

        def read_info(self, string: bytes | str) -> dict[str, dict[str, str]]:
            """'12_0|COMPLETED' lines -> {'12_0': {'JobID': '12_0', 'State': 'COMPLETED'}}."""
            if not isinstance(string, str):
                string = string.decode()
            info: dict[str, dict[str, str]] = {}
            for line in string.splitlines():
                job_id, _, state = line.strip().partition("|")
                if job_id and state:
                    info[job_id] = {"JobID": job_id, "State": state.strip()}
            return info

    class MotorsweepSlurmLauncher(_Motorsweep, SlurmLauncher):
        """`hydra/launcher=slurm`: submitit's SLURM launcher, resume-aware, waiting for every job."""

    class MotorsweepLocalLauncher(_Motorsweep, LocalLauncher):
        """`hydra/launcher=local_submitit`: the same with jobs as local processes (the default tests)."""
