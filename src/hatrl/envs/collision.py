"""The MuJoCo collision machinery of the planar terrain tasks: the model compiled with terrain slots, the slots
loaded with the terrain boxes around the robot (:class:`BoxPool`), and the drawn-only heightfield. The env base
class that uses them is :class:`hatrl.envs.planar.PlanarTerrainEnv`.

Why boxes, and only a few. A heightfield collides through a convex-vs-prism test per cell under each geom: on this
machine (mujoco 4.0.1) the walker's and cheetah's physics cost 1.7-2.1x the stock plane's at 0.05 m cells, and 1.46x
with a contact-free field merely lying under the plane. A hundred boxes (one per wall or terrace) cost the broad
phase as much again. So the model holds ``n_slots`` geoms, each in its own static body, and before every step
:meth:`BoxPool.sync` loads into them the terrain boxes that overlap a window around the torso (wider than anything
the robot can reach within one step). Moving a static body and resizing its box needs ``body_pos``/``body_quat``,
``geom_size``, ``geom_aabb``, ``geom_rbound`` and the body's bounding-volume node, all set in place: no
recompilation, ever. The heightfield is drawn only (contype 0, in a body of its own): it shows the whole terrain.

Why planes where possible. MuJoCo's capsule-box test is dear: one walker step on a 7 m box costs ~1.5 µs more
collision time per physics evaluation than on the stock plane when the box's centre is a metre or more from the
robot (~0.4 µs when centred under it), and Walker2d's RK4 evaluates 16 times per env step. A box whose top-face
plane lies nowhere above the window's surface (a single box, the lower platforms of a terrace, the planes of a
valley) collides exactly as that infinite plane, which costs what the stock floor costs; the slot's geom type is
switched between box and plane in place (:meth:`BoxPool._modes` has the argument). Slots the window does not need
are parked with collisions off. Slot modes and contents are a pure function of the terrain and the torso's x (box
k always goes to slot k mod n_slots), so a restored snapshot collides exactly like the original.
"""
from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence

import mujoco
import numpy as np

from hatrl.envs.terrain import Terrain

TERRAIN_GROUP = 3
"""Geom group of the collision terrain (boxes, ground plane): hidden when rendering, selectable by rays."""
CONTACT_ATTRIBUTES = ("friction", "condim", "solref", "solimp", "margin", "gap", "contype", "conaffinity",
                      "priority", "solmix")
"""The geom attributes that decide how a terrain box collides, copied from the stock model's floor."""
_PARK = (0.0, -20.0, 0.1, 0.1, 0.0)  # an unused slot's box, below every terrain (|height| <= limit < 10)
_PLANE_AABB = (0.0, 0.0, -5e9, 1e10, 1e10, 5e9)  # what MuJoCo compiles for a plane: unbounded



