"""Arenas: walls, fixed obstacles and obstacles re-drawn every episode, and their free space.

A world is plain geometry in the arena frame: the arena interior is the rectangle
``[-width/2, width/2] × [-height/2, height/2]`` (m), enclosed by perimeter walls. Obstacles
are boxes (a rectangle of ``size_m`` turned by ``yaw_rad``) or cylinders. Random obstacles
have fixed sizes and get a new pose every episode, drawn from the episode's generator.

Worlds come from the built-in registry (:data:`WORLDS`) or from a TOML/JSON file::

    name = "lab"
    description = "Two tables and a pillar"
    size_m = [6.0, 4.0]
    boxes = [{ center_m = [1.0, 0.5], size_m = [1.2, 0.6], yaw_rad = 0.3 }]
    cylinders = [{ center_m = [-1.5, 0.0], radius_m = 0.2 }]

    [random]                 # optional: obstacles re-drawn each episode
    boxes_m = [[0.5, 0.5], [0.8, 0.3]]   # sizes of the random boxes
    cylinders_m = [0.15]                 # radii of the random cylinders

:func:`clearance_grid` and :func:`with_layout_clearance` rasterise a layout's distance to the
nearest wall or obstacle, the basis for sampling start and goal poses in reachable free space.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navrl.config import file_sha256, from_dict, read_settings_file
from navrl.errors import ConfigError, NavrlError, require

WALL_THICKNESS_M = 0.1
"""Thickness of the perimeter walls (m)."""
GRID_RESOLUTION_M = 0.1
"""Cell size of the clearance grid used to sample free space (m)."""
MAX_SIDE_M = 200.0
"""Longest arena side (m): its clearance grid is 2,000 × 2,000 cells (32 MB); a 100 km side
would need terabytes. Checked when a world is loaded, before anything is built or stored."""
MAX_OBSTACLES = 10_000
"""Most obstacles (fixed and random) one world holds: pybullet refuses a collision shape
somewhere past 12,000 boxes, and every obstacle is traced against the clearance grid."""
_NAME = re.compile(r"[\w][\w .()+-]{0,63}")
"""A world's name: shown in tables, progress bars and metric keys (eval/NAME/...)."""


@dataclass(frozen=True)
class Box:
    """A box obstacle: a rectangle in the plane, extruded vertically."""

    center_m: tuple[float, float]
    """Centre (x, y) in the arena frame (m)."""
    size_m: tuple[float, float]
    """Side lengths along its own x and y axes (m)."""
    yaw_rad: float = 0.0
    """Rotation about +z (rad, CCW)."""

    def __post_init__(self) -> None:
        require(min(self.size_m) > 0, "size_m", f"sides must be > 0, got {self.size_m}")


@dataclass(frozen=True)
class Cylinder:
    """A round obstacle (a pillar), vertical."""

    center_m: tuple[float, float]
    """Centre (x, y) in the arena frame (m)."""
    radius_m: float
    """Radius (m)."""

    def __post_init__(self) -> None:
        require(self.radius_m > 0, "radius_m", f"must be > 0, got {self.radius_m}")


@dataclass(frozen=True)
class RandomObstacles:
    """Obstacles of fixed sizes whose poses are drawn anew every episode."""

    boxes_m: tuple[tuple[float, float], ...] = ()
    """Side lengths (m) of each random box; each gets a uniform position and yaw."""
    cylinders_m: tuple[float, ...] = ()
    """Radius (m) of each random cylinder; each gets a uniform position."""
    wall_gap_m: float = 0.0
    """Smallest distance between a random obstacle's centre and the perimeter walls (m)."""

    def __post_init__(self) -> None:
        for i, size in enumerate(self.boxes_m):
            require(min(size) > 0, f"boxes_m[{i}]", f"sides must be > 0, got {size}")
        for i, radius in enumerate(self.cylinders_m):
            require(radius > 0, f"cylinders_m[{i}]", f"must be > 0, got {radius}")
        require(self.wall_gap_m >= 0, "wall_gap_m", f"must be >= 0, got {self.wall_gap_m}")


