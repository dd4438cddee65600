"""Procedural 2-D terrain (x-z plane) for the walker and halfcheetah tasks: pure numpy, no MuJoCo.

A :class:`Terrain` is two things that describe the same solid:

- the surface polyline ``(px, pz)``: the terrain height at x is ``np.interp(x, px, pz)``; two vertices with the
  same x are a vertical face (a cliff, a wall side, a terrace step);
- the boxes that make it solid for MuJoCo: a flat stretch is an axis-aligned *column*, a sloped plane a *slab*
  (a box SLAB_THICKNESS thick, tilted to the slope). Their top faces are the polyline exactly, and the
  generators below arrange them so that nothing pokes above it and no hole opens below it that a body could
  reach from above. Boxes are only as deep as that needs: MuJoCo's capsule-box test costs more for big boxes.

``hatrl.envs.collision`` loads the boxes into the model (a few at a time, around the robot) and draws the polyline
as a visual heightfield; the observation reads :meth:`Terrain.height_at`. Generators draw everything from the
``np.random.Generator`` they are given (the env's ``np_random``), so a seeded reset reproduces the terrain.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

SLAB_THICKNESS = 0.5
"""Thickness of the tilted boxes under sloped planes (m)."""
LIP = 0.25
"""Length (m) of the flat ledge at the top of every cliff: a column whose vertical face is the cliff."""


def check_range(name: str, value: Sequence[float], *, low: float = -np.inf, allow_equal: bool = True) -> None:
    """Raise a ValueError that says how to fix ``value`` unless it is a pair ``lo <= hi`` (``lo < hi`` if
    ``allow_equal`` is false) with ``lo >= low``."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if lo > hi or (lo == hi and not allow_equal):
        raise ValueError(
            f"{name}={value!r} is {'inverted' if lo > hi else 'empty'}: pass (lo, hi) with lo "
            f"{'<=' if allow_equal else '<'} hi, e.g. {(min(lo, hi), max(lo, hi))!r}"
        )
    if lo < low:
        raise ValueError(f"{name}={value!r} must lie in [{low}, inf): raise its lower end to at least {low}")


