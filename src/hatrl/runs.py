"""Run directories: the one layout every hatrl tool reads and writes.

    RUN_DIR/
      config.json     resolved config, hatrl version, git commit (when available), creation time, the versions of
                      python, torch, numpy, mujoco and gymnasium (and of every resume made under other versions)
      progress.csv    one row per update, flushed as written
      events.*        TensorBoard, the same keys with namespaces (rollout/, train/, time/, <method>/)
      checkpoint.pt   written atomically (temporary file + rename): everything needed to resume bit-exactly
      evals.jsonl     with --eval-every: one line per periodic evaluation of the deterministic policy during
                      training (update, env_steps, return, the task's reward terms and measures)
      eval.json       from `hatrl evaluate` (eval_history.jsonl keeps every evaluation; a packed run is not
                      written into: `--out DIR`)

One process at a time writes a run directory: :mod:`hatrl.lock`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import torch

from hatrl.config import TrainConfig, config_diff
from hatrl.errors import CheckpointError, HatrlError, RunDirError, StorageError, os_error_message

CONFIG, PROGRESS, CHECKPOINT, EVAL, EVAL_HISTORY, EVALS = (
    "config.json", "progress.csv", "checkpoint.pt", "eval.json", "eval_history.jsonl", "evals.jsonl")
_NAMESPACES = ("rollout/", "train/", "time/")


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


VERSIONED = ("torch", "numpy", "mujoco", "gymnasium")
"""The packages whose versions every run records beside python's (what its numbers depend on)."""


def versions() -> dict[str, str]:
    """``{"python": ..., "torch": ..., "numpy": ..., "mujoco": ..., "gymnasium": ...}`` of this process."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in VERSIONED:
        try:
            out[name] = version(name)
        except PackageNotFoundError:  # pragma: no cover - all are dependencies
            out[name] = "not installed"
    return out


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows: the machine beside every
    timing a benchmark reports (machines differ between sessions; only ratios from one run compare)."""
    try:
        with open("/proc/cpuinfo") as fh:
            return next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def csv_key(key: str) -> str:
    """progress.csv column of a logging key: the engine's namespaces dropped, a method's (``hat/``) kept."""
    for ns in _NAMESPACES:
        if key.startswith(ns):
            return key[len(ns):]
    return key


