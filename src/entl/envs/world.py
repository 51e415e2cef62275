"""MiniWorld scene built from a :class:`~entl.envs.house.HouseSpec`, with the paper's actions.

This is the only module that touches MiniWorld (through ``render.import_miniworld``). It turns a
spec into rooms, doorways and objects, moves the agent with the paper's action set and motion
noise, and renders first-person and top-down views. Everything task-specific (goals, success,
rewards) lives in ``entl.envs.tasks``.

Coordinates: MiniWorld is (x, z) on the floor with y up and heading ``dir`` such that
forward = (cos dir, -sin dir). ENTL's world frame is X = x, Y = -z, θ = dir in degrees, so
forward = (cos θ, sin θ) and positive turns are counter-clockwise seen from above.
"""

from __future__ import annotations

import contextlib
import io
import math
import weakref

import numpy as np

from entl.envs.house import CATEGORIES, WALL_HEIGHT, HouseSpec, generate_house
from entl.envs.occupancy import Occupancy, rectangle_distances, segments_cross
from entl.envs.render import gl_error, import_miniworld
from entl.envs.visibility import GOAL_RADIUS, visible_categories, visible_instances

miniworld = import_miniworld()
from miniworld.entity import Box, MeshEnt  # noqa: E402
from miniworld.math import intersect_circle_segs  # noqa: E402
from miniworld.miniworld import MiniWorldEnv  # noqa: E402
from miniworld.params import DEFAULT_PARAMS  # noqa: E402

