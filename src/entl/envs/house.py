"""Procedural houses: a pure, seeded description of rooms, doorways, objects and lighting.

``generate_house(split, index)`` returns a :class:`HouseSpec` that depends only on its arguments.
It holds no simulator state, so the same spec drives rendering (``entl.envs.world``), the
occupancy grid and the expert. Families (DESIGN §1):

* ``train``: 2–8 rectangular rooms on a grid, doorways between neighbours, textures from the
  train pool, objects of several categories (2–8 per house, 5.6 on average; every one of the 8
  across the family), some with several instances.
* ``val``: the same generator on a disjoint seed range (unseen houses).
* ``dev``: ``val``'s generator on another disjoint seed range, for choosing settings (a
  temperature, a loss weight) without touching the houses of the reported ``val`` sets.
* ``shift``: evaluation only — textures that ``train`` never uses, rooms of other sizes and
  aspect ratios joined by corridors (gaps between grid cells), and other lighting.

Three more evaluation families take ``shift``'s changes one at a time, to tell which of them an
agent loses to (``SHIFT_FACTORS``): ``shift-textures`` and ``shift-light`` are the ``val`` houses
with ``shift``'s textures or lighting, ``shift-layout`` is the ``shift`` houses with ``train``'s
textures and lighting. Each keeps its base family's rooms, doorways, objects and episodes, so
an agent's results on a factor family and on its base are paired, episode by episode.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace

import numpy as np

from entl.errors import check_choice

SPLITS = ("train", "val", "shift", "dev")
# evaluation families: one of shift's changes on the houses (and episodes) of a base family
SHIFT_FACTORS = {"shift-textures": ("val", "textures"), "shift-light": ("val", "light"),
                 "shift-layout": ("shift", "layout")}
EVAL_SPLITS = SPLITS + tuple(SHIFT_FACTORS)


def base_split(split: str) -> str:
    """The family whose houses and episodes ``split`` shares (itself, but for the shift factors)."""
    return SHIFT_FACTORS[split][0] if split in SHIFT_FACTORS else split

# Object categories: (name, kind, height m). Kinds map onto MiniWorld entities in world.py.
CATEGORIES = (
    ("box", "box", 0.5),
    ("ball", "ball", 0.5),
    ("key", "key", 0.35),
    ("duckie", "mesh", 0.5),
    ("cone", "mesh", 0.55),
    ("barrel", "mesh", 0.7),
    ("medkit", "mesh", 0.4),
    ("chair", "mesh", 0.9),
)
CATEGORY_NAMES = tuple(c[0] for c in CATEGORIES)
COLORS = ("red", "green", "blue", "purple", "yellow", "grey")

TEXTURES = {
    "train": {
        "wall": ("brick_wall", "drywall", "stucco", "wood_planks", "concrete", "concrete_tiles"),
        "floor": ("floor_tiles_bw", "wood", "asphalt", "concrete_tiles"),
        "ceil": ("ceiling_tiles", "ceiling_tile_noborder", "white"),
    },
    "shift": {
        "wall": ("marble", "cinder_blocks", "metal_grill", "rock", "cardboard"),
        "floor": ("grass", "metal_grill", "rock"),
        "ceil": ("airduct_grate", "cardboard"),
    },
}
TEXTURES["val"] = TEXTURES["dev"] = TEXTURES["train"]

DOOR_WIDTH = 1.0
WALL_HEIGHT = 2.4


@dataclass(frozen=True)
class Room:
    """An axis-aligned room in MiniWorld coordinates (x, z) with its textures."""

    min_x: float
    max_x: float
    min_z: float
    max_z: float
    wall_tex: str
    floor_tex: str
    ceil_tex: str


@dataclass(frozen=True)
class Door:
    """A doorway between rooms ``a`` and ``b``, spanning ``lo..hi`` along the shared wall."""

    a: int
    b: int
    axis: str  # "x": the wall runs along x (rooms stacked in z); "z": along z
    lo: float
    hi: float


@dataclass(frozen=True)
class Obj:
    """One object instance: category index, position (x, z), yaw (rad), colour."""

    category: int
    x: float
    z: float
    yaw: float
    color: str


@dataclass
class HouseSpec:
    split: str
    index: int
    seed: int
    rooms: list[Room]
    doors: list[Door]
    objects: list[Obj]
    light: dict = field(default_factory=dict)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(min_x, max_x, min_z, max_z) over every room."""
        return (min(r.min_x for r in self.rooms), max(r.max_x for r in self.rooms),
                min(r.min_z for r in self.rooms), max(r.max_z for r in self.rooms))


