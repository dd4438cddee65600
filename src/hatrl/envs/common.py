"""What every hatrl task shares: the assets folder, the observation bounds and the action check."""

from __future__ import annotations

from os import path

import numpy as np
from gymnasium.spaces import Box
from numpy.typing import NDArray

ASSETS = path.join(path.dirname(__file__), "assets")
OBS_LIMIT = 1000.0
"""Every observation entry is clipped to [-OBS_LIMIT, OBS_LIMIT], the bounds of the observation Boxes: far
beyond any physical value here (m, rad, m/s, rad/s), so it changes nothing but keeps a diverged simulation's
observation inside its (finite) space."""

def obs_box(n: int) -> Box:
    """The float64 ``Box(-OBS_LIMIT, OBS_LIMIT, (n,))`` of every hatrl observation part."""
    return Box(-OBS_LIMIT, OBS_LIMIT, shape=(n,), dtype=np.float64)


class ActionLimits:
    """What every hatrl task does with an action before simulating it: a NaN or infinite entry is a ValueError
    (MuJoCo would only warn, and the reward would turn NaN), a finite one outside the action Box is clipped to it
    (control cost included: MuJoCo clamps the control anyway, but a cost of a 1e9 action is -1e18).

    In-range actions (every one the engine sends: it clips them) are returned as they are, checked on a Python
    list against the tightest bounds (min, max, sum: ~1 us, against ~6 us for ``np.clip`` on every step)."""

    def __init__(self, space: Box) -> None:
        self.low, self.high = space.low, space.high
        self._lo, self._hi = float(space.low.max()), float(space.high.min())

    def __call__(self, action: NDArray) -> NDArray:
        a = np.asarray(action)
        if a.shape != self.low.shape or not a.size:  # MujocoEnv.do_simulation says what is wrong
            return a
        values = a.tolist()
        total = sum(values)  # NaN if any entry is (min and max may step over a NaN)
        if self._lo <= min(values) and max(values) <= self._hi and total == total:
            return a
        if not np.isfinite(a).all():
            raise ValueError(f"the action must be finite, got {a.tolist()!r} (a diverged policy or a NaN input)")
        return np.clip(a, self.low, self.high)