@dataclass
class Terrain:
    """Surface polyline and solid boxes of one terrain (see the module docstring)."""

    px: NDArray[np.float64]
    """(m,) vertex x, non-decreasing; equal neighbours make a vertical face."""
    pz: NDArray[np.float64]
    """(m,) vertex heights (m)."""
    boxes: NDArray[np.float64]
    """(n, 5) per box: centre x, centre z, half length, half thickness, pitch (rad, > 0 rising with x); sorted
    by x."""
    obstacles: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    """(k,) increasing: the x at which each obstacle (a sloped plane, a wall, a terrace step) counts as passed,
    what the tasks report as ``obstacles_passed``."""

    def passed(self, x: float) -> int:
        """How many obstacles lie behind world x."""
        return int(np.searchsorted(self.obstacles, x, side="right"))

    def height_at(self, xs: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Surface height at world x (at a vertical face, the value on its +x side; clamped at the ends)."""
        return np.interp(xs, self.px, self.pz)

    def box_extents(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(xmin, xmax) of every box."""
        cx, _, hl, ht, pitch = self.boxes.T
        reach = hl * np.abs(np.cos(pitch)) + ht * np.abs(np.sin(pitch))
        return cx - reach, cx + reach

    def state(self) -> dict[str, NDArray[np.float64]]:
        return {"px": self.px.copy(), "pz": self.pz.copy(), "boxes": self.boxes.copy(),
                "obstacles": self.obstacles.copy()}

    @classmethod
    def from_state(cls, state: dict) -> Terrain:
        return cls(np.array(state["px"], dtype=np.float64), np.array(state["pz"], dtype=np.float64),
                   np.array(state["boxes"], dtype=np.float64).reshape(-1, 5),
                   np.array(state.get("obstacles", ()), dtype=np.float64))  # absent in older checkpoints


class _Builder:
    """Accumulates surface segments left to right, with the box under each."""

    def __init__(self, x0: float, z0: float) -> None:
        self.px, self.pz, self.boxes, self.obstacles = [x0], [z0], [], []

    @property
    def end(self) -> tuple[float, float]:
        return self.px[-1], self.pz[-1]

    def column(self, x1: float, z: float, depth: float) -> None:
        """Flat surface from the current end to x1 at height z (a vertical face first if z differs), on a box
        ``depth`` deep."""
        x0, _ = self.end
        if z != self.pz[-1]:
            self.px.append(x0)
            self.pz.append(z)
        self.px.append(x1)
        self.pz.append(z)
        self.boxes.append(((x0 + x1) / 2, z - depth / 2, (x1 - x0) / 2, depth / 2, 0.0))

    def slab(self, x1: float, z1: float) -> None:
        """Plane from the current end to (x1, z1), on a tilted box SLAB_THICKNESS thick."""
        x0, z0 = self.end
        pitch = np.arctan2(z1 - z0, x1 - x0)
        ht = SLAB_THICKNESS / 2
        self.px.append(x1)
        self.pz.append(z1)
        self.boxes.append(((x0 + x1) / 2 + ht * np.sin(pitch), (z0 + z1) / 2 - ht * np.cos(pitch),
                           np.hypot(x1 - x0, z1 - z0) / 2, ht, pitch))

    def build(self) -> Terrain:
        return Terrain(np.asarray(self.px), np.asarray(self.pz), np.asarray(self.boxes, dtype=np.float64),
                       np.asarray(self.obstacles, dtype=np.float64))


def sloped_planes(
    rng: np.random.Generator,
    *,
    x_start: float,
    x_end: float,
    flat_until: float,
    length_range: tuple[float, float],
    slope_range_deg: tuple[float, float],
    drop_range: tuple[float, float] = (0.0, 0.0),
    limit: float,
    slope_ramp: float = 0.0,
) -> Terrain:
    """Flat (z=0) up to ``flat_until``, then planes of length ~U(length_range), slope ~U(slope_range_deg)
    degrees; with ``slope_ramp`` > 0 a plane's drawn slope angle is scaled by min(1, d / slope_ramp), d the
    distance from ``flat_until`` to the plane's middle, so the slopes grow from flat to the full range over the
    first ``slope_ramp`` metres (the same random draws either way: the lengths and drops are those drawn, though
    the changed heights can change which planes are mirrored and which drops skipped at the height limit).
    With ``drop_range`` > 0 the ground drops by ~U(drop_range) m after each plane, from a LIP-long flat
    ledge (part of the plane's length) whose column gives the cliff an exactly vertical face. A plane that would
    leave [-limit, limit] is mirrored (slope negated); a drop that would is skipped. The ledge's column reaches
    a slab's thickness below the lowest possible foot of its cliff, so no gap opens under the cliff."""
    b = _Builder(x_start, 0.0)
    b.column(flat_until, 0.0, SLAB_THICKNESS)
    drops = drop_range[1] > 0
    while b.end[0] < x_end:
        x0, z0 = b.end
        length = rng.uniform(*length_range)
        angle = rng.uniform(*slope_range_deg)
        if slope_ramp > 0:
            angle *= min(1.0, (x0 + 0.5 * length - flat_until) / slope_ramp)
        slope = np.tan(np.deg2rad(angle))
        drop = rng.uniform(*drop_range) if drops else 0.0
        run = length - LIP if drops else length
        if abs(z0 + slope * run) > limit:
            slope = -slope
        z1 = z0 + slope * run
        b.slab(x0 + run, z1)
        b.obstacles.append(x0 + length)  # the plane and its ledge behind the robot
        if drops:
            b.column(x0 + length, z1, drop_range[1] + SLAB_THICKNESS)
            if abs(z1 - drop) <= limit:
                b.px.append(x0 + length)
                b.pz.append(z1 - drop)
    return b.build()


def walls(
    rng: np.random.Generator,
    *,
    x_start: float,
    x_end: float,
    spacing_range: tuple[float, float],
    height_range: tuple[float, float],
    thickness: float,
    height_ramp: float = 0.0,
) -> Terrain:
    """Flat ground at z=0 (a plane in the model, no boxes) with a wall every ~U(spacing_range) m, the first
    ~U(spacing_range) from x=0, each ``thickness`` thick and ~U(height_range) high (a box from 0.1 m below the
    ground up). With ``height_ramp`` > 0 a wall's drawn height is scaled by min(1, x / height_ramp), x its near
    face, so the walls grow from bumps to the full range over the first ``height_ramp`` metres (the same random
    draws either way: the spacing and the walls beyond the ramp are those drawn)."""
    px, pz, boxes, passed = [x_start], [0.0], [], []
    pos = rng.uniform(*spacing_range)
    while pos < x_end:
        h = rng.uniform(*height_range)
        if height_ramp > 0:
            h *= min(1.0, pos / height_ramp)
        px += [pos, pos, pos + thickness, pos + thickness]
        pz += [0.0, h, h, 0.0]
        passed.append(pos + thickness)  # the wall's far face
        boxes.append((pos + thickness / 2, (h - 0.1) / 2, thickness / 2, (h + 0.1) / 2, 0.0))
        pos += rng.uniform(*spacing_range)
    px.append(max(x_end, px[-1]))
    pz.append(0.0)
    return Terrain(np.asarray(px), np.asarray(pz), np.asarray(boxes, dtype=np.float64).reshape(-1, 5),
                   np.asarray(passed, dtype=np.float64))


def terraces(
    rng: np.random.Generator,
    *,
    x_start: float,
    x_end: float,
    flat_until: float,
    length_range: tuple[float, float],
    step_range: tuple[float, float],
    limit: float,
) -> Terrain:
    """Horizontal platforms: z=0 up to ``flat_until`` plus one platform length, then platforms of length
    ~U(length_range) whose level differs from the previous one by ~U(step_range) m, up or down with equal
    probability (the other way if the level would leave [-limit, limit]). Each is a column reaching 0.5 m below
    the deepest step, so every step's face is solid down past the lower platform's own column."""
    depth = step_range[1] + 0.5
    b = _Builder(x_start, 0.0)
    b.column(flat_until + rng.uniform(*length_range), 0.0, depth)
    while b.end[0] < x_end:
        step = rng.uniform(*step_range) * (1.0 if rng.uniform() < 0.5 else -1.0)
        if abs(b.end[1] + step) > limit:
            step = -step
        b.obstacles.append(b.end[0])  # the step onto the next platform
        b.column(b.end[0] + rng.uniform(*length_range), b.end[1] + step, depth)
    return b.build()
