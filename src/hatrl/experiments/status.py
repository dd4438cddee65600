"""What a sweep shows of itself: the live view (one status line on a terminal, job events on lines of their own) and
``sweep/status.json``, which :func:`read_status` reads as it is true now (a killed sweep's ``running`` repaired to
``dead``). The sweep that writes them: :class:`hatrl.experiments.runner.Sweep`.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from hatrl.experiments.work import is_locked, sweep_dir
from hatrl.runs import atomic_write_text

STALE_AFTER_S = 300.0
"""A status written on another host (a shared file system) with no update for this long is stale: its writer
refreshes it every few seconds while it runs, and its pid cannot be checked from here."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def read_status(out: Path) -> dict[str, Any] | None:
    """``out/sweep/status.json`` as it is true now (None when there is none): a ``running`` status whose sweep
    process is gone (its pid is dead on this host; on another host, no update for :data:`STALE_AFTER_S`) is
    repaired, in the file too, to ``state: dead``, its running jobs moved to ``interrupted`` (their records
    in ``sweep/jobs/`` as well). Rerunning the sweep resumes them."""
    d = sweep_dir(Path(out))
    try:
        st = json.loads((d / "status.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not isinstance(st, dict) or st.get("state", "running") != "running":
        return st
    pid, host = st.get("pid"), st.get("host")
    if host == socket.gethostname() and isinstance(pid, int):
        dead = not _alive(pid)
    else:  # another host, or a file from before pids were recorded: judge by its age
        dead = time.time() - float(st.get("updated", 0.0)) > STALE_AFTER_S
    if not dead:
        return st
    stopped = {r["job"] for r in st.get("running", [])}
    with contextlib.suppress(OSError, json.JSONDecodeError):  # a read-only copy is still reported truthfully
        # the records too, of the jobs started after the last status write as well; a job whose lock is held is
        # running, in another sweep into this directory
        for f in sorted((d / "jobs").glob("*.json")):
            rec = json.loads(f.read_text())
            if rec.get("status") == "running" and not is_locked(Path(out), rec["id"]):
                stopped.add(rec["id"])
                rec["status"] = "interrupted"
                atomic_write_text(f, json.dumps(rec, indent=1))
    st.update(state="dead", running=[], interrupted=sorted(stopped),
              note=f"the sweep process (pid {pid} on {host}) stopped without a word (killed?); "
                   "rerun the command to resume")
    with contextlib.suppress(OSError):
        atomic_write_text(d / "status.json", json.dumps(st, indent=1))
    return st


def fmt_duration(s: float) -> str:
    """``s`` seconds as ``1h05m`` or ``4m07s`` (``?`` for NaN or infinity)."""
    if s != s or s == float("inf"):
        return "?"
    s = int(s)
    h, m = divmod(s // 60, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s % 60:02d}s"


class LiveView:
    """One status line, redrawn in place on a terminal (every ``tty_every`` s) or printed every ``plain_every`` s
    otherwise; job events (done, failed) on lines of their own."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False, tty_every: float = 1.0,
                 plain_every: float = 60.0) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every = tty_every if self.tty else plain_every
        self._last = 0.0
        self._line = ""

    def event(self, msg: str) -> None:
        if self.quiet:
            return
        if self.tty and self._line:
            self.stream.write("\r\x1b[K")
        self.stream.write(f"[{time.strftime('%H:%M:%S')}] {msg}\n")
        if self.tty and self._line:
            self.stream.write(self._line)
        self.stream.flush()

    def status(self, line: str, force: bool = False) -> None:
        now = time.time()
        if self.quiet or (not force and now - self._last < self.every):
            return
        self._last = now
        self._line = line
        if self.tty:
            self.stream.write("\r\x1b[K" + line)
        else:
            self.stream.write(f"[{time.strftime('%H:%M:%S')}] {line}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._line and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