ACTIONS = ("MoveAhead", "MoveBack", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop")
MOVE_AHEAD, MOVE_BACK, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN, STOP = range(7)
STEP = 0.25        # metres per move
TURN = 30.0        # degrees per rotation
TILT = 30.0        # degrees per camera tilt, clamped to ±MAX_TILT
MAX_TILT = 30.0
AGENT_RADIUS = 0.2
CAM_HEIGHT = 0.75  # a low camera keeps floor objects in view within the 1.5 m goal radius
FOV = 60.0         # vertical = horizontal field of view at square resolutions
NOISE_PROFILES = ("none", "stochastic")
# DESIGN §1's fixed "stochastic" profile; deliberately not a setting, so no result tunes it.
STOCHASTIC = {"step_std": 0.025, "drift_std": 0.01, "turn_std": 2.0}
# MiniWorld compiles a scene's walls and static objects into GL display list 1, and the hidden
# windows of a process share their lists: the world that compiled it last owns what every world
# draws. Each world recompiles it before rendering when another has taken it over.
_STATIC_OWNER = {"world": lambda: None}


class _StaticBox(Box):
    """A box compiled into the static display list (objects never move here)."""

    @property
    def is_static(self):
        return True


def _entity(kind: str, name: str, height: float, color: str):
    if kind == "box":
        ent = _StaticBox(color=color, size=height)
        ent.footprint = (np.zeros(2), ent.size[[0, 2]] / 2.0)
        return ent
    mesh = f"{kind}_{color}" if kind in ("ball", "key") else {"chair": "office_chair"}.get(name, name)
    ent = MeshEnt(mesh_name=mesh, height=height, static=True)
    lo, hi = ent.mesh.min_coords[[0, 2]] * ent.scale, ent.mesh.max_coords[[0, 2]] * ent.scale
    ent.footprint = ((lo + hi) / 2.0, (hi - lo) / 2.0)  # (centre, half extents) in the object's frame
    return ent


def footprint_box(ent) -> np.ndarray:
    """``ent``'s footprint as ``Occupancy.build``'s rectangle: x, z, dir, centre, half extents."""
    centre, half = ent.footprint
    return np.array([ent.pos[0], ent.pos[2], ent.dir, *centre, *half], float)


def footprint_distance(xz: np.ndarray, ent) -> float:
    """Distance (m) from the point ``xz`` to ``ent``'s footprint rectangle (0 inside it)."""
    return float(rectangle_distances(np.asarray(xz, float).reshape(1, 2), footprint_box(ent))[0])


class HouseWorld(MiniWorldEnv):
    """A MiniWorld env that renders one house spec at a time (use via ``entl.envs.tasks``)."""

    def __init__(self, resolution: int = 64, top_view: int = 256):
        params = DEFAULT_PARAMS.no_random()
        params.set("cam_height", CAM_HEIGHT)
        params.set("cam_fov_y", FOV)
        self._spec: HouseSpec = generate_house("train", 0)
        self._start = (0.0, 0.0, 0.0)
        self.occupancy: Occupancy | None = None
        self._keep_clear = 0.0  # the expert's clearance from walls (Occupancy.keep_clear)
        try:
            # MiniWorld asks for more multisampling than Mesa's software renderer has and prints
            # "Falling back to num_samples=4" for each of its two frame buffers: noise in every log
            with contextlib.redirect_stdout(io.StringIO()):
                super().__init__(max_episode_steps=2**31 - 1, obs_width=resolution, obs_height=resolution,
                                 window_width=top_view, window_height=top_view, params=params)
        except Exception as exc:
            if "NoSuchDisplay" in type(exc).__name__ or "EGL" in str(exc) or "GL" in type(exc).__name__:
                raise gl_error(exc) from exc
            raise
        self.load(self._spec)

    def close(self) -> None:
        """Also close the hidden window MiniWorld renders in (its own ``close`` leaves it, and its GL
        context, open until the process ends)."""
        super().close()
        if getattr(self, "shadow_window", None) is not None:
            self.shadow_window.close()
            self.shadow_window = None

    # -- scene -------------------------------------------------------------------------------
    @property
    def keep_clear(self) -> float:
        """Metres the expert keeps clear of walls and objects, on this and every later house."""
        return self._keep_clear

    @keep_clear.setter
    def keep_clear(self, metres: float) -> None:
        if metres < 0:
            raise ValueError(f"keep_clear is a distance in metres (≥ 0), got {metres}")
        self._keep_clear = float(metres)
        if self.occupancy is not None:
            self.occupancy.set_keep_clear(self._keep_clear)

    def load(self, spec: HouseSpec) -> None:
        """Build ``spec`` (no-op if it is already loaded) and its occupancy grid."""
        if self.occupancy is not None and spec == self._spec:  # the same house, textures and light
            return
        self._spec = spec
        for key, value in spec.light.items():
            self.params.set(key, list(map(float, value)))
        MiniWorldEnv.reset(self, seed=0)
        walls = self.wall_segs[:, :, [0, 2]].astype(float)
        rooms = [(r.min_x, r.max_x, r.min_z, r.max_z) for r in self.rooms]
        boxes = np.array([footprint_box(o) for o in self.objects]).reshape(-1, 7)
        # the margin covers the nearest-cell rounding (half a cell diagonal), so a move the grid
        # calls free is never blocked by the exact collision test (``intersect``)
        self.occupancy = Occupancy.build(walls, rooms, np.zeros((0, 3)), AGENT_RADIUS, margin=0.08,
                                         keep_clear=self._keep_clear, boxes=boxes)
        cats = np.array([o.category for o in self.objects], int)
        self.object_xz = boxes[:, :2]
        self.object_category = cats
        self.object_height = np.array([CATEGORIES[c][2] for c in cats], float)

    @property
    def spec(self) -> HouseSpec:
        return self._spec

    def _gen_world(self):
        spec = self._spec
        rooms = [self.add_rect_room(min_x=r.min_x, max_x=r.max_x, min_z=r.min_z, max_z=r.max_z,
                                    wall_tex=r.wall_tex, floor_tex=r.floor_tex, ceil_tex=r.ceil_tex,
                                    wall_height=WALL_HEIGHT) for r in spec.rooms]
        for d in spec.doors:
            if d.axis == "z":
                self.connect_rooms(rooms[d.a], rooms[d.b], min_z=d.lo, max_z=d.hi)
            else:
                self.connect_rooms(rooms[d.a], rooms[d.b], min_x=d.lo, max_x=d.hi)
        self.objects = []
        for o in spec.objects:
            name, kind, height = CATEGORIES[o.category]
            ent = self.place_entity(_entity(kind, name, height, o.color), pos=np.array([o.x, 0.0, o.z]), dir=o.yaw)
            ent.category = o.category
            self.objects.append(ent)
        self.agent.radius = AGENT_RADIUS
        r0 = spec.rooms[0]
        self.place_agent(pos=np.array([(r0.min_x + r0.max_x) / 2, 0.0, (r0.min_z + r0.max_z) / 2]), dir=0.0)

    def intersect(self, ent, pos, radius):
        """MiniWorld's collision test, with an object's footprint rectangle in place of the circle
        round it: a key's circle (0.43 m) reaches 0.36 m past the side that the camera sees, so
        the agent saw open floor that it could not enter. The occupancy grid uses the same
        rectangles, so the planner and the physics agree."""
        xz = np.array([pos[0], pos[2]], float)
        if intersect_circle_segs(np.array([xz[0], 0.0, xz[1]]), radius, self.wall_segs):
            return True
        for other in self.entities:
            if other is ent:
                continue
            if hasattr(other, "footprint"):
                hit = footprint_distance(xz, other) < radius
            else:
                hit = np.hypot(xz[0] - other.pos[0], xz[1] - other.pos[2]) < radius + other.radius
            if hit:
                return other
        return None

    # -- agent -------------------------------------------------------------------------------
    def set_agent(self, x: float, z: float, dir_rad: float, pitch: float = 0.0) -> None:
        self.agent.pos = np.array([x, 0.0, z])
        self.agent.dir = float(dir_rad)
        self.agent.cam_pitch = float(pitch)

    def apply(self, action: int, noise: str, rng: np.random.Generator) -> bool:
        """Carry out one action; returns False when a move was blocked (the agent stays put)."""
        stochastic = noise == "stochastic"
        if action in (MOVE_AHEAD, MOVE_BACK):
            step = rng.normal(STEP, STOCHASTIC["step_std"]) if stochastic else STEP
            drift = rng.normal(0.0, STOCHASTIC["drift_std"]) if stochastic else 0.0
            return bool(self.move_agent(step if action == MOVE_AHEAD else -step, drift))
        if action in (ROTATE_LEFT, ROTATE_RIGHT):
            turn = rng.normal(TURN, STOCHASTIC["turn_std"]) if stochastic else TURN
            self.turn_agent(turn if action == ROTATE_LEFT else -turn)
            return True
        if action in (LOOK_UP, LOOK_DOWN):
            pitch = self.agent.cam_pitch + (TILT if action == LOOK_UP else -TILT)
            self.agent.cam_pitch = float(np.clip(pitch, -MAX_TILT, MAX_TILT))
            return True
        return True  # Stop

    def pose(self) -> np.ndarray:
        """(X, Y, θ deg in [0, 360), pitch deg) in ENTL's world frame."""
        p = self.agent.pos
        return np.array([p[0], -p[2], math.degrees(self.agent.dir) % 360.0, self.agent.cam_pitch], np.float32)

    def agent_xz(self) -> np.ndarray:
        return np.array([self.agent.pos[0], self.agent.pos[2]])

    def fits(self, xz: np.ndarray) -> bool:
        """Whether the agent can stand at ``xz`` by the exact collision test that moves it."""
        return not self.intersect(self.agent, np.array([xz[0], 0.0, xz[1]]), self.agent.radius)

    def visible_instances(self) -> np.ndarray:
        """Bool per object instance (see ``entl.envs.visibility``)."""
        return visible_instances(self.agent_xz(), self.agent.dir, self.agent.cam_pitch, CAM_HEIGHT, FOV,
                                 self.object_xz, self.object_height, self.occupancy.walls)

    def visible(self) -> np.ndarray:
        """Bool per category: an instance is in view, unoccluded and within 1.5 m."""
        return visible_categories(self.visible_instances(), self.object_category, len(CATEGORIES))

    def view_region(self, instances: np.ndarray, max_dist: float = GOAL_RADIUS) -> np.ndarray:
        """Free cells (nz, nx) from whose centres one of ``instances`` can be seen at pitch 0 once
        the agent faces it (see :meth:`viewable`)."""
        occ = self.occupancy
        cells = np.argwhere(occ.free)
        out = np.zeros(occ.shape, bool)
        keep = cells[self.viewable(occ.cell_center(cells), instances, max_dist).any(1)]
        out[keep[:, 0], keep[:, 1]] = True
        return out

    def viewable(self, pts: np.ndarray, instances: np.ndarray, max_dist: float = GOAL_RADIUS) -> np.ndarray:
        """Bool (n points, n instances): from point ``pts[j]`` (x, z), facing instance ``instances[i]``
        at pitch 0 would see it: within ``max_dist``, far enough that its top is inside the vertical
        field of view, and with no wall in between."""
        instances = np.atleast_1d(instances)
        pts = np.asarray(pts, float).reshape(-1, 2)
        out = np.zeros((len(pts), len(instances)), bool)
        for k, i in enumerate(instances):
            d = np.hypot(pts[:, 0] - self.object_xz[i, 0], pts[:, 1] - self.object_xz[i, 1])
            # top of the object at the bottom edge of the view (with 5 degrees to spare)
            min_dist = (CAM_HEIGHT - self.object_height[i]) / np.tan(np.radians(FOV / 2 - 5))
            idx = np.flatnonzero((d <= max_dist) & (d >= max(min_dist, 0.0)))
            if len(idx):
                walls = self.occupancy.walls
                out[idx, k] = ~segments_cross(pts[idx], np.repeat(self.object_xz[i][None], len(idx), 0), walls)
        return out

    def _check_open(self) -> None:
        if getattr(self, "shadow_window", True) is None:  # close() dropped its GL context
            raise RuntimeError("this HouseWorld is closed (close() released its window); make a new one")

    def _render_static(self):
        self._check_open()
        super()._render_static()
        _STATIC_OWNER["world"] = weakref.ref(self)

    def _own_static(self) -> None:
        self._check_open()
        if _STATIC_OWNER["world"]() is not self:  # another world's scene is in the shared list
            self.shadow_window.switch_to()
            self._render_static()

    def render_obs(self, frame_buffer=None):
        self._own_static()
        return super().render_obs(frame_buffer)

    def render_top_view(self, *args, **kwargs):
        self._own_static()
        return super().render_top_view(*args, **kwargs)

    def render_rgb(self) -> np.ndarray:
        return self.render_obs()

    def render_map(self) -> np.ndarray:
        """Top-down view of the whole house (for reports)."""
        return self.render_top_view(self.vis_fb, render_agent=True)


def xz_to_world(xz: np.ndarray) -> np.ndarray:
    """MiniWorld (x, z) → ENTL world (X, Y)."""
    xz = np.asarray(xz, float)
    return np.stack([xz[..., 0], -xz[..., 1]], -1)


def world_to_xz(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, float)
    return np.stack([xy[..., 0], -xy[..., 1]], -1)
