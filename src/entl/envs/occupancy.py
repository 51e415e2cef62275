"""Occupancy grid and geodesic distances: the one map that the expert, the envs and SPL share.

The grid marks a cell free when a disc of the agent's radius (plus a small margin) centred on it
touches no wall and no object, and the cell lies inside a room. Geodesic distance fields come
from Dijkstra on that grid with a 32-connected neighbourhood (moves up to (3, 2) cells, each
checked for a clear line), whose paths in open space are at most 1.3% longer than the straight
line (the 8-connected grid's error is up to 8%, 16-connected 2.7%) — SPL divides by these
distances, so their bias matters. Between cells, a point's distance is the best of its free
neighbours' distances plus the straight hop to them.

The expert may plan on a second kind of field (``plan=True``) that keeps clear of walls and
objects, as a robot's costmap inflation does: with ``keep_clear`` = c > 0 metres, a move costs
up to ``1 + KEEP_CLEAR_COST`` times its length where it passes beside the inflated boundary,
falling linearly to its length c beyond it. Its paths go through the middle of doorways,
not past the frame's edge, so a policy that imitates them has room for error. Metrics (SPL,
distance to goal) always read the plain geodesic fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

CELL = 0.1  # metres
KEEP_CLEAR_COST = 2.0  # a move beside the inflated boundary costs 3× its length when keeping clear
# Neighbour offsets: the 32-neighbourhood, one move per direction (dx, dz) with gcd 1.
_BASE = [(1, 0), (1, 1), (2, 1), (3, 1), (3, 2)]
OFFSETS = sorted({(sx * a, sz * b) for a, b in _BASE for sx in (1, -1) for sz in (1, -1)}
                 | {(sz * b, sx * a) for a, b in _BASE for sx in (1, -1) for sz in (1, -1)})


def segment_distances(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from each point (M, 2) to each segment (K, 2, 2): array (M, K)."""
    a, b = segs[:, 0], segs[:, 1]                      # (K, 2)
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    t = ((points[:, None, :] - a[None]) * ab[None]).sum(-1) / denom
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]        # (M, K, 2)
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def rectangle_distances(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Distance (m) from points (n, 2) in (x, z) to a rectangle (x, z, dir, cx, cz, hx, hz): an
    object at (x, z) turned by ``dir`` about the vertical (MiniWorld's convention), whose
    footprint is centred at (cx, cz) in its own frame with half extents (hx, hz); 0 inside."""
    x, z, yaw, cx, cz, hx, hz = box
    dx, dz = points[:, 0] - x, points[:, 1] - z
    c, s = np.cos(yaw), np.sin(yaw)
    q = np.abs(np.stack([c * dx - s * dz - cx, s * dx + c * dz - cz], -1)) - [hx, hz]
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1)


def segments_cross(p: np.ndarray, q: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Whether each segment p[i]→q[i] (M, 2) properly crosses any wall segment: bool (M,)."""
    if len(segs) == 0 or len(p) == 0:
        return np.zeros(len(p), bool)
    a, b = segs[None, :, 0], segs[None, :, 1]          # (1, K, 2)
    p, q = p[:, None], q[:, None]                      # (M, 1, 2)

    def orient(u, v, w):
        return (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])

    d1, d2 = orient(a, b, p), orient(a, b, q)
    d3, d4 = orient(p, q, a), orient(p, q, b)
    return ((d1 * d2 < 0) & (d3 * d4 < 0)).any(axis=1)


@dataclass
class Occupancy:
    """A free-space grid over the house bounds, with cached geodesic fields.

    :param free: bool (nz, nx), True where the agent's centre may be.
    :param origin: (x0, z0) of cell (0, 0)'s centre, MiniWorld coordinates.
    :param keep_clear: metres beyond the inflated boundary within which the planning fields
        (``plan=True``) charge extra; 0 makes them the plain geodesic fields.
    """

    free: np.ndarray
    origin: tuple[float, float]
    walls: np.ndarray                     # (K, 2, 2) wall segments in (x, z)
    keep_clear: float = 0.0
    _edges: tuple | None = field(default=None, repr=False)
    _graphs: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, walls: np.ndarray, rooms: list[tuple[float, float, float, float]],
              obstacles: np.ndarray, radius: float, margin: float = 0.05, keep_clear: float = 0.0,
              boxes: np.ndarray | None = None) -> Occupancy:
        """Grid for wall segments (K, 2, 2), room boxes (min_x, max_x, min_z, max_z), disc
        obstacles (n, 3) as (x, z, r) and rectangular ones (``boxes``, (m, 7) as x, z, dir and
        the rectangle's centre and half extents in the object's frame, see
        ``world.footprint_distance``), all inflated by ``radius + margin``."""
        x0, x1 = min(r[0] for r in rooms), max(r[1] for r in rooms)
        z0, z1 = min(r[2] for r in rooms), max(r[3] for r in rooms)
        xs = np.arange(x0 + CELL / 2, x1, CELL)
        zs = np.arange(z0 + CELL / 2, z1, CELL)
        gx, gz = np.meshgrid(xs, zs)                   # (nz, nx)
        pts = np.stack([gx.ravel(), gz.ravel()], 1)
        inside = np.zeros(len(pts), bool)
        for (a, b, c, d) in rooms:
            inside |= (pts[:, 0] > a) & (pts[:, 0] < b) & (pts[:, 1] > c) & (pts[:, 1] < d)
        free = inside.copy()
        clear = radius + margin
        idx = np.flatnonzero(free)
        for chunk in np.array_split(idx, max(1, len(idx) // 4096)):
            free[chunk] = segment_distances(pts[chunk], walls).min(axis=1) > clear
        for (ox, oz, r) in np.asarray(obstacles, float).reshape(-1, 3):
            free &= np.hypot(pts[:, 0] - ox, pts[:, 1] - oz) > r + clear
        for box in np.zeros((0, 7)) if boxes is None else np.asarray(boxes, float).reshape(-1, 7):
            free &= rectangle_distances(pts, box) > clear
        return cls(free.reshape(gx.shape), (float(xs[0]), float(zs[0])), walls, keep_clear)

    # -- coordinates -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def to_cell(self, xz: np.ndarray) -> np.ndarray:
        """Nearest cell (row=z, col=x) of points (..., 2); may be out of bounds."""
        xz = np.asarray(xz, float)
        col = np.rint((xz[..., 0] - self.origin[0]) / CELL).astype(int)
        row = np.rint((xz[..., 1] - self.origin[1]) / CELL).astype(int)
        return np.stack([row, col], -1)

    def cell_center(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return np.stack([self.origin[0] + rc[..., 1] * CELL, self.origin[1] + rc[..., 0] * CELL], -1)

    def is_free(self, xz: np.ndarray) -> np.ndarray:
        rc = self.to_cell(xz)
        nz, nx = self.shape
        ok = (rc[..., 0] >= 0) & (rc[..., 0] < nz) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
        out = np.zeros(ok.shape, bool)
        out[ok] = self.free[rc[..., 0][ok], rc[..., 1][ok]]
        return out

    def free_points(self) -> np.ndarray:
        """Centres (x, z) of every free cell."""
        return self.cell_center(np.argwhere(self.free))

    # -- geodesics ---------------------------------------------------------------------------
    def _moves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every move of the 32-connected graph over free cells: (source, target, length)."""
        if self._edges is None:
            nz, nx = self.shape
            free = self.free
            rows, cols, w = [], [], []
            ids = np.arange(nz * nx).reshape(nz, nx)
            shifted: dict[tuple[int, int], np.ndarray] = {}

            def free_at(oz: int, ox: int) -> np.ndarray:
                # the 40 moves test ~400 cells on their lines but only ~50 distinct shifts
                if (oz, ox) not in shifted:
                    shifted[oz, ox] = _shifted(free, oz, ox)
                return shifted[oz, ox]

            for dx, dz in OFFSETS:
                # every cell the straight move passes through must be free
                steps = max(abs(dx), abs(dz)) * 2
                ok = free.copy()
                for s in range(1, steps + 1):
                    ok &= free_at(int(np.rint(dz * s / steps)), int(np.rint(dx * s / steps)))
                    if abs(dx) + abs(dz) > 1:  # diagonal moves must not cut a wall corner
                        ok &= free_at(int(np.floor(dz * s / steps)), int(np.floor(dx * s / steps)))
                        ok &= free_at(int(np.ceil(dz * s / steps)), int(np.ceil(dx * s / steps)))
                src = ids[ok]
                r, c = np.nonzero(ok)
                rows.append(src)
                cols.append(ids[r + dz, c + dx])
                w.append(np.full(len(src), CELL * np.hypot(dx, dz)))
            self._edges = (np.concatenate(rows), np.concatenate(cols), np.concatenate(w))
        return self._edges

    def clearance(self) -> np.ndarray:
        """Metres from each free cell to the nearest blocked one, less a cell: 0 beside the
        inflated boundary (nz, nx; 0 on blocked cells)."""
        return np.maximum(distance_transform_edt(self.free) - 1.0, 0.0) * CELL

    def move_cost(self) -> np.ndarray:
        """Cost factor of a move that ends on each cell when keeping clear (nz, nx): from
        ``1 + KEEP_CLEAR_COST`` beside the boundary down to 1 at ``keep_clear`` metres from it."""
        if self.keep_clear <= 0:
            return np.ones(self.shape)
        return 1.0 + KEEP_CLEAR_COST * np.clip(1.0 - self.clearance() / self.keep_clear, 0.0, 1.0)

    def set_keep_clear(self, metres: float) -> None:
        if metres != self.keep_clear:
            self.keep_clear = float(metres)
            self._graphs.pop(True, None)  # the planning graph's costs depend on it

    def graph(self, plan: bool = False) -> csr_matrix:
        """Sparse 32-connected graph over free cells (built once per house): edge weights are
        the moves' lengths, or with ``plan`` their keep-clear costs (mean of the two ends')."""
        plan = plan and self.keep_clear > 0
        if plan not in self._graphs:
            rows, cols, w = self._moves()
            if plan:
                factor = self.move_cost().ravel()
                w = w * 0.5 * (factor[rows] + factor[cols])
            n = self.free.size
            self._graphs[plan] = csr_matrix((w, (rows, cols)), shape=(n + 1, n + 1))
        return self._graphs[plan]

    def distance_field(self, goals_xz: np.ndarray, plan: bool = False) -> np.ndarray:
        """Geodesic distance (m) from every cell to the nearest goal point: array (nz, nx).

        Goal points are joined to the free cells around them by their exact straight-line
        distance (through a virtual source node), so a goal between cells is not rounded.
        With ``plan``, the keep-clear cost to reach the goal instead (the expert's field).
        """
        goals_xz = np.asarray(goals_xz, float).reshape(-1, 2)
        nz, nx = self.shape
        n = nz * nx
        src_cells, src_w = [], []
        r = 3
        for gxz in goals_xz:
            rc = self.to_cell(gxz)
            rr, cc = np.mgrid[rc[0] - r:rc[0] + r + 1, rc[1] - r:rc[1] + r + 1]
            ok = (rr >= 0) & (rr < nz) & (cc >= 0) & (cc < nx)
            rr, cc = rr[ok], cc[ok]
            ok = self.free[rr, cc]
            rr, cc = rr[ok], cc[ok]
            centers = self.cell_center(np.stack([rr, cc], -1))
            src_cells.append(rr * nx + cc)
            src_w.append(np.linalg.norm(centers - gxz, axis=-1))
        src_cells = np.concatenate(src_cells) if src_cells else np.zeros(0, int)
        src_w = np.concatenate(src_w) if src_w else np.zeros(0)
        base = self.graph(plan)
        extra = csr_matrix((np.maximum(src_w, 1e-6), (np.full(len(src_cells), n), src_cells)), shape=base.shape)
        dist = dijkstra(base + extra, directed=True, indices=n)
        return dist[:n].reshape(nz, nx)

    def region_field(self, mask: np.ndarray, plan: bool = False) -> np.ndarray:
        """Geodesic distance (m) from every cell to the nearest cell of ``mask`` (nz, nx);
        with ``plan``, the keep-clear cost instead."""
        nz, nx = self.shape
        n = nz * nx
        src = np.flatnonzero(mask & self.free)
        base = self.graph(plan)
        extra = csr_matrix((np.full(len(src), 1e-9), (np.full(len(src), n), src)), shape=base.shape)
        return dijkstra(base + extra, directed=True, indices=n)[:n].reshape(nz, nx)

    def lookup(self, field_: np.ndarray, xz: np.ndarray, reach: int = 2) -> np.ndarray:
        """Distance at continuous points (..., 2): min over nearby free cells of D(cell) + hop.

        A point with no reachable cell within ``reach`` cells (the agent can end up pressed into
        a corner that the inflated grid marks occupied) is looked up again 3× as far out, among
        the cells it sees without a wall in between, so a reported distance is finite wherever
        the goal is reachable at all and never hops through a wall.
        """
        out = self._lookup(field_, xz, reach)
        far = ~np.isfinite(out)
        if far.any():
            out = np.where(far, self._lookup(field_, xz, 3 * reach, through_walls=False), out)
        return out

    def _lookup(self, field_: np.ndarray, xz: np.ndarray, reach: int, through_walls: bool = True) -> np.ndarray:
        xz = np.asarray(xz, float)
        flat = xz.reshape(-1, 2)
        nz, nx = self.shape
        d = np.arange(-reach, reach + 1)
        offs = np.stack(np.meshgrid(d, d, indexing="ij"), -1).reshape(-1, 2)   # (O, 2)
        rc = self.to_cell(flat)[:, None, :] + offs[None]                        # (M, O, 2)
        ok = (rc[..., 0] >= 0) & (rc[..., 0] < nz) & (rc[..., 1] >= 0) & (rc[..., 1] < nx)
        r = np.clip(rc[..., 0], 0, nz - 1)
        c = np.clip(rc[..., 1], 0, nx - 1)
        val = np.where(ok, field_[r, c], np.inf)
        centres = self.cell_center(np.stack([r, c], -1))                          # (M, O, 2)
        if not through_walls:
            starts = np.broadcast_to(flat[:, None], centres.shape).reshape(-1, 2)
            crossed = segments_cross(starts, centres.reshape(-1, 2), self.walls).reshape(val.shape)
            val = np.where(crossed, np.inf, val)
        hop = np.linalg.norm(centres - flat[:, None], axis=-1)
        return (val + hop).min(axis=1).reshape(xz.shape[:-1])


def _shifted(a: np.ndarray, dz: int, dx: int) -> np.ndarray:
    """``out[i, j] = a[i + dz, j + dx]``, False outside the grid."""
    out = np.zeros_like(a)
    nz, nx = a.shape
    src = a[max(dz, 0):nz + min(dz, 0), max(dx, 0):nx + min(dx, 0)]
    out[max(-dz, 0):nz + min(-dz, 0), max(-dx, 0):nx + min(-dx, 0)] = src
    return out
