"""Shortest-path distances to a goal on a world's clearance grid: the geodesic goal distance.

The grid is a world's 0.1 m clearance grid. Paths run between the centres of the cells a
robot's centre may occupy (clearance above its radius), 16-connected (the 8 neighbours and
the knight's moves), each step only across free cells (no cutting a corner of an obstacle).
One Dijkstra from the goal's cell gives every such cell's distance; the cells just inside a
footprint's margin of a wall, which the interpolation around a robot touching that wall
reads, take their free neighbours' distance plus the step to them. :meth:`DistanceField.at`
interpolates bilinearly over the cells that have a distance and never returns less than the
straight line.

Grid paths overstate true ones by up to 2.7% in open space (more where they must keep a cell
off a corner), which is immaterial for what this serves: the progress reward's potential,
which must fall when the robot makes headway along the way around a wall rather than toward
the goal through it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

_SQRT2 = math.sqrt(2.0)


_MOVES = ((1, 0), (0, 1), (1, 1), (1, -1), (2, 1), (1, 2), (2, -1), (1, -2))
"""(dx, dy) of the graph's edges, one of each opposite pair: the 16-connected grid, whose
paths are at most 2.7% longer than straight lines (8-connected: 8%)."""


def grid_graph(free_HW: np.ndarray, cell_m: float) -> csr_matrix:
    """The 16-connected graph of a grid's free cells (node = row-major cell index): an edge
    wherever every cell of the rectangle spanned by its two ends is free, so that no edge cuts
    the corner of an obstacle."""
    h, w = free_HW.shape
    node_HW = np.arange(h * w).reshape(h, w)
    blocked = np.zeros((h + 1, w + 1), dtype=np.int64)  # summed-area table of the blocked cells
    blocked[1:, 1:] = np.cumsum(np.cumsum(~free_HW, axis=0), axis=1)
    rows, cols, lengths = [], [], []
    for dx, dy in _MOVES:
        if dx >= w or abs(dy) >= h:
            continue
        j0 = np.arange(max(0, -dy), h - max(0, dy))[:, None]  # rows of the edges' start cells
        i0 = np.arange(0, w - dx)[None, :]
        lo, hi = np.minimum(j0, j0 + dy), np.maximum(j0, j0 + dy) + 1  # the rectangle's rows
        inside = blocked[hi, i0 + dx + 1] - blocked[lo, i0 + dx + 1] - blocked[hi, i0] + blocked[lo, i0]
        ok = inside == 0
        a = node_HW[j0, i0][ok]
        rows.append(a)
        cols.append(a + dy * w + dx)
        lengths.append(np.full(a.size, cell_m * math.hypot(dx, dy)))
    r, c, d = np.concatenate(rows), np.concatenate(cols), np.concatenate(lengths)
    return csr_matrix((d, (r, c)), shape=(h * w, h * w))


_MARGIN_PASSES = 3
"""Rings of cells around the free ones that get a distance. The four cells around a robot's
centre lie within a cell diagonal of it, inside the footprint's margin of a wall it touches,
and beside a wall such cells are one or two steps from a free one; in a gap narrower than the
footprint a cell may stay without one, and the interpolation uses the others."""


class DistanceField:
    """Each grid cell's shortest-path distance to one goal (m), and its interpolation."""

    def __init__(
        self,
        graph: csr_matrix,
        free_HW: np.ndarray,
        xs: np.ndarray,
        ys: np.ndarray,
        goal_xy: tuple[float, float],
    ) -> None:
        self.xs, self.ys = xs, ys
        self.goal_x, self.goal_y = goal_xy
        self.cell_m = float(xs[1] - xs[0]) if len(xs) > 1 else float(ys[1] - ys[0])
        self.field_HW: np.ndarray | None = None
        """inf where no path reaches; None where no cell is free (then: the straight line)."""
        goal = self._nearest_free(free_HW)
        if goal is None:
            return
        h, w = free_HW.shape
        gj, gi = divmod(goal, w)
        # The goal cell's centre lies up to half a cell diagonal from the goal: add that leg.
        dist_HW = dijkstra(graph, directed=False, indices=goal).reshape(h, w)
        dist_HW += math.hypot(xs[gi] - self.goal_x, ys[gj] - self.goal_y)
        self.field_HW = _spread(dist_HW, self.cell_m, _MARGIN_PASSES)

    def _nearest_free(self, free_HW: np.ndarray) -> int | None:
        """The goal's cell, or the free cell nearest to the goal if it is not free."""
        w = free_HW.shape[1]
        i = int(np.clip(np.rint((self.goal_x - self.xs[0]) / self.cell_m), 0, len(self.xs) - 1))
        j = int(np.clip(np.rint((self.goal_y - self.ys[0]) / self.cell_m), 0, len(self.ys) - 1))
        if free_HW[j, i]:
            return j * w + i
        cells = np.flatnonzero(free_HW.ravel())
        if cells.size == 0:
            return None
        cj, ci = np.divmod(cells, w)
        return int(cells[np.argmin((self.xs[ci] - self.goal_x) ** 2 + (self.ys[cj] - self.goal_y) ** 2)])

    def at(self, x: float, y: float) -> float:
        """The distance to the goal from (x, y) (m): bilinear over the surrounding cells that
        have one, at least the straight line; the straight line where none has one."""
        straight = math.hypot(x - self.goal_x, y - self.goal_y)
        f = self.field_HW
        if f is None:
            return straight
        h, w = f.shape
        u = min(max((x - self.xs[0]) / self.cell_m, 0.0), w - 1.0)
        v = min(max((y - self.ys[0]) / self.cell_m, 0.0), h - 1.0)
        i0, j0 = min(int(u), max(w - 2, 0)), min(int(v), max(h - 2, 0))
        i1, j1 = min(i0 + 1, w - 1), min(j0 + 1, h - 1)
        a, b = u - i0, v - j0
        total = weight = 0.0
        for value, share in (
            (f[j0, i0], (1 - a) * (1 - b)),
            (f[j0, i1], a * (1 - b)),
            (f[j1, i0], (1 - a) * b),
            (f[j1, i1], a * b),
        ):
            if value < math.inf:
                total += share * value
                weight += share
        if weight <= 1e-9:
            return straight
        return max(total / weight, straight)


def _spread(dist_HW: np.ndarray, cell_m: float, passes: int) -> np.ndarray:
    """Unreached cells take min over their 8 neighbours of (neighbour + step), ``passes`` times."""
    out = dist_HW.copy()
    h, w = out.shape
    diagonal = cell_m * _SQRT2
    for _ in range(passes):
        padded = np.pad(out, 1, constant_values=np.inf)
        best = out.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy or dx:
                    step = diagonal if dy and dx else cell_m
                    shifted = padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
                    np.minimum(best, shifted + step, out=best)
        unreached = ~np.isfinite(out)
        if not unreached.any():
            break
        out[unreached] = best[unreached]
    return out
