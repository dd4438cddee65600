"""Where jobs run: a pool of local worker processes (default) or Ray tasks on a cluster.

Both call :func:`hatrl.experiments.work.execute` and write under the same results directory, so the layout is
the same either way; the scheduler (:mod:`hatrl.experiments.runner`) decides what runs when and sees only
``submit`` / ``wait`` / ``shutdown``.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing as mp
import os
import signal
import sys
import time
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import Any, Protocol

from hatrl.errors import ConfigError
from hatrl.experiments.jobs import Job
from hatrl.experiments.work import execute, execute_logged, results_id, safe_name, sweep_dir
from hatrl.runs import atomic_write_text

Outcome = dict[str, Any]


class Backend(Protocol):
    slots: int
    """How many jobs may run at once."""

    def submit(self, job: Job) -> None: ...

    def wait(self, timeout: float) -> list[tuple[str, Outcome]]:
        """Jobs that ended within ``timeout`` seconds, with their outcomes."""
        ...

    def shutdown(self) -> None:
        """Stop every running job (they resume from their checkpoints on the next sweep)."""
        ...


STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
"""Signals that end a local worker from outside (``kill PID``, a closed terminal): the job did not fail, so it is
resubmitted without using a retry (as a job of a lost Ray node) and resumes from its checkpoint. SIGKILL is not
among them: the kernel's out-of-memory killer sends it, and that would recur."""