def compile_planar_model(
    xml_file: str,
    *,
    n_slots: int,
    ground_plane: bool,
    x_range: tuple[float, float],
    limit: float,
    resolution: float = 0.05,
    offscreen: tuple[int, int] = (480, 480),
    total_mass: float | None = None,
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Compile ``xml_file`` (a stock model whose plane ``floor`` and hfield geom ``terrain_visual`` we own) with
    ``n_slots`` terrain boxes, the visual heightfield spanning ``x_range`` at ``resolution`` m over heights
    [-limit, limit], and the floor plane kept (hidden) only if ``ground_plane``. ``total_mass`` rescales the
    bodies as the deprecated compiler attribute ``settotalmass`` did."""
    spec = mujoco.MjSpec.from_file(xml_file)
    floor = spec.geom("floor")
    # the floor's contact parameters, as far as this MuJoCo has them: 4.1 dropped ``solmix`` (the weight that
    # mixes two geoms' solref/solimp), which every geom here leaves at its default, so nothing is lost with it
    contact = {k: getattr(floor, k) for k in CONTACT_ATTRIBUTES if hasattr(floor, k)}
    for i in range(n_slots):
        body = spec.worldbody.add_body(name=f"terrain_box{i}", pos=[0.0, 0.0, _PARK[1]])
        body.add_geom(name=f"terrain_box{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.5, 0.1], density=0.0,
                      group=TERRAIN_GROUP, rgba=[0.6, 0.5, 0.4, 1.0], **contact)
    if ground_plane:
        floor.group = TERRAIN_GROUP
        floor.size = [0.0, 0.0, 1.0]  # infinite for rays too (it always is for collisions)
    else:
        spec.delete(floor)
    lo, hi = x_range
    ncol = int(round((hi - lo) / resolution)) + 1
    half = (ncol - 1) * resolution / 2.0
    hfield = spec.hfield("terrain")
    hfield.ncol, hfield.nrow = ncol, 2
    hfield.size = [half, 0.5, 2.0 * limit, 1.0]
    hfield.userdata = [0.0] * (2 * ncol)
    # the drawn field goes into a static body of its own (after the robot's, keeping their ids): with contype 0
    # there the broad phase skips it whole, where as a geom of the world body it is pair-tested every step
    visual = spec.geom("terrain_visual")
    rgba = list(visual.rgba)
    spec.delete(visual)
    spec.worldbody.add_body(name="terrain_visual").add_geom(
        name="terrain_visual", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain", contype=0, conaffinity=0,
        density=0.0, rgba=rgba, pos=[lo + half, 0.0, -limit])
    # the stock models' statistics: rendering scales its clip planes and camera by the extent, which a long
    # terrain would otherwise blow up (the robot then vanishes behind the near plane)
    spec.stat.extent, spec.stat.center = 8.0, [0.0, 0.0, 0.0]
    model = spec.compile()
    data = mujoco.MjData(model)
    if total_mass is not None:
        mujoco.mj_setTotalmass(model, total_mass)
        mujoco.mj_setConst(model, data)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, offscreen[0])
    model.vis.global_.offheight = max(model.vis.global_.offheight, offscreen[1])
    return model, data


class BoxPool:
    """The model's terrain slots, loaded with the terrain boxes around a point (see the module docstring).

    Each slot is one geom in its own static body, in one of three modes: ``box`` (a terrain box), ``plane`` (the
    infinite plane through a terrain box's top face, where that is exact, see :meth:`_modes`) or ``off`` (parked
    below the terrain with collisions disabled). The modes are a pure function of the terrain and the window's
    box range, so a restored snapshot collides exactly like the original.
    """

    def __init__(self, model: mujoco.MjModel, window: tuple[float, float], planes: bool = True) -> None:
        self.model = model
        self.behind, self.ahead = window
        self.planes = planes
        """Whether a box may collide as its top face's plane: only where the boxes tile the whole surface (not
        over a ground plane, whose stretches between boxes the exactness test cannot see)."""
        n = sum(1 for i in range(model.nbody) if model.body(i).name.startswith("terrain_box"))
        self.bodies = np.array([model.body(f"terrain_box{i}").id for i in range(n)])
        self.geoms = np.array([model.geom(f"terrain_box{i}").id for i in range(n)])
        self.nodes = model.body_bvhadr[self.bodies]
        self._contact = (int(model.geom_contype[self.geoms[0]]), int(model.geom_conaffinity[self.geoms[0]])) \
            if n else (0, 0)
        self.boxes = np.zeros((0, 5))
        self._xmax_list: list[float] = []
        self._xmin_list: list[float] = []
        self._key: tuple[int, int] = (-1, -1)
        self._slot_box = np.full(n, -2)  # the box each slot holds (as a box or a plane), -1 when off
        self._slot_mode = ["?"] * n
        self._cache: dict[tuple[int, int], tuple[str, ...]] = {}

    @property
    def n_slots(self) -> int:
        return int(self.bodies.size)

    def load(self, terrain: Terrain) -> None:
        """Take a new terrain; raise if some window would need more boxes than there are slots."""
        self.boxes = terrain.boxes
        xmin, xmax = terrain.box_extents()
        self._xmax_run = np.maximum.accumulate(xmax) if xmax.size else xmax
        self._xmax_list = self._xmax_run.tolist()  # bisect on a list beats np.searchsorted per call
        suffix_min = np.minimum.accumulate(xmin[::-1])[::-1] if xmin.size else xmin
        self._xmin_list = suffix_min.tolist()
        k = self.n_slots
        if xmin.size > k and np.any(suffix_min[k:] < self._xmax_run[:-k] + self.behind + self.ahead):
            raise RuntimeError(f"{k} terrain slots cannot cover a {self.behind + self.ahead} m window of "
                               "this terrain: its boxes are denser than the slot count assumes")
        # top faces: centre, slope and both end points, for the plane test
        cx, cz, hl, ht, pitch = self.boxes.T
        c, sn = np.cos(pitch), np.sin(pitch)
        tx, tz = cx - ht * sn, cz + ht * c
        self._line = np.stack([tx, tz, np.tan(pitch)], axis=1).tolist()
        self._ends = np.stack([tx - hl * c, tz - hl * sn, tx + hl * c, tz + hl * sn], axis=1).tolist()
        self._key, self._slot_box[:], self._slot_mode[:] = (-1, -1), -2, ["?"] * k
        self._cache = {}

    def sync(self, x: float) -> None:
        """Load the boxes overlapping [x - behind, x + ahead] (cheap when they are already loaded)."""
        first = bisect_right(self._xmax_list, x - self.behind)
        last = bisect_right(self._xmin_list, x + self.ahead, lo=first)
        key = (first, last)
        if key == self._key:
            return
        self._key = key
        modes = self._cache.get(key)
        if modes is None:
            modes = self._cache[key] = self._modes(first, last)
        k = self.n_slots
        for box in range(first, first + k):
            slot = box % k
            if box < last and modes[box - first] != "off":
                mode = modes[box - first]
                if self._slot_box[slot] != box or self._slot_mode[slot] != mode:
                    self._place(slot, self.boxes[box], mode)
                    self._slot_box[slot], self._slot_mode[slot] = box, mode
            elif self._slot_mode[slot] != "off":
                self._place(slot, _PARK, "off")
                self._slot_box[slot], self._slot_mode[slot] = -1, "off"

    def window_modes(self) -> dict[int, str]:
        """The boxes of the window last synced, each with its mode: ``"box"``, ``"plane"`` (both loaded in a slot)
        or ``"off"`` (coplanar with an earlier plane of the window, which collides for it: not loaded)."""
        first, last = self._key
        return dict(zip(range(first, last), self._cache.get(self._key, ()), strict=True)) if first >= 0 else {}

    def _modes(self, first: int, last: int) -> tuple[str, ...]:
        """For each box in [first, last): ``"plane"`` (it may collide as the plane through its top face),
        ``"off"`` (that plane is an earlier box's: it adds nothing) or ``"box"``.

        A plane is exact where it never rises above the surface of the window: then the half-space below it lies
        inside the terrain's solid, and the union of these half-spaces and the remaining boxes is the solid
        again. Boxes [first, last) cover the window and tile the surface (``planes``), so it suffices that the
        plane lies below every end point of their top faces (the surface is linear in between; at a vertical
        face both its ends are end points). So: a single box, the lower platforms of a terrace, the planes of
        a valley; not a ridge, a ledge, a wall.

        Coplanar boxes (flat ground made of several pieces: the flat start and planes of slope 0) make one
        plane: MuJoCo makes a contact per geom pair, so two coincident planes would give every foot two
        contacts at one point, a contact twice as stiff as the stock floor's (measured: WalkerTerrain with
        ``slope_range_deg=(0, 0)`` left Walker2d-v5's trajectory wherever the flat start and the first plane
        were both in the window). The second one's half-space is the first's, so dropping it keeps the solid.
        Planes at slightly different slopes (a shallow valley) both stay: a foot near their joint touches both,
        as a foot on the seam of two boxes does, but also up to about (penetration / slope difference) from it,
        where boxes would give one contact (on the default WalkerTerrain ~1% of positions have two planes within
        3 mm of the surface, ~2% with ``slope_ramp`` 10; not shown to matter).
        """
        if not self.planes:
            return ("box",) * (last - first)
        ends = self._ends[first:last]
        out: list[str] = []
        kept: list[tuple[float, float]] = []  # (slope, height at x = 0) of the planes so far
        for tx, tz, slope in self._line[first:last]:
            if not all(tz + slope * (x0 - tx) <= z0 + 1e-9 and tz + slope * (x1 - tx) <= z1 + 1e-9
                       for x0, z0, x1, z1 in ends):
                out.append("box")
                continue
            line = (slope, tz - slope * tx)
            same = any(abs(line[0] - s) <= 1e-12 and abs(line[1] - c) <= 1e-9 for s, c in kept)
            out.append("off" if same else "plane")
            if not same:
                kept.append(line)
        return tuple(out)

    def _place(self, slot: int, box: Sequence[float], mode: str) -> None:
        m = self.model
        cx, cz, hl, ht, pitch = box
        b, g, node = self.bodies[slot], self.geoms[slot], self.nodes[slot]
        m.body_quat[b] = (np.cos(pitch / 2), 0.0, -np.sin(pitch / 2), 0.0)  # about -y: +x tilts up to +z
        if mode == "plane":  # through the top face; infinite (also for rays), like the stock floor
            m.body_pos[b] = (cx - ht * np.sin(pitch), 0.0, cz + ht * np.cos(pitch))
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_PLANE
            m.geom_size[g] = (0.0, 0.0, 1.0)
            m.geom_aabb[g] = _PLANE_AABB
            m.geom_rbound[g] = 0.0
            m.bvh_aabb[node] = _PLANE_AABB
        else:
            m.body_pos[b] = (cx, 0.0, cz)
            size = (hl, 0.5, ht)
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_BOX
            m.geom_size[g] = size
            m.geom_aabb[g, :3] = 0.0
            m.geom_aabb[g, 3:] = size
            m.geom_rbound[g] = np.linalg.norm(size)
            m.bvh_aabb[node, :3] = 0.0
            m.bvh_aabb[node, 3:] = size
        contype, conaffinity = self._contact if mode != "off" else (0, 0)  # an off slot costs no collision test
        m.geom_contype[g] = m.body_contype[b] = contype
        m.geom_conaffinity[g] = m.body_conaffinity[b] = conaffinity


class VisualHeightfield:
    """The drawn-only heightfield: the terrain polyline sampled on its columns, rewritten in place per reset."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self.id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain")
        geom = model.geom("terrain_visual").id
        nrow, ncol = int(model.hfield_nrow[self.id]), int(model.hfield_ncol[self.id])
        rx, _, self.elevation, _ = model.hfield_size[self.id]
        cx, _, self.z0 = model.geom_pos[geom]
        self.x = np.linspace(cx - rx, cx + rx, ncol)
        start = model.hfield_adr[self.id]
        self._data = model.hfield_data[start : start + nrow * ncol].reshape(nrow, ncol)

    def draw(self, terrain: Terrain) -> None:
        v = (terrain.height_at(self.x) - self.z0) / self.elevation
        self._data[:] = np.clip(v, 0.0, 1.0).astype(np.float32)[None, :]
