"""What one job does, in whichever process runs it (a local worker process or a Ray task).

Everything a job writes lies under the results directory, so a cluster needs only a shared filesystem:

    <out>/<job id>/...                 the run directory (trained, or an import's copy) or the rollout's
                                       ``rollout.json``
    <out>/sweep/logs/<job>.log         the job's stdout/stderr, every attempt appended
    <out>/sweep/locks/<job>.lock       held (``flock``) while the job runs: two sweeps never run one job at once
    <out>/sweep/done/<job>.stamp       the verified-complete checkpoint's mtime and size (skips reloading it)
    <out>/sweep/results-id             a random id the Ray driver writes: a node that does not see it does not see
                                       the results directory (:func:`check_results_dir`)

Finished is decided from the results themselves, not from a sweep's bookkeeping: a run is finished when its
checkpoint holds every update of its config; a rollout when its ``rollout.json`` exists (written atomically).
So a sweep killed at any point, rerun, skips exactly the finished jobs and resumes the others from their
checkpoints (``train(..., resume=True)``).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import resource
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hatrl.config import TrainConfig, config_diff
from hatrl.errors import HatrlError, RunDirError
from hatrl.experiments.jobs import Job
from hatrl.runs import (
    CHECKPOINT,
    CONFIG,
    PROGRESS,
    RunDir,
    atomic_write_text,
    fit_name,
    last_update,
    read_config,
    results_only,
)

ROLLOUT_FILE = "rollout.json"
IMPORTED = "IMPORTED.json"
"""Written by an import job into the run it copies in: ``{"source": the run directory it came from}``."""
RESULTS_ID = "results-id"
BUSY = "busy"
"""Outcome status of a job whose lock another process holds (another sweep runs it): not a failure."""


SAFE_NAME_MAX = 230
"""Longest file-name stem :func:`safe_name` makes: file systems allow 255 bytes per name, and the sweep appends
suffixes of up to 25 (an outcome's ``.<ns>.json``). Every id that fit before keeps its name (results directories
of earlier versions keep their records, stamps and locks)."""


def safe_name(job_id: str) -> str:
    """A job id as one file name (the sweep's records, logs, locks and stamps): ``/`` becomes ``__``, and an id
    longer than :data:`SAFE_NAME_MAX` keeps its start and ends in a digest of the whole id (a transfer variant's
    evaluation at the standard scale has an id of 260 characters)."""
    return fit_name(job_id.replace("/", "__"), SAFE_NAME_MAX, key=job_id)


def sweep_dir(out: Path) -> Path:
    return out / "sweep"


def checkpoint_updates(run_dir: Path) -> int:
    """Updates held by the run's checkpoint (-1 without one)."""
    if not (run_dir / CHECKPOINT).exists():
        return -1
    import torch

    try:
        ckpt = torch.load(run_dir / CHECKPOINT, map_location="cpu", weights_only=False)
        return int(ckpt["engine"]["counters"]["update_idx"])
    except Exception:  # a torn or foreign file: not finished; train(resume) will say what is wrong
        return -1


def is_finished(job: Job, out: Path) -> bool:
    """Whether ``job``'s results are complete (see the module docstring)."""
    d = out / job.id
    if job.kind == "rollout":
        return (d / ROLLOUT_FILE).exists()
    if not (d / CONFIG).exists() or not _same_config(job, out):
        return False  # another config: not this job's results (running it reports the difference)
    total = TrainConfig.from_dict(job.config or {}).num_updates
    # progress.csv's last row is written before the final checkpoint, so it is a cheap necessary condition.
    if last_update(d) < total:
        return False
    if not (d / CHECKPOINT).exists():  # exported results (`hatrl export`) of a trained run: done, though nothing
        # can start from them (a sweep that needs their checkpoint is refused: suite.check_no_results_only); an
        # exported import is copied in again from its source (work.is_export_of)
        return job.kind in ("train", "extend") and results_only(d)
    if _done_stamp(out, job) == _checkpoint_stamp(d):  # verified before and untouched since: skip torch.load
        return True
    return checkpoint_updates(d) >= total


def _same_config(job: Job, out: Path) -> bool:
    """Whether the run directory holds ``job``'s config (``init_from`` may differ: a moved results directory)."""
    return holds_config(out / job.id, job, out)


def holds_config(run: Path, job: Job, out: Path) -> bool:
    """Whether run directory ``run`` (``job``'s place in ``out``, or a pack of it elsewhere) holds ``job``'s config,
    ``init_from`` aside."""
    try:
        saved = read_config(run).to_dict()
    except HatrlError:
        return False
    return all(d.startswith("init_from:") for d in config_diff(saved, job.train_config(out).to_dict()))


def _checkpoint_stamp(run_dir: Path) -> str | None:
    try:
        st = (run_dir / CHECKPOINT).stat()
    except OSError:
        return None
    return f"{st.st_mtime_ns}:{st.st_size}"


def _done_file(out: Path, job: Job) -> Path:
    return sweep_dir(out) / "done" / (safe_name(job.id) + ".stamp")


def _done_stamp(out: Path, job: Job) -> str | None:
    try:
        return _done_file(out, job).read_text()
    except OSError:
        return None


def mark_done(out: Path, job: Job) -> None:
    """Remember that ``job``'s checkpoint was verified complete, by its mtime and size, so the next sweep's
    :func:`is_finished` need not load it again (a 1000-job sweep would load GBs of checkpoints to start)."""
    stamp = _checkpoint_stamp(out / job.id)
    if job.kind == "rollout" or stamp is None:
        return
    f = _done_file(out, job)
    f.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(f, stamp)


def is_locked(out: Path, job: Job | str) -> bool:
    """Whether another process holds the lock of ``job`` (or job id) now (the scheduler checks before starting a
    worker)."""
    with job_lock(out, job) as got:
        return not got


@contextlib.contextmanager
def job_lock(out: Path, job: Job | str) -> Iterator[bool]:
    """Hold the job's lock file for the block; yields False (without blocking) if another process holds it."""
    locks = sweep_dir(out) / "locks"
    locks.mkdir(parents=True, exist_ok=True)
    with open(locks / (safe_name(job if isinstance(job, str) else job.id) + ".lock"), "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _resume_config(cfg: TrainConfig, run: Path) -> TrainConfig:
    """The config to resume ``run`` with: ``cfg``, or the saved one when it differs only in ``init_from`` and the
    run already has a checkpoint (the results directory was moved; the source is not read again on resume)."""
    saved = read_config(run)
    diff = config_diff(saved.to_dict(), cfg.to_dict())
    if diff and all(d.startswith("init_from:") for d in diff) and (run / CHECKPOINT).exists():
        return saved
    if diff:
        raise RunDirError(f"{run} holds a run with another config than this experiment's: {'; '.join(diff)}. "
                          "The experiment's settings changed since it was written: use a new --out, or delete "
                          "that run directory to recompute it")
    return cfg


def _train(job: Job, out: Path) -> int:
    """Train ``job``'s run to completion; returns the update it resumed from (0: it started afresh)."""
    from hatrl.train import train

    run = out / job.id
    cfg = job.train_config(out)
    existed = (run / CONFIG).exists()
    if job.kind == "extend":
        _stage_from(job, out, cfg)
    if (run / CONFIG).exists():
        start = max(0, checkpoint_updates(run)) if existed else 0  # a stage just made starts, not resumes
        if start:
            print(f"resuming {job.id} from its checkpoint at update {start}/{cfg.num_updates}", flush=True)
        train(_resume_config(cfg, run), run, resume=True, progress=False)
        return start
    else:
        if run.exists() and not any(run.iterdir()):
            run.rmdir()
        train(cfg, run, resume=False, progress=False)
    return 0


def _stage_from(job: Job, out: Path, cfg: TrainConfig) -> None:
    """Create stage ``job`` from the finished previous stage: a new run directory with ``cfg`` (only
    ``total_steps`` differs), the previous checkpoint and progress.csv copied in. Built under a temporary name
    and renamed into place, so a kill leaves either nothing or a complete stage start."""
    run = out / job.id
    if (run / CONFIG).exists():
        return
    assert job.extends is not None
    prev = out / job.extends
    prev_cfg = read_config(prev)
    diff = [d for d in config_diff(prev_cfg.to_dict(), cfg.to_dict()) if not d.startswith("total_steps:")]
    if diff:
        raise RunDirError(f"stage {job.id} must differ from {job.extends} only in total_steps: {'; '.join(diff)}")
    tmp = run.with_name(run.name + ".staging")
    shutil.rmtree(tmp, ignore_errors=True)
    RunDir.create(tmp, cfg)
    for name in (CHECKPOINT, PROGRESS):
        shutil.copy2(prev / name, tmp / name)
    if run.exists():
        run.rmdir()  # only an empty directory can be here (a run with a config returned above)
    os.replace(tmp, run)


def check_import(job: Job, out: Path) -> None:
    """Raise :class:`RunDirError` unless ``job.source`` is a finished run with import job ``job``'s config (its
    ``init_from`` aside): what :func:`_import` copies, checked again before a sweep starts."""
    assert job.source is not None
    src = Path(job.source)
    if not (src / CONFIG).exists():
        raise RunDirError(f"the pretrained run {src} is missing (no {CONFIG}): the committed pretrainings are under "
                          "pretrained/ in the repository, so run from a clone of it; or pretrain anew (the "
                          "demo: `hatrl demo --full`; an experiment: without --pretrained)")
    diff = [d for d in config_diff(read_config(src).to_dict(), job.train_config(out).to_dict())
            if not d.startswith("init_from:")]
    if diff:
        from hatrl.presets import standard_version_of

        c = read_config(src)
        version = standard_version_of(c.task, c.method, c.n_envs, c.ppo.__dict__)
        hint = f" (it was trained at {version}'s settings: `--scale {version}` imports it)" if version else ""
        raise RunDirError(f"the pretrained run {src} was trained with other settings than this experiment's "
                          f"pretraining {job.id}{hint} ({'; '.join(diff)}): pretrain it anew (the demo: `hatrl demo "
                          "--full`; an experiment: without --pretrained), or give a run trained with these settings")
    total = TrainConfig.from_dict(job.config or {}).num_updates
    done = min(checkpoint_updates(src), last_update(src))  # both, as is_finished reads them once it is copied
    if done < total:
        raise RunDirError(f"the pretrained run {src} is unfinished ({max(0, done)}/{total} updates in its checkpoint "
                          f"and {PROGRESS}): finish it (`hatrl train --resume`) before importing it")


def imported_from(run_dir: Path) -> str | None:
    """The run directory an import job copied ``run_dir`` from (None: trained where it is, or not a run)."""
    try:
        return str(json.loads((run_dir / IMPORTED).read_text())["source"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def is_export_of(job: Job, out: Path) -> bool:
    """Whether ``out``'s run at import job ``job``'s place is an exported copy of its pretrained run
    ``job.source``: finished results without a checkpoint (:func:`~hatrl.runs.results_only`) that were either
    imported from the source or trained at this very job's place and packed into it (its ``PACKED.json`` names a
    source ending in the job's id) with the job's config. Such a copy holds nothing the source lacks (but the
    digits ``hatrl pack`` rounds off ``progress.csv``): a sweep that needs the checkpoint copies the source in."""
    assert job.source is not None
    run, src = out / job.id, Path(job.source)
    if not results_only(run):
        return False
    if imported_from(run) == str(src.resolve()):
        return True
    try:
        packed_from = str(json.loads((src / "PACKED.json").read_text())["source"])
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return packed_from.rstrip("/").endswith("/" + job.id) and _same_config(job, out)


def _import(job: Job, out: Path) -> None:
    """Copy ``job.source``, a finished run with ``job``'s config (a committed pretraining), to its place in the
    results directory, under a temporary name renamed into place (a kill leaves nothing half-copied)."""
    check_import(job, out)
    src, run = Path(job.source), out / job.id
    # An export of this very import (``hatrl export`` leaves the checkpoint out) is copied in again from its
    # source: everything it holds came from there. Anything else at its place is kept and refused.
    exported = run.exists() and is_export_of(job, out)
    if run.exists() and any(run.iterdir()) and not exported:
        raise RunDirError(f"{run} exists and is not the finished run {src}: delete it (or use a new --out) to "
                          "copy the pretrained run there")
    tmp = run.with_name(run.name + ".importing")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    atomic_write_text(tmp / IMPORTED, json.dumps({"source": str(src.resolve())}, indent=1))
    if run.exists():  # the export is removed only once the full copy is made: its source still holds it all
        shutil.rmtree(run) if exported else run.rmdir()
    os.replace(tmp, run)


def _rollout(job: Job, out: Path) -> None:
    from hatrl.experiments import rollouts

    assert job.rollout is not None
    spec = job.rollout
    run = out / spec["run"]
    fn = {"goal": rollouts.goal_trajectories, "random-weights": rollouts.random_weight_trajectories,
          "evaluate": rollouts.evaluation, "evaluate-source": rollouts.evaluation}[spec["kind"]]
    result = fn(run, seed=job.seed, **spec["params"])
    result.update({"job": job.id, "run": spec["run"], "kind": spec["kind"], "params": spec["params"]})
    d = out / job.id
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_text(d / ROLLOUT_FILE, json.dumps(result))


def _cpu_s() -> float:
    """CPU seconds of this process so far: what a job costs on a core of its own, whatever the machine's load."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def execute(job: Job, out: Path) -> dict[str, Any]:
    """Run ``job`` to completion under its lock; never raises: returns ``{"status": "done" | "failed" | "busy",
    "error", "traceback", "wall_s", "cpu_s", "resumed_from"}`` (``resumed_from``: the checkpoint's update an
    interrupted run went on from). A job already finished returns done at once (idempotent)."""
    t0, c0 = time.time(), _cpu_s()
    with job_lock(out, job) as got:
        if not got:
            return {"status": BUSY, "error": "locked by another process", "wall_s": 0.0}
        try:
            start = 0
            if not is_finished(job, out):
                if job.kind in ("train", "extend"):
                    start = _train(job, out)
                elif job.kind == "import":
                    _import(job, out)
                else:
                    _rollout(job, out)
            if not is_finished(job, out):
                raise RuntimeError(f"{job.id} returned but its results are incomplete")
            mark_done(out, job)
            res = {"status": "done", "wall_s": time.time() - t0, "cpu_s": _cpu_s() - c0}
            return res | ({"resumed_from": start} if start else {})
        except BaseException as e:  # noqa: BLE001 (a worker reports every failure, KeyboardInterrupt included)
            tb = traceback.format_exc()
            print(tb, file=sys.stderr, flush=True)
            # A HatrlError (bad config, incompatible runs, a run that diverged) recurs identically on a retry: the
            # run is deterministic given its seed. Crashes and other exceptions may be transient.
            return {"status": "failed", "error": f"{type(e).__name__}: {e}", "traceback": tb[-4000:],
                    "wall_s": time.time() - t0, "retry": not isinstance(e, HatrlError)}


def results_id(out: Path) -> str:
    """The results directory's id (:data:`RESULTS_ID`), made on first use; the Ray driver calls it."""
    f = sweep_dir(out) / RESULTS_ID
    if not f.exists():
        f.parent.mkdir(parents=True, exist_ok=True)
        rid = uuid.uuid4().hex
        tmp = f.with_name(f"{f.name}.{rid}.tmp")
        tmp.write_text(rid)
        with contextlib.suppress(FileExistsError):  # two drivers at once: the first link wins, both read it
            os.link(tmp, f)  # complete when it appears, and never replaced (a rename would change a live id)
        tmp.unlink()
    return f.read_text().strip()


def check_results_dir(out: Path, expected_id: str) -> None:
    """Raise a one-line :class:`RunDirError` unless this process sees the driver's results directory ``out``
    (its id is ``expected_id``): a node without the shared filesystem would otherwise create ``out`` on its own
    disk and train every job from scratch there, out of the driver's sight."""
    try:
        found = (sweep_dir(out) / RESULTS_ID).read_text().strip()
    except OSError:
        found = None
    if found != expected_id:
        what = "does not exist" if not out.exists() else "is not the driver's results directory"
        raise RunDirError(f"{out} {what} on node {socket.gethostname()}: every node must see the results "
                          "directory at the same path (mount the shared filesystem there: README, 'Paper scale on "
                          "a Ray cluster')")


def execute_logged(job_dict: dict[str, Any], out: str, expected_id: str | None = None) -> dict[str, Any]:
    """:func:`execute` with the job's stdout/stderr appended to its log file (Ray's entry point: Python-level
    redirection, since a Ray worker process runs many tasks). With ``expected_id`` (the driver's
    :func:`results_id`) it first checks that this node sees the results directory, and creates nothing when not."""
    job, root = Job.from_dict(job_dict), Path(out)
    if expected_id is not None:
        try:
            check_results_dir(root, expected_id)
        except RunDirError as e:
            return {"status": "failed", "error": f"RunDirError: {e}", "wall_s": 0.0, "retry": False}
    log = sweep_dir(root) / "logs" / (safe_name(job.id) + ".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as fh, contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
        print(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} {job.id} (pid {os.getpid()})", flush=True)
        return execute(job, root)