def split_seed(split: str, index: int) -> int:
    """A 63-bit seed for house ``index`` of ``split``; the splits' seed streams never meet."""
    check_choice("split", split, EVAL_SPLITS)
    if index < 0:
        raise ValueError(f"house index must be >= 0, got {index}")
    digest = hashlib.sha256(f"entl-house/{split}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def _grid_cells(rng: np.random.Generator, k: int, cols: int, rows: int) -> list[tuple[int, int]]:
    """Grow a connected set of ``k`` grid cells from a random start."""
    cells = [(int(rng.integers(cols)), int(rng.integers(rows)))]
    while len(cells) < k:
        frontier = sorted({(c + dc, r + dr) for c, r in cells
                           for dc, dr in ((1, 0), (-1, 0), (0, 1), (0, -1))
                           if 0 <= c + dc < cols and 0 <= r + dr < rows} - set(cells))
        cells.append(frontier[int(rng.integers(len(frontier)))])
    return cells


def generate_house(split: str, index: int) -> HouseSpec:
    """The house ``index`` of family ``split``: deterministic, no simulator needed."""
    if split in SHIFT_FACTORS:
        return _with_shift_factor(split, index)
    seed = split_seed(split, index)
    rng = np.random.default_rng(seed)
    shift = split == "shift"
    k = int(rng.integers(2, 9))  # 2..8 rooms
    cols = int(rng.integers(max(1, int(np.ceil(k / 3))), 5))
    rows = int(np.ceil(k / cols)) + int(rng.integers(0, 2))
    rows = min(max(rows, int(np.ceil(k / cols))), 4)
    if shift:  # other sizes and aspect ratios, corridors between rooms
        widths = rng.uniform(2.2, 7.0, cols)
        depths = rng.uniform(2.2, 7.0, rows)
        gap = float(rng.uniform(0.8, 1.6))
    else:
        widths = rng.uniform(3.0, 5.0, cols)
        depths = rng.uniform(3.0, 5.0, rows)
        gap = 0.0
    xs = np.concatenate([[0.0], np.cumsum(widths + gap)])
    zs = np.concatenate([[0.0], np.cumsum(depths + gap)])
    cells = _grid_cells(rng, k, cols, rows)
    tex = TEXTURES[split]
    rooms = [Room(float(xs[c]), float(xs[c] + widths[c]), float(zs[r]), float(zs[r] + depths[r]),
                  str(rng.choice(tex["wall"])), str(rng.choice(tex["floor"])), str(rng.choice(tex["ceil"])))
             for c, r in cells]

    # Doorways: a random spanning tree over grid neighbours, plus some extra loops.
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)
             if abs(cells[i][0] - cells[j][0]) + abs(cells[i][1] - cells[j][1]) == 1]
    order = rng.permutation(len(pairs))
    parent = list(range(k))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    doors = []
    for p in order:
        i, j = pairs[p]
        tree_edge = find(i) != find(j)
        if tree_edge or rng.random() < 0.25:
            parent[find(i)] = find(j)
            a, b = rooms[i], rooms[j]
            if cells[i][1] == cells[j][1]:  # side by side in x: shared wall runs along z
                lo, hi = max(a.min_z, b.min_z), min(a.max_z, b.max_z)
                axis = "z"
            else:
                lo, hi = max(a.min_x, b.min_x), min(a.max_x, b.max_x)
                axis = "x"
            start = float(rng.uniform(lo + 0.3, hi - 0.3 - DOOR_WIDTH))
            doors.append(Door(i, j, axis, start, start + DOOR_WIDTH))

    objects = _place_objects(rng, rooms, doors)
    light = _shift_light(rng) if shift else dict(TRAIN_LIGHT)
    return HouseSpec(split, index, seed, rooms, doors, objects, light)


TRAIN_LIGHT = {"light_color": [0.7, 0.7, 0.7], "light_ambient": [0.45, 0.45, 0.45], "sky_color": [0.25, 0.82, 1.0]}


def _shift_light(rng: np.random.Generator) -> dict:
    """Dimmer, tinted light and a dark sky."""
    return {"light_color": list(rng.uniform(0.5, 0.9, 3)), "light_ambient": list(rng.uniform(0.25, 0.4, 3)),
            "sky_color": list(rng.uniform(0.0, 0.3, 3))}


