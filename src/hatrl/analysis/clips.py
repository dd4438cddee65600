"""``hatrl report DIR --clips``: a short GIF of each arm's best and median seed on its target task, linked from
the experiment's section of the report, so a reader can see what a number means (an ant that walks to its goals,
or one that stands still).

Which seeds: an arm's finished runs ranked by the report's own measure of skill where every one of them has it,
the progress measure of its deterministic evaluation (:data:`hatrl.analysis.results.PROGRESS_KEYS`: goals reached,
or obstacles passed), else by its final return (:mod:`hatrl.analysis.results`); :func:`pick_seeds` says how ties
and even seed counts are settled. Which arms: every series with a target task (the transfers and Scratch); the
ablation's random-weights arms have none (they are pretrained primitives, not a policy on a task).

What a clip shows: :func:`hatrl.video.record_video` of the run's final policy, deterministic, the first
``steps`` steps of the seed's **median episode** of its evaluation (by return, :func:`median_episode`: the
experiments' evaluations are ``hatrl evaluate``'s episodes from seed 0, and the ones before the median run
unrendered, so the clip is that very episode), in real time at :data:`CLIP_FPS` frames per second. The median
episode and not the first: one seed's episodes differ (a standard-scale HAT seed that reaches 13.7 goals per
episode stands still in its first), and a clip should show what the number means.

Rendering costs seconds per clip on a CPU (software OpenGL), so it is opt-in, and a clip is rendered again only
when its run's checkpoint is newer than it or the clip settings changed (``DIR/clips/index.json`` records them);
a run that is in two experiments (the comparison's HAT and the period's P=5) is rendered once and copied. Every
clip is written to a temporary file and renamed, so an interrupted report leaves no partial GIF.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hatrl.analysis.results import PROGRESS_KEYS, ExperimentResults, Series

CLIPS_DIR = "clips"
"""Where the clips go, in the results directory: ``clips/<experiment>/<panel>/<method>[_x<x>]_<pick>_seed<N>.gif``."""
INDEX = "index.json"
CLIP_STEPS = 200
"""Steps per clip: 10 s of the ant and the cheetah (20 steps/s), 1.6 s of the walker (125 steps/s)."""
CLIP_SIZE = (240, 180)
"""Width, height in pixels."""
CLIP_FPS = 7
"""Frames per second of a clip at most, played in real time: every 3rd step of the ant and the cheetah (6.7 frames
per second), every 18th of the walker. A walking ant's tracking camera moves the whole checkered floor in every
frame, so a GIF's size is about its number of frames times its pixels: the default 200 ant steps are 67 frames,
well under 1 MB at :data:`CLIP_SIZE`."""
NO_CHECKPOINT = "no checkpoint"
NOT_RENDERED = "not rendered yet: `hatrl report --clips` renders it"


@dataclass
class Clip:
    """One clip of an arm (a series): which seed, why it was picked, and where it goes."""

    series: Series
    pick: str
    """``best``, ``median``, or ``best, median`` (one seed finished: it is both)."""
    seed: int
    measure: str
    """What the seeds were ranked by: a progress measure's label (``goals reached``) or ``final return``."""
    value: float
    path: str
    """Relative to the results directory (POSIX), as the report links it."""
    episode: int = 0
    """The evaluation episode shown (0-based): the seed's median by return (:func:`median_episode`)."""
    skipped: str = ""
    """Why it was not rendered (:data:`NO_CHECKPOINT`, a broken checkpoint's error); empty when it was."""

    @property
    def run_id(self) -> str:
        return self.series.runs[self.seed].id