class RunDir:
    """A run directory opened for writing: created fresh, or resumed from its checkpoint."""

    def __init__(self, path: Path, cfg: TrainConfig) -> None:
        self.path, self.cfg = Path(path), cfg
        self._csv_file: io.TextIOWrapper | None = None
        self._writer: csv.DictWriter | None = None
        self._columns: list[str] | None = None
        self._tb: Any = None

    # ---------------------------------------------------------------- open

    @classmethod
    def create(cls, path: str | Path, cfg: TrainConfig) -> RunDir:
        """A new run at ``path``; refuses an existing run or a non-empty directory (never overwrites)."""
        path = Path(path)
        cls.check_creatable(path)
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise StorageError(os_error_message(e, "creating", path)) from e
        from hatrl import __version__

        meta = {"config": cfg.to_dict(), "hatrl_version": __version__, "git_commit": git_commit(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "versions": versions()}
        atomic_write_text(path / CONFIG, json.dumps(meta, indent=2, sort_keys=True))
        return cls(path, cfg)

    @staticmethod
    def check_creatable(path: Path) -> None:
        """Raise unless ``path`` is absent or an empty directory, and not inside another run directory."""
        path = Path(path)
        refuse_results_only(path)
        for parent in path.resolve().parents:
            if (parent / CONFIG).is_file():
                raise RunDirError(f"--out {path} lies inside the run directory {parent}, whose files it would mix "
                                  "with (a committed pretrained run, a run of yours): choose an --out outside it")
        if never_started(path):
            raise RunDirError(f"{path} holds a run that stopped before its first checkpoint; pass --resume to "
                              "start it over (with any options), or choose another --out")
        if (path / CONFIG).exists():
            raise RunDirError(f"{path} already holds a run; pass --resume to continue it, or choose another --out")
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise RunDirError(f"--out {path} exists and is not an empty directory; choose another --out")

    @classmethod
    def open_resume(cls, path: str | Path, cfg: TrainConfig) -> RunDir:
        """Reopen ``path`` to continue it; its saved config must equal ``cfg``, except that a larger ``--steps``
        extends the run (a finished one too): the new budget is saved, and the extension is appended to
        ``config.json``'s ``extended`` (time, old and new steps). Not with ``anneal_lr``, whose schedule the
        budget sets: an extension would change the learning rate of the updates already run."""
        path = Path(path)
        saved = read_config(path)
        diff = config_diff(saved.to_dict(), dataclasses.replace(cfg, total_steps=saved.total_steps).to_dict())
        if diff:
            raise RunDirError(f"--resume: the config given differs from the one saved in {path / CONFIG}: "
                              + "; ".join(diff) + ". Resume with the same options, or start a new --out")
        if cfg.total_steps != saved.total_steps:
            if cfg.total_steps < saved.total_steps:
                raise RunDirError(f"--resume --steps {cfg.total_steps}: the run in {path} was planned for "
                                  f"{saved.total_steps} steps; a run can be extended, not shortened (resume with "
                                  f"--steps {saved.total_steps} or more)")
            if cfg.ppo.anneal_lr:
                raise RunDirError(f"--resume --steps {cfg.total_steps}: the run in {path} anneals its learning rate "
                                  f"over its {saved.total_steps} steps, so it cannot be extended (start a new "
                                  "--out)")
            meta = json.loads((path / CONFIG).read_text())
            meta["config"]["total_steps"] = cfg.total_steps
            meta.setdefault("extended", []).append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                    "from_steps": saved.total_steps, "to_steps": cfg.total_steps})
            atomic_write_text(path / CONFIG, json.dumps(meta, indent=2, sort_keys=True))
        cls._record_resume_versions(path)
        return cls(path, cfg)

    @staticmethod
    def _record_resume_versions(path: Path) -> None:
        """A resume under versions other than the run's last ones is appended to config.json's ``resumed_with``
        (with the time), so the run says every set of versions it was made with (``hatrl report`` lists them)."""
        meta = json.loads((path / CONFIG).read_text())
        now = versions()
        history = [meta.get("versions")] + [r["versions"] for r in meta.get("resumed_with", [])]
        if history[-1] == now:
            return
        meta.setdefault("resumed_with", []).append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "versions": now})
        atomic_write_text(path / CONFIG, json.dumps(meta, indent=2, sort_keys=True))

    # ---------------------------------------------------------------- progress

    def open_progress(self, keep_updates: int) -> None:
        """Open progress.csv for appending, after dropping rows past update ``keep_updates`` (a resumed run
        recomputes the updates after its last checkpoint, so their old rows are replaced, not duplicated)."""
        f = self.path / PROGRESS
        rows: list[dict[str, str]] = []
        if f.exists() and f.stat().st_size > 0:
            with open(f, newline="") as fh:
                reader = csv.DictReader(fh)
                self._columns = list(reader.fieldnames or [])
                rows = [r for r in reader if r.get("update") and int(r["update"]) <= keep_updates]
            tmp = f.with_suffix(".csv.tmp")
            with open(tmp, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=self._columns)
                w.writeheader()
                w.writerows(rows)
            os.replace(tmp, f)
        self._csv_file = open(f, "a", newline="")  # noqa: SIM115 (kept open for the run)
        if self._columns:
            self._writer = csv.DictWriter(self._csv_file, fieldnames=self._columns, extrasaction="ignore")
        if self.cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.path), purge_step=keep_updates + 1 if keep_updates else None)

    def _widen(self, new: list[str]) -> None:
        """Add columns ``new`` to progress.csv (a run resumed by a hatrl that logs more than the one that started
        it): the file is rewritten once with the wider header, the earlier rows' new cells empty (NaN to
        :func:`hatrl.analysis.curves.read_progress`)."""
        assert self._csv_file is not None and self._columns is not None
        f = self.path / PROGRESS
        self._csv_file.close()
        with open(f, newline="") as fh:
            rows = list(csv.DictReader(fh))
        self._columns = [*self._columns, *new]
        tmp = f.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=self._columns, restval="")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, f)
        self._csv_file = open(f, "a", newline="")  # noqa: SIM115 (kept open for the run)
        self._writer = csv.DictWriter(self._csv_file, fieldnames=self._columns, extrasaction="ignore")

    def log(self, row: dict[str, Any]) -> None:
        """Append one update's row to progress.csv (flushed) and TensorBoard."""
        flat = {csv_key(k): v for k, v in row.items()}
        if self._writer is None:
            assert self._csv_file is not None, "call open_progress first"
            self._columns = list(flat)
            self._writer = csv.DictWriter(self._csv_file, fieldnames=self._columns, extrasaction="ignore")
            self._writer.writeheader()
        elif self._columns is not None and (new := [k for k in flat if k not in self._columns]):
            self._widen(new)
        try:
            self._writer.writerow(flat)
            self._csv_file.flush()
        except OSError as e:
            raise StorageError(os_error_message(e, "writing", self.path / PROGRESS)) from e
        if self._tb is not None:
            step = int(row["env_steps"])
            for k, v in row.items():
                if isinstance(v, int | float) and not isinstance(v, bool) and k not in ("env_steps",):
                    if not (isinstance(v, float) and math.isnan(v)):
                        self._tb.add_scalar(k if "/" in k else f"rollout/{k}", v, step)

    def open_evals(self, keep_updates: int) -> None:
        """Drop the periodic evaluations past update ``keep_updates`` from evals.jsonl (a resumed run recomputes
        those updates, and their evaluations with them: the same numbers, since training is bit-exact)."""
        f = self.path / EVALS
        if f.exists():
            lines = [ln for ln in f.read_text().splitlines() if ln.strip()]
            kept = [ln for ln in lines if json.loads(ln)["update"] <= keep_updates]
            if len(kept) != len(lines):
                atomic_write_text(f, "".join(ln + "\n" for ln in kept))

    def log_eval(self, result: dict[str, Any]) -> None:
        """Append one periodic evaluation to evals.jsonl (and its return and task measures to TensorBoard)."""
        with open(self.path / EVALS, "a") as fh:
            fh.write(json.dumps(result) + "\n")
        if self._tb is not None:
            step = int(result["env_steps"])
            self._tb.add_scalar("eval/return_mean", result["return_mean"], step)
            for k, v in {**result["reward_terms_mean"], **result["info_at_end_mean"]}.items():
                self._tb.add_scalar(f"eval/{k}", v, step)

    def close(self) -> None:
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    # ---------------------------------------------------------------- checkpoints

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        save_atomic(state, self.path / CHECKPOINT)