def _with_shift_factor(split: str, index: int) -> HouseSpec:
    """House ``index`` of the base family with one of ``shift``'s changes swapped in or out;
    the swapped-in textures or light come from a seed stream of the factor family's own."""
    base, factor = SHIFT_FACTORS[split]
    house = generate_house(base, index)
    rng = np.random.default_rng(split_seed(split, index))
    rooms, light = house.rooms, house.light
    if factor in ("textures", "layout"):  # shift's textures on val's houses, or train's on shift's
        tex = TEXTURES["shift" if factor == "textures" else "train"]
        rooms = [replace(r, wall_tex=str(rng.choice(tex["wall"])), floor_tex=str(rng.choice(tex["floor"])),
                         ceil_tex=str(rng.choice(tex["ceil"]))) for r in rooms]
    if factor == "light":
        light = _shift_light(rng)
    elif factor == "layout":
        light = dict(TRAIN_LIGHT)
    return HouseSpec(split, index, house.seed, rooms, house.doors, house.objects, light)


# Appearance randomization: a house's textures recoloured, its white light brighter or dimmer
# (entl.envs.textures.RECOLOURS recolourings; 0 keeps a texture as it is), and some surfaces
# given one of MiniWorld's textures that neither pool uses. shift's textures and its coloured
# light stay outside what it draws.
APPEARANCE_LIGHT = {"light_color": (0.5, 1.0), "light_ambient": (0.3, 0.6)}
APPEARANCE_EXTRA = {"wall": ("picket_fence", "door_doom", "slime"), "floor": ("water", "lava", "slime"),
                    "ceil": ("water", "slime")}
APPEARANCE_EXTRA_P = 0.25  # a surface's chance of an extra texture


def randomize_appearance(house: HouseSpec) -> HouseSpec:
    """``house`` with each room's textures recoloured and a light of its own, drawn from a seed
    stream of the house's own: the same rooms, doorways and objects, other pixels."""
    from entl.envs.textures import RECOLOURS

    digest = hashlib.sha256(f"entl-appearance/{house.split}/{house.index}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))

    def recoloured(name: str, surface: str) -> str:
        extra = rng.random() < APPEARANCE_EXTRA_P
        name = str(rng.choice(APPEARANCE_EXTRA[surface])) if extra else name
        k = int(rng.integers(RECOLOURS + 1))
        return f"{name}~{k}" if k else name

    rooms = [replace(r, wall_tex=recoloured(r.wall_tex, "wall"), floor_tex=recoloured(r.floor_tex, "floor"),
                     ceil_tex=recoloured(r.ceil_tex, "ceil")) for r in house.rooms]
    light = {key: [float(rng.uniform(*APPEARANCE_LIGHT[key]))] * 3 for key in APPEARANCE_LIGHT}  # white light
    light["sky_color"] = list(house.light.get("sky_color", TRAIN_LIGHT["sky_color"]))
    return replace(house, rooms=rooms, light=light)


def _door_points(rooms: list[Room], doors: list[Door]) -> np.ndarray:
    """Centre points (x, z) of every doorway, to keep objects out of the way."""
    pts = []
    for d in doors:
        a, b = rooms[d.a], rooms[d.b]
        mid = (d.lo + d.hi) / 2
        if d.axis == "z":
            wall_x = (min(a.max_x, b.max_x) + max(a.min_x, b.min_x)) / 2
            pts.append((wall_x, mid))
        else:
            wall_z = (min(a.max_z, b.max_z) + max(a.min_z, b.min_z)) / 2
            pts.append((mid, wall_z))
    return np.array(pts, dtype=float).reshape(-1, 2)


def _place_objects(rng: np.random.Generator, rooms: list[Room], doors: list[Door]) -> list[Obj]:
    """1–3 objects per room on average (each placed in a random room, so a room may get none or more),
    every category about equally often, clear of doors and each other; an object with no room for
    it after 50 tries is left out."""
    door_pts = _door_points(rooms, doors)
    n = sum(int(rng.integers(1, 4)) for _ in rooms)
    objects: list[Obj] = []
    for _ in range(n):
        cat = int(rng.integers(len(CATEGORIES)))
        for _attempt in range(50):
            room = rooms[int(rng.integers(len(rooms)))]
            margin = 0.55  # keeps the object's body and a visible side off the wall
            x = float(rng.uniform(room.min_x + margin, room.max_x - margin))
            z = float(rng.uniform(room.min_z + margin, room.max_z - margin))
            if len(door_pts) and np.min(np.hypot(door_pts[:, 0] - x, door_pts[:, 1] - z)) < 1.3:
                continue
            if any(np.hypot(o.x - x, o.z - z) < 1.2 for o in objects):
                continue
            objects.append(Obj(cat, x, z, float(rng.uniform(-np.pi, np.pi)), str(rng.choice(COLORS))))
            break
    return objects