def _die_with_parent() -> None:
    """Linux: SIGKILL this worker when the sweep process dies (even by SIGKILL), so no orphan keeps writing a
    run directory that the next sweep resumes."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except OSError:
            pass


def _child(job_dict: dict[str, Any], out: str, outcome_file: str) -> None:
    """Entry point of a local worker process: one job, output to its log file, outcome to ``outcome_file``."""
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the sweep's to handle: it stops us with SIGTERM
    stopped_by: list[int] = []

    def stop(signum: int, frame: object) -> None:  # the run's own clean-up goes on; the outcome says why
        stopped_by.append(signum)
        raise KeyboardInterrupt

    for s in STOP_SIGNALS:  # (the sweep's own SIGTERM handler is inherited through fork: replaced here)
        signal.signal(s, stop)
    job = Job.from_dict(job_dict)
    log = sweep_dir(Path(out)) / "logs" / (safe_name(job.id) + ".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    # The inherited sys.stdout/stderr may not write to fds 1/2 (pytest's capture, a notebook): point them there.
    sys.stdout = sys.stderr = open(fd, "w", buffering=1, closefd=False)  # noqa: SIM115 (lives as the process)
    print(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} {job.id} (pid {os.getpid()})", flush=True)
    res = execute(job, Path(out))
    if stopped_by:  # `kill` from outside, or the sweep stopping us (it then ignores the outcome)
        res = {"status": "failed", "error": f"worker stopped by {signal.Signals(stopped_by[0]).name} from outside "
               "the sweep", "wall_s": res.get("wall_s", 0.0), "lost": True}
    atomic_write_text(Path(outcome_file), json.dumps(res))
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _warm_imports() -> None:
    """Import in the sweep's process what every job imports, so forked workers inherit it: the first
    ``torch.optim.Adam`` alone pulls in ``torch._dynamo`` (~2 s here), which every job would otherwise repeat.
    The rollouts module is among them too: imported lazily in a worker, it would be read from the files on disk
    at that moment, so a checkout changed under a running sweep would reach its rollout jobs beside the old
    modules in memory. Nothing here starts a thread, so forking stays safe."""
    import torch

    import hatrl.experiments.rollouts  # noqa: F401  (the rollout jobs' own, imported lazily by work.run_job)
    import hatrl.methods  # noqa: F401
    import hatrl.train  # noqa: F401  (and hatrl.evaluation, hatrl.transfer: it imports them)

    torch.optim.Adam([torch.zeros(1, requires_grad=True)], lr=1e-3)


class LocalBackend:
    """One fresh process per job, at most ``workers`` at once.

    A fresh process (not a long-lived pool worker) per job isolates jobs completely (torch threads, Gymnasium
    registries, memory), and lets the scheduler tell a crash (segfault, OOM kill) from a Python error: the
    process ends without writing its outcome. ``fork`` where available, so tasks registered in the sweep's
    process (e.g. test envs) exist in the workers too.
    """

    def __init__(self, out: Path, workers: int) -> None:
        if workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {workers}")
        self.out, self.slots = out, workers
        methods = mp.get_all_start_methods()
        self._ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        self._procs: dict[str, tuple[Any, str]] = {}
        (sweep_dir(out) / "outcomes").mkdir(parents=True, exist_ok=True)
        if self._ctx.get_start_method() == "fork":
            _warm_imports()

    def submit(self, job: Job) -> None:
        f = str(sweep_dir(self.out) / "outcomes" / f"{safe_name(job.id)}.{time.time_ns()}.json")
        p = self._ctx.Process(target=_child, args=(job.to_dict(), str(self.out), f), name=f"hatrl:{job.id}")
        p.start()
        self._procs[job.id] = (p, f)

    def wait(self, timeout: float) -> list[tuple[str, Outcome]]:
        if not self._procs:
            time.sleep(timeout)
            return []
        mp_wait([p.sentinel for p, _ in self._procs.values()], timeout)
        ended = []
        for jid, (p, f) in list(self._procs.items()):
            if p.is_alive():
                continue
            p.join()
            del self._procs[jid]
            try:
                with open(f) as fh:
                    res = json.load(fh)
                os.unlink(f)
            except (OSError, json.JSONDecodeError):
                code = p.exitcode
                why = f"killed by signal {signal.Signals(-code).name}" if code is not None and code < 0 \
                    else f"exit code {code}"
                res = {"status": "failed", "error": f"worker process died without a result ({why}); see its log",
                       "wall_s": 0.0}
                if code is not None and -code in STOP_SIGNALS:  # stopped from outside (`kill`), not a failure
                    res.update(error=f"worker stopped by {signal.Signals(-code).name} from outside the sweep",
                               lost=True)
            ended.append((jid, res))
        return ended

    def shutdown(self) -> None:
        for p, _ in self._procs.values():
            if p.is_alive():
                p.terminate()
        deadline = time.time() + 10
        for p, _ in self._procs.values():
            p.join(max(0.0, deadline - time.time()))
            if p.is_alive():
                p.kill()
                p.join()
        self._procs.clear()


class RayBackend:
    """Jobs as Ray tasks (``num_cpus=1`` each: one torch thread, one env, as locally).

    ``address``: ``None`` starts (or reuses) a local Ray instance; ``auto`` joins the cluster this machine belongs
    to; ``HOST:PORT`` the cluster whose head is there; ``ray://host:10001`` connects through Ray Client. Every
    worker writes to ``out``, which must be the same path on the driver and on every node (a shared filesystem),
    as the driver reads results to skip finished jobs, to measure progress and to write the report, and a job
    resumed on another node needs its checkpoint. A task first checks that its node sees ``out`` (the driver's
    :func:`~hatrl.experiments.work.results_id`) and fails with a one-line error otherwise, instead of training
    from scratch on that node's own disk.

    Ray's own retries are off: the scheduler retries, records errors and blocks dependents the same way as
    locally. A task whose node died (:class:`ray.exceptions.NodeDiedError`: the raylet was killed, the machine
    was preempted) ends with ``lost`` set in its outcome: the scheduler resubmits it without counting it as a
    failure, and it resumes from its checkpoint on a node that is alive.
    """

    def __init__(self, out: Path, address: str | None, workers: int | None) -> None:
        try:
            import ray
        except ImportError as e:
            raise ConfigError('--backend ray needs Ray: pip install "hatrl[ray]"') from e
        self._ray = ray
        if not ray.is_initialized():
            try:
                ray.init(address=address, log_to_driver=False)
            except (ConnectionError, ValueError, RuntimeError) as e:
                raise ConfigError(f"cannot connect to Ray at {address or 'a new local instance'}: {e}") from e
        self.out = out
        self._id = results_id(out)
        self.slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute_logged)
        self._refs: dict[Any, str] = {}

    def submit(self, job: Job) -> None:
        self._refs[self._remote.remote(job.to_dict(), str(self.out), self._id)] = job.id

    def wait(self, timeout: float) -> list[tuple[str, Outcome]]:
        if not self._refs:
            time.sleep(timeout)
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=timeout)
        ended = []
        for ref in ready:
            jid = self._refs.pop(ref)
            try:
                res = self._ray.get(ref)
            except self._ray.exceptions.NodeDiedError as e:  # not the job's doing: run it again elsewhere
                why = str(e).split(". This can happen")[0]  # the node's address and id, without Ray's advice
                res = {"status": "failed", "error": f"node lost: NodeDiedError: {why}", "wall_s": 0.0, "lost": True}
            except Exception as e:  # the worker died (OOM kill, segfault) or Ray failed: a failed attempt
                res = {"status": "failed", "error": f"Ray task failed: {type(e).__name__}: {e}", "wall_s": 0.0}
            ended.append((jid, res))
        return ended

    def shutdown(self) -> None:
        for ref in list(self._refs):
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # already finished or gone
                pass
        self._refs.clear()


def make_backend(name: str, out: Path, workers: int | None, address: str | None) -> Backend:
    """The backend named by ``--backend``."""
    if name == "local":
        if address is not None:
            raise ConfigError("--address is for --backend ray")
        return LocalBackend(out, workers or os.cpu_count() or 1)
    if name == "ray":
        return RayBackend(out, address, workers)
    raise ConfigError(f"unknown --backend {name!r}; choose local or ray")