def pick_seeds(values: dict[int, float], tiebreak: dict[int, float] | None = None) -> tuple[int, int]:
    """The best and the median seed of ``values`` (seed -> measure, higher is better): ``(best, median)``.

    The seeds are ranked best first by the measure, equal measures by ``tiebreak`` (higher first; e.g. the final
    return under a tied goal count), then by the lower seed number; NaN ranks last. The median is the seed at rank
    ``n // 2`` (0-based): the middle one for an odd count, the worse of the two middle ones for an even count (so
    two seeds give two different clips, and the median is never flattered). One seed is both."""
    if not values:
        raise ValueError("pick_seeds needs at least one seed")
    tiebreak = tiebreak or {}

    def key(seed: int) -> tuple:
        v, t = values[seed], tiebreak.get(seed, math.nan)
        return (math.isnan(v), -v if not math.isnan(v) else 0.0, math.isnan(t), -t if not math.isnan(t) else 0.0,
                seed)

    ranked = sorted(values, key=key)
    return ranked[0], ranked[len(ranked) // 2]


def median_episode(rollout: dict[str, Any] | None) -> int:
    """The median episode (0-based) of an evaluation by its episode ``returns``: ranked best first (equal returns:
    the earlier episode first), the one at rank ``n // 2``, the worse of the middle two for an even count, as
    :func:`pick_seeds`. 0 when the evaluation lists no returns."""
    returns = (rollout or {}).get("returns", [])
    return pick_seeds({i: float(r) for i, r in enumerate(returns)})[1] if returns else 0


def seed_measure(s: Series) -> tuple[str, dict[int, float], dict[int, float]]:
    """What ``s``'s finished seeds are ranked by: ``(label, seed -> value, seed -> tie-break)``. The progress measure
    of the deterministic evaluation (the report's evaluation table's, :data:`~hatrl.analysis.results.PROGRESS_KEYS`)
    where every finished seed has it, tie-broken by the final return; else the final return."""
    finals = {seed: r.final_return() for seed, r in s.runs.items()}
    evs = s.rollouts.get("evaluate", {})
    for key, label in PROGRESS_KEYS:
        vals = {seed: evs.get(seed, {}).get("info_at_end_mean", {}).get(key) for seed in s.runs}
        if vals and all(v is not None for v in vals.values()):
            return label, {k: float(v) for k, v in vals.items()}, finals
    return "final return", finals, {}


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=+-]+", "-", text).strip("-") or "_"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def plan_clips(exp: ExperimentResults) -> list[Clip]:
    """The clips of ``exp``: best and median seed of every series with a target task and a finished run."""
    clips, stems = [], set()
    for s in exp.series:
        if not s.runs or s.spec.get("target", s.panel) is None:
            continue
        measure, values, tiebreak = seed_measure(s)
        best, median = pick_seeds(values, tiebreak)
        stem = f"{CLIPS_DIR}/{_slug(exp.name)}/{_slug(s.panel)}/{_slug(s.method)}" + \
            ("" if s.x is None else f"_x{_slug(_num(s.x))}")
        if stem in stems:  # two arms of one method, task and x (told apart by their labels only)
            stem += f"-{_slug(s.label)}"
        stems.add(stem)
        picks = [("best", best), ("median", median)] if best != median else [("best, median", best)]
        evs = s.rollouts.get("evaluate", {})
        for pick, seed in picks:
            clips.append(Clip(s, pick, seed, measure, values[seed],
                              f"{stem}_{pick.split(',')[0]}_seed{seed}.gif", median_episode(evs.get(seed))))
    return clips


def _read_index(d: Path) -> dict[str, Any]:
    try:
        index = json.loads((d / INDEX).read_text())
        return index if isinstance(index, dict) else {}
    except (OSError, json.JSONDecodeError):
        return {}


def kept_clips(out: Path, clips: list[Clip]) -> int | None:
    """What ``hatrl report`` without ``--clips`` shows: the clips as last rendered, nothing rendered or removed.
    Each of ``clips`` that ``out/clips`` holds for its run and episode (``index.json``) is shown; the others are
    marked ``skipped`` (:data:`NO_CHECKPOINT`, or :data:`NOT_RENDERED`). Returns the steps the held ones were
    rendered at, or None when it holds none of them (the report then has no clips section). No mtimes are compared:
    a fresh clone's files all have the checkout's, and ``--clips`` is what renders a stale clip again."""
    from hatrl.runs import CHECKPOINT

    index = _read_index(out / CLIPS_DIR)
    steps = None
    for c in clips:
        entry = index.get(c.path, {})
        if (out / c.path).exists() and entry.get("run") == c.run_id and entry.get("episode", 0) == c.episode:
            steps = steps or entry.get("settings", {}).get("steps", CLIP_STEPS)
        else:
            c.skipped = NOT_RENDERED if (out / c.run_id / CHECKPOINT).exists() else NO_CHECKPOINT
    return steps


def _tmp(path: Path) -> Path:
    """Where ``path`` is rendered before its rename: hidden, and still ``.gif`` (:func:`record_video` writes by the
    suffix)."""
    return path.with_name(f".tmp-{path.name}")


