"""Re-stamp result trees once for the removal of hatrl's compatibility layer (issue 40): rewrite the files that
record a removed option, or that relied on a read-time fill-in, so that today's hatrl reads them as they were
meant and nothing needs the old rules any more.

    python tools/restamp_removed_options.py DIR [DIR ...] [--dry-run]

``DIR``: any tree of run directories, results or packs (``runs/standard``, ``results/``, ``pretrained/``). It
rewrites, in place:

* every run config (``config.json``, and the copy a rollout keeps in ``rollout.json``):
  - ``dr_std_grad: true`` (in ``method_kwargs`` or ``policy_kwargs``) is dropped: DR's gradient always reaches
    the primitives' means and stds now, which is what ``true`` did. ``dr_std_grad: false`` (DR through the means
    only) is refused: no hatrl computes it any more, so such a run cannot be carried over;
  - a HAT pretraining (``method: hat``, no ``init_from``) whose ``method_kwargs`` lack ``kl_max`` gets
    ``kl_max: 2.0``: such a run was made before run directories recorded every kwarg, when DR's bound defaulted
    to 2 (hatrl used to fill it in when reading; today's default is 10);
  - ``config.json`` records what was done under ``restamped`` (time, tool, changes);
* ``PACKED.json`` beside a rewritten ``config.json``: its size in ``bytes``;
* the ablation's manifest (``experiments/ablation.json``) written before its variants had keys of their own:
  the series recorded as method ``hat`` under the label ``HAT w/o DR``, ``HAT w/o UR`` or ``HAT w/o DR, UR`` get
  the key ``hat-no-dr``, ``hat-no-ur`` or ``hat-no-dr-ur`` (hatrl used to map the labels when reading).

Checkpoints are left as they are: the copy of the config a checkpoint holds is never read (a run's config is its
``config.json``). Nothing is written unless every file can be re-stamped: a refused config, a file whose JSON
layout is not one hatrl writes, or a run directory that a training holds (its ``flock``) stops the tool before its
first write, with the reasons, exit status 1. Every write is atomic (a temporary file, fsync, rename), and a tree
already re-stamped is left unchanged (running it again prints that there is nothing to do). Only the standard
library is used, so it runs beside any hatrl version.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import fcntl
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

TOOL = "tools/restamp_removed_options.py"
LEGACY_KL_MAX = 2.0
"""DR's bound of HAT pretrainings made before run directories recorded every kwarg."""
ABLATION_KEYS = {"HAT w/o DR": "hat-no-dr", "HAT w/o UR": "hat-no-ur", "HAT w/o DR, UR": "hat-no-dr-ur"}
"""The ablation variants' keys by the labels that old manifests recorded them under (as method ``hat``)."""
LAYOUTS = ({"indent": 2, "sort_keys": True}, {"indent": 1}, {}, {"indent": 2}, {"indent": 1, "sort_keys": True},
           {"sort_keys": True})
"""The ``json.dumps`` layouts hatrl writes (config.json and PACKED.json; manifests; rollout.json), tried in turn:
a file is rewritten in the layout that reproduces it byte for byte."""


class Refused(Exception):
    """A file this tool must not rewrite; the message says why."""


def restamp_config(cfg: dict[str, Any]) -> list[str]:
    """Re-stamp run config ``cfg`` (``TrainConfig.to_dict()``) in place; returns the changes made (none: already
    re-stamped, or nothing to do). Raises :class:`Refused` for a ``dr_std_grad`` other than ``true``."""
    changes = []
    for section in ("method_kwargs", "policy_kwargs"):
        kw = cfg.get(section)
        if isinstance(kw, dict) and "dr_std_grad" in kw:
            if kw["dr_std_grad"] is not True:
                raise Refused(f"{section}.dr_std_grad is {json.dumps(kw['dr_std_grad'])}: DR's gradient through the "
                              "means only was removed from hatrl (it measured no better: "
                              "docs/decisions/hat-regularizers.md), so this run cannot be carried over; move it out "
                              "of the tree")
            del kw["dr_std_grad"]
            changes.append(f"{section}.dr_std_grad: true dropped (always on now)")
    kw = cfg.get("method_kwargs")
    if cfg.get("method") == "hat" and cfg.get("init_from") is None and isinstance(kw, dict) and "kl_max" not in kw:
        kw["kl_max"] = LEGACY_KL_MAX
        changes.append(f"method_kwargs.kl_max: {LEGACY_KL_MAX} filled in (DR's bound when the run was made)")
    return changes


def restamp_manifest(manifest: dict[str, Any]) -> list[str]:
    """Give the ablation variants of an old manifest their keys, in place; returns the changes made."""
    if manifest.get("experiment") != "ablation":
        return []
    changes = []
    for s in manifest.get("series", []):
        key = ABLATION_KEYS.get(s.get("label"))
        if key is not None and s.get("method") == "hat":
            s["method"] = key
            changes.append(f"series {s.get('panel')!r} / {s['label']!r}: method hat -> {key}")
    return changes