@dataclass(frozen=True)
class World:
    """An arena: its size, fixed obstacles and random obstacles."""

    name: str
    """Name shown in listings."""
    size_m: tuple[float, float]
    """Interior width (x) and height (y) of the arena (m), centred on the origin."""
    description: str = ""
    """One line for `navrl worlds list`."""
    difficulty: int = 1
    """1 (open) to 5 (cluttered), for listings."""
    boxes: tuple[Box, ...] = ()
    """Fixed box obstacles and interior walls."""
    cylinders: tuple[Cylinder, ...] = ()
    """Fixed round obstacles."""
    random: RandomObstacles = field(default_factory=RandomObstacles)
    """Obstacles re-drawn every episode."""

    def __post_init__(self) -> None:
        require(
            isinstance(self.name, str) and _NAME.fullmatch(self.name) is not None,
            "name",
            f"{self.name!r} is not a world name: at most 64 letters, digits, spaces and . ( ) + - _, "
            "starting with a letter or digit",
        )
        require(
            isinstance(self.description, str) and self.description.isprintable(),
            "description",
            "must be one line of printable text",
        )
        require(min(self.size_m) > 0, "size_m", f"width and height must be > 0, got {self.size_m}")
        require(
            max(self.size_m) <= MAX_SIDE_M,
            "size_m",
            f"sides must be at most {MAX_SIDE_M:g} m (the clearance grid has a cell every "
            f"{GRID_RESOLUTION_M:g} m), got {self.size_m[0]:g} × {self.size_m[1]:g}",
        )
        hx, hy = self.size_m[0] / 2, self.size_m[1] / 2
        count = len(self.boxes) + len(self.cylinders) + self.n_random
        require(
            count <= MAX_OBSTACLES, "boxes", f"{count:,} obstacles; a world holds at most {MAX_OBSTACLES:,}"
        )
        require(
            self.random.wall_gap_m < min(hx, hy),
            "random.wall_gap_m",
            f"{self.random.wall_gap_m:g} m leaves no room in the {self.size_m[0]:g} × {self.size_m[1]:g} m "
            f"arena: it must be below half its shorter side ({min(hx, hy):g} m)",
        )
        shapes = [("boxes", i, b.center_m) for i, b in enumerate(self.boxes)]
        shapes += [("cylinders", i, c.center_m) for i, c in enumerate(self.cylinders)]
        for kind, i, (x, y) in shapes:
            require(
                abs(x) <= hx and abs(y) <= hy,
                f"{kind}[{i}].center_m",
                f"({x:g}, {y:g}) is outside the {self.size_m[0]:g} × {self.size_m[1]:g} m arena "
                f"(|x| <= {hx:g}, |y| <= {hy:g}; the arena is centred on the origin)",
            )

    @property
    def walls(self) -> tuple[Box, ...]:
        """The four perimeter walls, just outside the interior."""
        w, h, t = self.size_m[0], self.size_m[1], WALL_THICKNESS_M
        return (
            Box(((w + t) / 2, 0.0), (t, h + 2 * t)),
            Box((-(w + t) / 2, 0.0), (t, h + 2 * t)),
            Box((0.0, (h + t) / 2), (w + 2 * t, t)),
            Box((0.0, -(h + t) / 2), (w + 2 * t, t)),
        )

    @property
    def n_random(self) -> int:
        return len(self.random.boxes_m) + len(self.random.cylinders_m)


@dataclass(frozen=True)
class Layout:
    """The random obstacles' poses for one episode: arrays over the world's random slots."""

    box_xy: np.ndarray
    """(n_boxes, 2) centres (m)."""
    box_yaw: np.ndarray
    """(n_boxes,) yaws (rad)."""
    cylinder_xy: np.ndarray
    """(n_cylinders, 2) centres (m)."""

    @property
    def empty(self) -> bool:
        """No random obstacle: the world's fixed geometry alone."""
        return len(self.box_xy) + len(self.cylinder_xy) == 0