NAME_MAX = 255
"""Bytes per file name on Linux's file systems (ext4, xfs, tmpfs, NFS)."""


def _tmp_path(path: Path) -> Path:
    """A temporary name beside ``path`` that no other process or thread uses (several sweeps may write into one
    directory: with one shared name, one sweep's rename took the other's file and it crashed), ending in ``.tmp``
    (what ``hatrl export`` leaves out), and no longer than :data:`NAME_MAX`: a long name (a sweep's record of a
    transfer variant's job, ~235 bytes) keeps its start and a digest of itself, so the process and thread ids fit
    (without it, writing such a record failed with "file name too long")."""
    suffix = f".{os.getpid()}-{threading.get_ident()}.tmp"
    return path.with_name(fit_name(path.name, NAME_MAX - len(suffix)) + suffix)


def fit_name(name: str, limit: int, key: str | None = None) -> str:
    """``name`` if it has at most ``limit`` bytes, else its start, ``~`` and 16 hex digits of the SHA-1 of ``key``
    (default ``name``) in ``limit`` bytes: distinct names stay distinct, equal ones equal."""
    if len(name.encode()) <= limit:
        return name
    digest = hashlib.sha1((name if key is None else key).encode()).hexdigest()[:16]
    return name.encode()[:limit - 17].decode(errors="ignore") + "~" + digest