def _layout(text: str, obj: Any, path: Path) -> dict[str, Any]:
    for layout in LAYOUTS:
        if json.dumps(obj, **layout) == text.rstrip("\n"):
            return layout
    raise Refused(f"{path}: its JSON layout is not one hatrl writes; re-stamp it by hand")


def _dump(obj: Any, layout: dict[str, Any], old_text: str) -> str:
    return json.dumps(obj, **layout) + old_text[len(old_text.rstrip("\n")):]  # its trailing newline, if any


def plan(roots: list[Path]) -> dict[Path, tuple[str, list[str]]]:
    """Every file to rewrite under ``roots``: ``{path: (new text, changes)}``. Raises :class:`Refused` listing every
    file that cannot be re-stamped (nothing has been written then)."""
    out: dict[Path, tuple[str, list[str]]] = {}
    refused = []
    for root in roots:
        for path in sorted(_json_files(root)):
            try:
                text = path.read_text()
                obj = json.loads(text)
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                continue  # not a file hatrl wrote
            if not isinstance(obj, dict):
                continue
            try:
                if path.name in ("config.json", "rollout.json") and isinstance(obj.get("config"), dict):
                    changes = restamp_config(obj["config"])
                elif path.parent.name == "experiments" and isinstance(obj.get("series"), list):
                    changes = restamp_manifest(obj)
                else:
                    continue
                if not changes:
                    continue
                layout = _layout(text, json.loads(text), path)
                if path.name == "config.json":
                    obj.setdefault("restamped", []).append({"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                            "tool": TOOL, "changes": changes})
                out[path] = (_dump(obj, layout, text), changes)
            except Refused as e:
                refused.append(f"{path}: {e}" if not str(e).startswith(str(path)) else str(e))
    for path, (new, _) in list(out.items()):
        packed = path.parent / "PACKED.json"
        if path.name != "config.json" or not packed.is_file():
            continue
        try:
            text = packed.read_text()
            info = json.loads(text)
            if isinstance(info.get("bytes"), dict) and "config.json" in info["bytes"]:
                info["bytes"]["config.json"] = len(new.encode())
                out[packed] = (_dump(info, _layout(text, json.loads(text), packed), text),
                               ["bytes.config.json: the new size of config.json"])
        except (OSError, json.JSONDecodeError) as e:
            refused.append(f"{packed}: unreadable ({e})")
        except Refused as e:
            refused.append(str(e))
    if refused:
        raise Refused("\n".join(refused))
    return out


def _json_files(root: Path) -> Iterator[Path]:
    if root.is_file():
        yield root
        return
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if not d.startswith(".")]
        for f in filenames:
            if f.endswith(".json"):
                yield Path(dirpath) / f


@contextlib.contextmanager
def _locked(dirs: list[Path]) -> Iterator[None]:
    """Hold hatrl's run lock (an exclusive ``flock`` on the directory, :mod:`hatrl.lock`) on every directory in
    ``dirs`` that holds a ``config.json``: a training that holds one refuses the re-stamp before any write."""
    fds, busy = [], []
    try:
        for d in dirs:
            if not (d / "config.json").is_file():
                continue
            fd = os.open(d, os.O_RDONLY)
            fds.append(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    busy.append(str(d))
                # a file system without flock on directories: unlocked, as hatrl itself runs there
        if busy:
            raise Refused("being written by a running training (re-stamp them when it has ended): "
                          + ", ".join(busy))
        yield
    finally:
        for fd in fds:
            os.close(fd)


def write_atomic(path: Path, text: str) -> None:
    """``text`` to ``path`` through a temporary file in its directory, fsync, rename; the file's mode is kept."""
    mode = path.stat().st_mode & 0o7777
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="trees to re-stamp (run, results, pack dirs)")
    ap.add_argument("--dry-run", action="store_true", help="print what would change; write nothing")
    args = ap.parse_args(argv)
    missing = [str(d) for d in args.dirs if not d.exists()]
    if missing:
        print(f"restamp: no such file or directory: {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        todo = plan(args.dirs)
        if not todo:
            print(f"restamp: nothing to re-stamp under {', '.join(map(str, args.dirs))}")
            return 0
        if args.dry_run:
            for path, (_, changes) in todo.items():
                print(f"would re-stamp {path}: {'; '.join(changes)}")
            return 0
        with _locked(sorted({p.parent for p in todo})):
            for path, (text, changes) in todo.items():
                write_atomic(path, text)
                print(f"re-stamped {path}: {'; '.join(changes)}")
    except Refused as e:
        print(f"restamp: refused, nothing written:\n{e}", file=sys.stderr)
        return 1
    print(f"restamp: {len(todo)} files rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