EMPTY_LAYOUT = Layout(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
"""A layout with no random obstacles."""


def draw_layout(world: World, rng: np.random.Generator) -> Layout:
    """Uniform poses for the world's random obstacles inside the arena."""
    r = world.random
    half = np.array(world.size_m) / 2 - r.wall_gap_m
    nb, nc = len(r.boxes_m), len(r.cylinders_m)
    box_xy = rng.uniform(-half, half, size=(nb, 2)) if nb else np.zeros((0, 2))
    box_yaw = rng.uniform(-math.pi, math.pi, size=nb) if nb else np.zeros(0)
    cylinder_xy = rng.uniform(-half, half, size=(nc, 2)) if nc else np.zeros((0, 2))
    return Layout(box_xy, box_yaw, cylinder_xy)


def layout_shapes(world: World, layout: Layout) -> tuple[list[Box], list[Cylinder]]:
    """All boxes (walls, fixed, random) and cylinders of an episode."""
    boxes = [*world.walls, *world.boxes]
    boxes += [
        Box((float(x), float(y)), size, float(yaw))
        for (x, y), yaw, size in zip(layout.box_xy, layout.box_yaw, world.random.boxes_m, strict=False)
    ]
    cylinders = list(world.cylinders)
    cylinders += [
        Cylinder((float(x), float(y)), radius)
        for (x, y), radius in zip(layout.cylinder_xy, world.random.cylinders_m, strict=False)
    ]
    return boxes, cylinders


@functools.lru_cache(maxsize=64)
def grid_centers(world: World) -> tuple[np.ndarray, np.ndarray]:
    """x (W,) and y (H,) coordinates of the clearance grid's cell centres (m)."""
    w, h = world.size_m
    nx = max(1, round(w / GRID_RESOLUTION_M))
    ny = max(1, round(h / GRID_RESOLUTION_M))
    xs = (np.arange(nx) + 0.5) * (w / nx) - w / 2
    ys = (np.arange(ny) + 0.5) * (h / ny) - h / 2
    return xs, ys


def _box_sdf(px, py, cx, cy, yaw, hx, hy):
    """Signed distance from points (px, py) to rectangles (centre, yaw, half sides); broadcasts."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = px - cx, py - cy
    qx = np.abs(c * dx + s * dy) - hx
    qy = np.abs(c * dy - s * dx) - hy
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    np.maximum(qx, 0.0, out=qx)
    np.maximum(qy, 0.0, out=qy)
    return np.sqrt(qx * qx + qy * qy) + inside  # sqrt beats np.hypot 3x here


def clearance_grid(
    world: World, boxes: list[Box], cylinders: list[Cylinder], reach_m: float | None = None
) -> np.ndarray:
    """(H, W) distance from each cell centre to the nearest surface of the given shapes (m).

    Exact signed distance (negative inside a shape), the minimum over shapes; inf if none.
    With ``reach_m`` each shape's distance is computed only in its bounding rectangle grown
    by ``reach_m``, so a cell farther than that from every shape keeps inf: exact where the
    result is below ``reach_m``, which is all callers that compare it with smaller
    thresholds need, and a world of thousands of obstacles costs their windows, not
    thousands of whole-grid passes.
    """
    xs, ys = grid_centers(world)
    dist = np.full((len(ys), len(xs)), np.inf)

    def window(x0: float, x1: float, y0: float, y1: float) -> tuple[slice, slice] | None:
        """The rows and columns of the cells within x0..x1, y0..y1 grown by more than ``reach_m``."""
        if reach_m is None:
            return slice(None), slice(None)
        grow = reach_m + GRID_RESOLUTION_M  # a cell more: a distance that rounds to just below reach_m
        i0, i1 = np.searchsorted(xs, [x0 - grow, x1 + grow])
        j0, j1 = np.searchsorted(ys, [y0 - grow, y1 + grow])
        return (slice(j0, j1), slice(i0, i1)) if i0 < i1 and j0 < j1 else None  # None: off the grid

    for b in boxes:
        (cx, cy), hx, hy = b.center_m, b.size_m[0] / 2, b.size_m[1] / 2
        c, s = abs(math.cos(b.yaw_rad)), abs(math.sin(b.yaw_rad))
        ex, ey = c * hx + s * hy, s * hx + c * hy  # the half sides of its axis-aligned bounding box
        if (cells := window(cx - ex, cx + ex, cy - ey, cy + ey)) is not None:
            rows, cols = cells
            view = dist[rows, cols]
            np.minimum(view, _box_sdf(xs[None, cols], ys[rows, None], cx, cy, b.yaw_rad, hx, hy), out=view)
    for cyl in cylinders:
        (cx, cy), r = cyl.center_m, cyl.radius_m
        if (cells := window(cx - r, cx + r, cy - r, cy + r)) is not None:
            rows, cols = cells
            view = dist[rows, cols]
            np.minimum(view, np.hypot(xs[None, cols] - cx, ys[rows, None] - cy) - r, out=view)
    return dist


def fixed_clearance(world: World, reach_m: float) -> np.ndarray:
    """:func:`clearance_grid` of the world's own geometry — walls, fixed boxes and cylinders —
    exact below ``reach_m``; a layout's random obstacles lower it (:func:`with_layout_clearance`)."""
    return clearance_grid(world, [*world.walls, *world.boxes], list(world.cylinders), reach_m)


def with_layout_clearance(base: np.ndarray, world: World, layout: Layout, reach_m: float) -> np.ndarray:
    """``base`` (H, W) lowered by the distance to the layout's random obstacles.

    Each obstacle's exact signed distance is computed only in a square window reaching
    ``reach_m`` beyond its bounding circle (all windows in one batch), so cells where the
    result is ``reach_m`` or more may overstate the clearance: callers may only compare the
    result with thresholds below ``reach_m``. ``base`` is not modified.
    """
    xs, ys = grid_centers(world)
    r = world.random
    sizes = np.asarray(r.boxes_m, dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(r.cylinders_m, dtype=np.float64)
    extent = max([*(np.hypot(sizes[:, 0], sizes[:, 1]) / 2), *radii, 0.0])
    cell = xs[1] - xs[0] if len(xs) > 1 else GRID_RESOLUTION_M
    pad = math.ceil((extent + reach_m) / cell) + 1
    win = np.arange(-pad, pad + 1)
    h, w = base.shape
    padded = np.full((h + 2 * pad, w + 2 * pad), np.inf)
    padded[pad : pad + h, pad : pad + w] = base

    def lower(centers: np.ndarray, sdf_of) -> None:
        if len(centers) == 0:
            return
        ic = np.rint((centers[:, 0] - xs[0]) / cell).astype(np.int64)
        jc = np.rint((centers[:, 1] - ys[0]) / cell).astype(np.int64)
        px = xs[0] + (ic[:, None] + win) * cell  # (K, 2·pad+1)
        py = ys[0] + (jc[:, None] + win) * cell
        d = sdf_of(px[:, None, :], py[:, :, None])  # (K, rows, cols)
        n = len(win)
        for k in range(len(centers)):
            # The window spans cells ic - pad .. ic + pad, i.e. ic .. ic + 2 pad in padded indices.
            i0, j0 = max(0, ic[k]), max(0, jc[k])
            i1, j1 = min(w + 2 * pad, ic[k] + n), min(h + 2 * pad, jc[k] + n)
            if i0 >= i1 or j0 >= j1:
                continue  # entirely off the grid
            view = padded[j0:j1, i0:i1]
            np.minimum(view, d[k, j0 - jc[k] : j1 - jc[k], i0 - ic[k] : i1 - ic[k]], out=view)

    bx, yaw = layout.box_xy, layout.box_yaw[:, None, None]
    lower(
        bx,
        lambda px, py: _box_sdf(
            px,
            py,
            bx[:, 0, None, None],
            bx[:, 1, None, None],
            yaw,
            sizes[:, 0, None, None] / 2,
            sizes[:, 1, None, None] / 2,
        ),
    )
    cx = layout.cylinder_xy
    lower(
        cx,
        lambda px, py: np.hypot(px - cx[:, 0, None, None], py - cx[:, 1, None, None]) - radii[:, None, None],
    )
    return padded[pad : pad + h, pad : pad + w]


# ---------------------------------------------------------------------------------------
# The registry
# ---------------------------------------------------------------------------------------


def _grid(nx: int, ny: int, pitch: float, radius: float) -> tuple[Cylinder, ...]:
    x0, y0 = -(nx - 1) * pitch / 2, -(ny - 1) * pitch / 2
    return tuple(Cylinder((x0 + i * pitch, y0 + j * pitch), radius) for i in range(nx) for j in range(ny))


def _builtin_worlds() -> dict[str, World]:
    worlds = [
        World(
            name="empty",
            size_m=(6.0, 6.0),
            description="A walled 6 × 6 m room with nothing in it.",
            difficulty=1,
        ),
        World(
            name="pillars",
            size_m=(6.0, 6.0),
            description="A 6 × 6 m room with a 3 × 3 grid of round pillars, 1.5 m apart.",
            difficulty=2,
            cylinders=_grid(3, 3, 1.5, 0.2),
        ),
        World(
            name="boxes",
            size_m=(6.0, 6.0),
            description="A 6 × 6 m room with 8 boxes placed at random every episode.",
            difficulty=3,
            random=RandomObstacles(
                boxes_m=(
                    (0.5, 0.5),
                    (0.6, 0.4),
                    (0.8, 0.3),
                    (0.4, 0.4),
                    (0.7, 0.5),
                    (1.0, 0.3),
                    (0.5, 0.5),
                    (0.6, 0.6),
                ),
                wall_gap_m=0.3,
            ),
        ),
        World(
            name="maze",
            size_m=(6.0, 6.0),
            description="A 6 × 6 m maze of interior walls with 1.2 m passages.",
            difficulty=4,
            boxes=(
                Box((-1.8, -0.9), (0.1, 4.2)),
                Box((-0.6, 0.9), (0.1, 4.2)),
                Box((0.6, -0.9), (0.1, 4.2)),
                Box((1.8, 0.9), (0.1, 4.2)),
            ),
        ),
        World(
            name="corridor",
            size_m=(10.0, 2.4),
            description="A 10 m corridor, 2.4 m wide, with staggered partitions and 2 random crates.",
            difficulty=4,
            boxes=(
                Box((-3.0, 0.55), (0.15, 1.3)),
                Box((-1.0, -0.55), (0.15, 1.3)),
                Box((1.0, 0.55), (0.15, 1.3)),
                Box((3.0, -0.55), (0.15, 1.3)),
            ),
            random=RandomObstacles(boxes_m=((0.4, 0.4), (0.3, 0.5)), wall_gap_m=0.3),
        ),
        World(
            name="warehouse",
            size_m=(8.0, 8.0),
            description="An 8 × 8 m warehouse: four rows of shelves, 1.3 m aisles, 3 random pallets.",
            difficulty=5,
            boxes=tuple(Box((x, y), (0.5, 2.6)) for x in (-2.7, -0.9, 0.9, 2.7) for y in (-2.0, 2.0)),
            random=RandomObstacles(boxes_m=((0.5, 0.5), (0.6, 0.4), (0.4, 0.4)), wall_gap_m=0.4),
        ),
    ]
    return {w.name: w for w in worlds}


WORLDS: dict[str, World] = _builtin_worlds()
"""The built-in worlds by name."""


def world_from_dict(data: dict[str, Any], *, source: str = "world") -> World:
    """A world from plain data (a parsed TOML/JSON file); errors name the bad field."""
    try:
        return from_dict(World, data)
    except TypeError as exc:  # a missing required field
        raise ConfigError(f"{source}: {exc}".replace("__init__() ", "")) from None
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_world_file(path: str | Path) -> World:
    """Read a world from a .toml or .json file."""
    p = Path(path)
    if not p.is_file():
        raise NavrlError(f"world file '{p}' does not exist")
    data = read_settings_file(p, "world file")
    data.setdefault("name", p.stem)
    return world_from_dict(data, source=str(p))


def check_world_files(files: tuple[tuple[str, str], ...]) -> None:
    """Refuse (NavrlError) a world file that is no longer the one a run was created with."""
    for path, digest in files:
        try:
            now = file_sha256(path)
        except OSError:
            continue  # a file that is gone: loading it says so
        if now != digest:
            raise NavrlError(
                f"world file {path} has changed since this run was created (sha256 {digest[:12]}… then, "
                f"{now[:12]}… now): its episodes would no longer be the run's; put the file back as it "
                "was, or create a new run for the new world"
            )


def get_world(name_or_path: str | World) -> World:
    """A built-in world by name, or a world file by path (.toml/.json)."""
    if isinstance(name_or_path, World):
        return name_or_path
    if name_or_path in WORLDS:
        return WORLDS[name_or_path]
    if name_or_path.lower().endswith((".toml", ".json")):
        return load_world_file(name_or_path)
    if Path(name_or_path).expanduser().is_dir():
        raise ConfigError(
            f"world: '{name_or_path}' is a directory; give a world name or a .toml/.json world file"
        )
    known = ", ".join(WORLDS)
    raise ConfigError(f"world: unknown world '{name_or_path}'; known worlds: {known} (or a .toml/.json file)")


def describe_world(world: World) -> dict[str, Any]:
    """A world's summary as plain data, for listings."""
    return {
        "name": world.name,
        "size_m": list(world.size_m),
        "difficulty": world.difficulty,
        "fixed_obstacles": len(world.boxes) + len(world.cylinders),
        "random_obstacles": world.n_random,
        "description": world.description,
    }
