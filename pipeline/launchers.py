"""Hydra's launchers under ``rewardpipe <command> -m``: what the launching process and each job's process set up.

``hydra/launcher=joblib`` runs a sweep's jobs in loky worker processes on this machine's cores,
``hydra/launcher=ray`` as tasks of a local Ray instance, ``hydra/launcher=ray_cluster`` as tasks of
a running cluster (``configs/hydra/launcher/ray_cluster.yaml``). There a job runs in a process that
the command line's ``main`` never ran in, so each job sets up its own process
(:func:`prepare_job_process`); and under joblib the launching process hands stop signals to its
jobs (:func:`signals_to_workers`) instead of letting joblib kill them mid-batch.
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal

__all__ = ["JOBLIB", "mark_launching_process", "prepare_job_process", "signals_to_workers"]

#: ``_target_`` of hydra-joblib-launcher's launcher: the one whose jobs are this process's children.
JOBLIB = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"

_launching_pid: int | None = None


def mark_launching_process() -> None:
    """Record this process as the one that parsed the command line; a job in any other process is a launcher's worker."""
    global _launching_pid
    _launching_pid = os.getpid()


def prepare_job_process() -> None:
    """Per job, in whichever process runs it: torchrl's INFO lines off and, in a launcher's worker, one torch thread.

    Workers share the machine's cores with the sweep's other jobs (loky would give each cores // n_jobs);
    a command with a ``num_threads`` key sets its own afterwards, as in a serial run.
    """
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    if os.getpid() != _launching_pid:
        import torch

        torch.set_num_threads(1)


@contextlib.contextmanager
def signals_to_workers(launcher: str | None):
    """Under joblib, SIGINT and SIGTERM stop each running job after its batch with a checkpoint, as in a serial sweep.

    On a signal joblib would kill its workers at once; instead this process lets the first SIGINT
    pass (Ctrl-C reaches the workers in its process group by itself) and relays the first SIGTERM to
    them. A second signal raises ``KeyboardInterrupt`` here, as the trainers' ``stop_on_signal`` does,
    and joblib ends the sweep. A handler, not ``SIG_IGN``, so the workers keep Python's default SIGINT.
    """
    if launcher != JOBLIB:
        yield
        return
    received = []

    def handle(signum, frame):
        received.append(signum)
        if len(received) > 1:
            raise KeyboardInterrupt(f"received {signal.Signals(signum).name} after {signal.Signals(received[0]).name}")
        if signum == signal.SIGTERM:
            for worker in multiprocessing.active_children():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(worker.pid, signum)

    previous = {signum: signal.signal(signum, handle) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
