"""Packed runs: a finished run directory made small enough to commit and share (``hatrl pack RUN DEST``).

A packed run is a run directory like any other (:mod:`hatrl.runs`), with three differences:

* ``checkpoint.pt`` keeps what acting and transferring need (the policy's parameters, the observation and
  reward statistics, the counters) and drops what only resuming needs (Adam's moments, the envs' simulator
  states, the RNG states, the last observation): about a quarter of the size (HAT on the ant: 3.9 MB -> 1.0 MB).
  Its ``"packed"`` entry records where it came from. ``hatrl transfer --from``, ``hatrl evaluate``, videos and
  the experiments' rollouts read it as they read a full one; ``--resume`` refuses it with a clear error.
* ``progress.csv`` has its floats written to :data:`PROGRESS_DIGITS` significant digits (integers as they were):
  the learning curve at plotting precision, about half the bytes.
* ``PACKED.json`` says what was packed, from where, when, and the source's files' sizes.

The evaluations (``eval*.json``, ``eval_history.jsonl``, ``evals.jsonl``) and ``config.json`` are copied as they
are; TensorBoard events and anything else are left out.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from hatrl.errors import CheckpointError, RunDirError
from hatrl.lock import run_lock
from hatrl.runs import (
    CHECKPOINT,
    CONFIG,
    EVAL_HISTORY,
    EVALS,
    PROGRESS,
    atomic_write_text,
    load_checkpoint,
    read_config,
    save_atomic,
)

PACKED = "PACKED.json"
PACKED_ENGINE_KEYS = ("policy", "obs_norm", "rew_scaler", "counters")
"""The engine state a packed checkpoint keeps: what :func:`hatrl.evaluation.evaluate`, the transfer set-up
(:func:`hatrl.transfer.init_transfer`) and the video recorder read."""
PROGRESS_DIGITS = 6
"""Significant digits of the floats of a packed ``progress.csv``: float32 training statistics carry ~7, and a
learning curve needs 3; 6 keeps every plotted value exact to the pixel and halves the file (HAT, 2M steps on the
ant: 2.4 MB -> 1.2 MB)."""


def is_packed(ckpt: dict[str, Any]) -> bool:
    """Whether checkpoint ``ckpt`` (:func:`hatrl.runs.load_checkpoint`) was written by :func:`pack_run`."""
    return "packed" in ckpt


def refuse_packed(ckpt: dict[str, Any], run_dir: str | Path) -> None:
    """Raise a :class:`CheckpointError` if ``ckpt`` is packed: it holds no optimizer or env state to resume."""
    if is_packed(ckpt):
        raise CheckpointError(f"{run_dir} is a packed run (`hatrl pack`: parameters and statistics only, no "
                              "optimizer or env state), so it cannot be resumed or extended; transfer from it "
                              f"(`hatrl transfer --from {run_dir} ...`) or evaluate it")


def round_progress(src: Path, dest: Path) -> None:
    """Write ``src`` (a ``progress.csv``) to ``dest`` with its floats at :data:`PROGRESS_DIGITS` significant digits
    (integers, text and the header as they were), atomically."""
    with open(src, newline="") as fh:
        rows = list(csv.reader(fh))
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    for i, row in enumerate(rows):
        if i == 0:
            w.writerow(row)
            continue
        w.writerow([_round_cell(x) for x in row])
    atomic_write_text(dest, out.getvalue())


def _round_cell(x: str) -> str:
    if not x or x.lstrip("-").isdigit():
        return x
    try:
        v = float(x)
    except ValueError:
        return x
    return f"{v:.{PROGRESS_DIGITS}g}"


def pack_run(run_dir: str | Path, dest: str | Path) -> dict[str, Any]:
    """Write the packed copy of run directory ``run_dir`` to ``dest`` (a new directory: an existing one is
    refused, nothing is overwritten); returns what ``PACKED.json`` records. The copy is built under a temporary
    name beside ``dest`` and renamed into place, so an interrupted pack leaves no half-made ``dest``."""
    src, dest = Path(run_dir), Path(dest)
    # a run still training would be copied mid-update (progress.csv ahead of its checkpoint); and no training
    # starts in it while the copy is made
    with run_lock(src, create=False, hint="pack it when that process has ended"):
        return _pack(src, dest)


def _pack(src: Path, dest: Path) -> dict[str, Any]:
    cfg = read_config(src)  # a RunDirError unless src is a run directory
    ckpt = load_checkpoint(src)
    if is_packed(ckpt):
        raise RunDirError(f"{src} is packed already; copy the directory instead")
    if dest.exists():
        raise RunDirError(f"{dest} exists; choose a new destination (a pack never overwrites)")
    if dest.resolve().is_relative_to(src.resolve()):
        raise RunDirError(f"the destination {dest} must lie outside the run {src}")
    counters = ckpt["engine"]["counters"]
    total = cfg.num_updates
    info = {"source": str(src), "packed": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "task": cfg.task, "method": cfg.method, "seed": cfg.seed, "env_steps": int(counters["env_steps"]),
            "updates": int(counters["update_idx"]), "updates_planned": total,
            "finished": int(counters["update_idx"]) >= total, "progress_digits": PROGRESS_DIGITS,
            "source_bytes": {f.name: f.stat().st_size for f in sorted(src.iterdir()) if f.is_file()}}
    tmp = dest.with_name(f".{dest.name}.{os.getpid()}.packing")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        slim = {k: v for k, v in ckpt.items() if k != "engine"}
        slim["engine"] = {k: ckpt["engine"][k] for k in PACKED_ENGINE_KEYS}
        slim["packed"] = {k: info[k] for k in ("source", "packed", "env_steps", "updates")}
        save_atomic(slim, tmp / CHECKPOINT)
        shutil.copy2(src / CONFIG, tmp / CONFIG)
        if (src / PROGRESS).exists():
            round_progress(src / PROGRESS, tmp / PROGRESS)
        for f in sorted(src.iterdir()):
            if f.is_file() and (f.name.startswith("eval") and f.suffix == ".json" or f.name in (EVAL_HISTORY, EVALS)):
                shutil.copy2(f, tmp / f.name)
        info["bytes"] = {f.name: f.stat().st_size for f in sorted(tmp.iterdir())}
        atomic_write_text(tmp / PACKED, json.dumps(info, indent=2, sort_keys=True))
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return info