def write_atomic(path: Path, data: bytes | memoryview, fsync: bool = False) -> None:
    """Write ``data`` to a temporary file (``fsync`` it), then rename it over ``path``: readers see the old or
    the new file, never a torn one, and concurrent writers do not trip over each other's temporary file. When the
    write fails (full disk, read-only file system) the temporary file is removed, ``path`` is left as it was, and
    a :class:`StorageError` names ``path``."""
    tmp = _tmp_path(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise StorageError(os_error_message(e, "writing", path)) from e


def atomic_write_text(path: Path, text: str) -> None:
    """:func:`write_atomic` of ``text`` (UTF-8)."""
    write_atomic(path, text.encode())


def eval_file(task: str | None = None) -> str:
    """``eval.json``, or for an evaluation on another task than the run's, ``eval-<Name>.json``."""
    return EVAL if task is None else f"eval-{task.split('/')[-1]}.json"


def write_eval(path: Path, result: dict[str, Any], name: str = EVAL) -> None:
    """Write an evaluation's ``result`` to ``path/name`` and append it to ``path/eval_history.jsonl``."""
    atomic_write_text(Path(path) / name, json.dumps(result, indent=2))
    try:
        with open(Path(path) / EVAL_HISTORY, "a") as fh:
            fh.write(json.dumps(result) + "\n")
    except OSError as e:
        raise StorageError(os_error_message(e, "writing", Path(path) / EVAL_HISTORY)) from e


def save_atomic(obj: Any, path: Path) -> None:
    """torch.save, fsync, rename over ``path`` (:func:`write_atomic`): a kill never leaves a torn file. The
    checkpoint is serialized in memory first, so a full disk is a plain OSError from the write (torch's own
    writer turns it into ``unexpected pos``), and the temporary file goes with it."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    write_atomic(path, buf.getbuffer(), fsync=True)


def check_writable(path: Path, what: str) -> None:
    """Raise a :class:`StorageError` unless a file can be created in directory ``path`` (probed with a temporary
    file: permissions, read-only mounts and root all answer truthfully), naming ``what`` would be written."""
    probe = _tmp_path(Path(path) / ".write-probe")
    try:
        with open(probe, "x"):
            pass
        probe.unlink()
    except OSError as e:
        raise StorageError(os_error_message(e, "writing", Path(path) / what)) from e


def last_update(run_dir: Path) -> int:
    """The ``update`` of the last complete row of ``progress.csv`` (0 when there is none); reads only the tail."""
    f = run_dir / PROGRESS
    try:
        with open(f, "rb") as fh:
            header = fh.readline().decode().rstrip("\n").split(",")
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            lines = fh.read().decode(errors="replace").split("\n")
    except OSError:
        return 0
    if "update" not in header:
        return 0
    col = header.index("update")
    for line in reversed(lines[:-1]):  # the last piece is "" or a row still being written
        parts = line.split(",")
        if len(parts) == len(header):
            try:
                return int(float(parts[col]))
            except ValueError:
                return 0
    return 0


def results_only(path: Path) -> bool:
    """Whether ``path`` holds a finished run's results without its checkpoint: config.json, a ``progress.csv``
    with every update of the config, no checkpoint.pt (as ``hatrl export`` copies a run). Nothing to continue from,
    and not a run that stopped before its first checkpoint either: what is there must not be discarded."""
    path = Path(path)
    if not (path / CONFIG).exists() or (path / CHECKPOINT).exists():
        return False
    try:
        total = read_config(path).num_updates
    except HatrlError:
        return False
    return last_update(path) >= total > 0


def refuse_results_only(path: Path) -> None:
    """Raise :class:`RunDirError` if ``path`` holds a finished run's results without its checkpoint."""
    if results_only(path):
        raise RunDirError(f"{path} holds a finished run's results without its checkpoint (as `hatrl export` "
                          "copies them): there is nothing to resume, and they are kept; train into another --out "
                          "(a sweep: a new --out, or --only-seeds for the seeds not there), or delete the "
                          "directory to train it again")


def never_started(path: Path) -> bool:
    """Whether ``path`` holds a run that stopped before its first checkpoint (config.json, no checkpoint.pt, not
    :func:`results_only`)."""
    return (Path(path) / CONFIG).exists() and not (Path(path) / CHECKPOINT).exists() and not results_only(path)


def discard_unstarted(path: Path, remove_dir: bool = False) -> bool:
    """Remove what a run that stopped before its first checkpoint left in ``path`` (config.json, progress.csv,
    TensorBoard events, temporary files: nothing worth keeping, and it would block the retry); the directory too
    when ``remove_dir`` and nothing else is in it. Files hatrl did not write are left alone. Returns whether
    ``path`` held such a run."""
    path = Path(path)
    if not path.is_dir() or (path / CHECKPOINT).exists() or results_only(path):
        return False
    held = (path / CONFIG).exists()
    for f in path.iterdir() if held else ():
        if f.name in (CONFIG, PROGRESS) or f.name.startswith("events.out.tfevents.") or f.name.endswith(".tmp"):
            with contextlib.suppress(OSError):
                f.unlink()
    if remove_dir:
        with contextlib.suppress(OSError):
            path.rmdir()  # only if empty
    return held


def read_config(path: str | Path) -> TrainConfig:
    """The TrainConfig saved in run directory ``path``, its method kwargs complete: as recorded, a kwarg it does not
    record at today's default (:meth:`hatrl.methods.registry.Method.resolve_kwargs` says why that is what the run
    was made with). A RunDirError for a config that names an option hatrl has removed
    (:data:`hatrl.policies.composite_config.REMOVED_OPTIONS`): its message says how to re-stamp it."""
    f = Path(path) / CONFIG
    if not f.exists():
        raise RunDirError(f"{path} is not a hatrl run directory (no {CONFIG})")
    try:
        cfg = TrainConfig.from_dict(json.loads(f.read_text())["config"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise RunDirError(f"{f} is unreadable ({e}); it was not written by hatrl or is damaged") from e
    from hatrl.methods import METHODS
    from hatrl.policies.composite_config import check_removed_options

    try:  # one error that says what to do, not a difference from every plan or an unknown key
        check_removed_options(cfg.policy_kwargs)
        check_removed_options(cfg.method_kwargs, method=cfg.method)
    except TypeError as e:
        raise RunDirError(f"{f} records an option hatrl no longer has: {e}") from None
    method = METHODS.get(cfg.method)
    if method is None:  # a method this hatrl does not have: as saved (building it names the problem)
        return cfg
    try:
        kwargs = method.resolve_kwargs(cfg.method_kwargs, transfer=cfg.init_from is not None)
    except HatrlError:  # a kwarg this hatrl does not know: as saved (building it names the problem)
        return cfg
    return dataclasses.replace(cfg, method_kwargs=kwargs)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint of run directory ``path``; a clear error when it is missing, truncated or corrupt."""
    f = Path(path) / CHECKPOINT
    if not f.exists():
        raise CheckpointError(f"{path} has no {CHECKPOINT} yet (the run stopped before its first checkpoint); "
                              "start it again with a new --out")
    try:
        ckpt = torch.load(f, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises several types for torn/corrupt files
        raise CheckpointError(f"{f} is truncated or corrupt ({type(e).__name__}: {e}); "
                              "it cannot be loaded — restart the run with a new --out") from e
    if not isinstance(ckpt, dict) or "engine" not in ckpt:
        raise CheckpointError(f"{f} is not a hatrl checkpoint")
    return ckpt