def render_clips(out: Path, clips: list[Clip], steps: int = CLIP_STEPS, size: tuple[int, int] = CLIP_SIZE,
                 log: Callable[[str], None] | None = None) -> str | None:
    """Render ``clips`` under ``out`` (or keep the ones still valid); sets each clip's ``skipped`` where it could not
    be rendered. Returns None, or the renderer's error message when MuJoCo cannot render at all (the remaining
    clips are then left as they are: each would fail the same way)."""
    from hatrl.errors import HatrlError
    from hatrl.runs import CHECKPOINT, atomic_write_text
    from hatrl.video import RenderError, record_video

    root = out / CLIPS_DIR
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.rglob(".tmp-*.gif"):  # left by a process killed mid-clip (an exception removes its own)
        stale.unlink(missing_ok=True)
    index = _read_index(root)
    settings = {"steps": steps, "width": size[0], "height": size[1], "fps": CLIP_FPS}
    done: dict[tuple[str, int], Path] = {}  # (run id, episode) -> a clip valid now, to copy for another experiment
    todo = []
    for c in clips:
        path, ckpt = out / c.path, out / c.run_id / CHECKPOINT
        entry = index.get(c.path, {})
        fresh = path.exists() and entry.get("run") == c.run_id and entry.get("settings") == settings and \
            entry.get("episode", 0) == c.episode and (not ckpt.exists() or ckpt.stat().st_mtime <= path.stat().st_mtime)
        if fresh:
            done.setdefault((c.run_id, c.episode), path)
        elif not ckpt.exists():
            c.skipped = NO_CHECKPOINT
        else:
            todo.append((c, path))
    error = None
    try:
        for i, (c, path) in enumerate(todo, start=1):
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = _tmp(path)
            copy = done.get((c.run_id, c.episode))
            if log is not None:
                log(f"clip {i}/{len(todo)}: {c.path}" + (f" (a copy of {copy.relative_to(out)})" if copy else ""))
            try:
                if copy is not None:
                    shutil.copyfile(copy, tmp)
                else:
                    record_video(out / c.run_id, tmp, max_steps=steps, width=size[0], height=size[1],
                                 max_fps=CLIP_FPS, first_episode=c.episode)
                tmp.replace(path)
            except RenderError as e:
                error = str(e)
                break
            except HatrlError as e:  # a truncated or corrupt checkpoint: that clip is skipped, the others go on
                c.skipped = str(e)
                continue
            finally:
                tmp.unlink(missing_ok=True)
            done.setdefault((c.run_id, c.episode), path)
            index[c.path] = {"run": c.run_id, "settings": settings, "episode": c.episode}
        if error is None:  # clips of earlier picks (a seed finished since, and the median moved): linked nowhere
            wanted = {c.path for c in clips}
            for rel in [k for k in index if k not in wanted]:
                (out / rel).unlink(missing_ok=True)
                del index[rel]
    finally:  # interrupted too: the clips finished so far stay cached
        if index:
            atomic_write_text(root / INDEX, json.dumps(index, indent=1, sort_keys=True))
        else:  # nothing rendered (no renderer, no checkpoints): leave no empty clips/ behind
            (root / INDEX).unlink(missing_ok=True)
            for d in sorted((p for p in root.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
                if not any(d.iterdir()):
                    d.rmdir()
            if not any(root.iterdir()):
                root.rmdir()
    return error


def _caption(c: Clip) -> str:
    value = f"{c.value:.1f}" if c.measure == "final return" else f"{c.value:.2f}"
    return f"{c.series.label}, {c.pick}: seed {c.seed}, {c.measure} {value}; episode {c.episode + 1}"


def _arm(s: Series) -> str:
    return f"{s.label} on {s.panel}" + ("" if s.x is None else f" (x = {s.x:g})")


def _cell(c: Clip) -> str:
    if c.skipped:
        return f"not rendered ({NO_CHECKPOINT})" if c.skipped == NO_CHECKPOINT else "not rendered (below)"
    return f"![{_caption(c)}]({c.path})<br>*{_caption(c)}*"


def clips_markdown(clips: list[Clip], steps: int = CLIP_STEPS, error: str | None = None) -> str:
    """The clips subsection of an experiment's section: a table of one row per arm (best, median), each clip
    captioned with the method, the pick, its seed and its measure; a line for each clip not rendered and why.
    ``error``: the renderer failed, and the subsection says so instead."""
    if not clips:
        return ""
    lines = ["### Clips", ""]
    if error is not None:
        return "\n".join(lines + [f"**The clips could not be rendered**: {error}"])
    measures = " or ".join(sorted({c.measure for c in clips}))
    lines += [f"Each arm's best and median seed by {measures} (as in the tables above; ties go to the higher "
              "final return, then to the lower seed; the median of an even number of seeds is the worse of the "
              "middle two). A clip shows the final policy, deterministic: "
              f"the first {steps} steps of the seed's median evaluation episode by return (the worse of the "
              "middle two for an even count; the episodes of `hatrl evaluate` from seed 0, the ones before it "
              f"unrendered), in real time at {CLIP_FPS} frames per second. Rendered by `hatrl report --clips`.", "",
              "| arm | best | median |", "|---|---|---|"]
    by_arm: dict[int, list[Clip]] = {}
    for c in clips:
        by_arm.setdefault(id(c.series), []).append(c)
    for cs in by_arm.values():
        cells = {c.pick: _cell(c) for c in cs}
        if "best, median" in cells:
            cells = {"best": cells["best, median"], "median": "the same seed (one finished)"}
        lines.append(f"| {_arm(cs[0].series)} | {cells.get('best', '–')} | {cells.get('median', '–')} |")
    skipped = [c for c in clips if c.skipped]
    if skipped:
        lines += ["", "Not rendered:", ""]
        for c in skipped:
            why = (f"its run directory `{c.run_id}` has no checkpoint (results exported without them: render the "
                   "clips where the runs were trained)" if c.skipped == NO_CHECKPOINT else c.skipped)
            lines.append(f"- {_arm(c.series)}, {c.pick} (seed {c.seed}): {why}")
    return "\n".join(lines)
