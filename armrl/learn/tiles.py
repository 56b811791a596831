"""CMAC function approximation (Albus, 1975): tile coding batched over lanes.

A CMAC covers the state space ``x`` (``d = 2n`` dimensions for an ``n``-joint
arm: ``[theta_1, dtheta_1, ..., theta_n, dtheta_n]``) with ``T`` tilings, each a
regular grid of ``tiles[k]`` cells per dimension over ``[lower[k], upper[k]]``,
shifted against the others by a fraction of a cell (the displacement vector
``(1, 3, 5, ...)`` of Miller & Glanz / Sutton, which avoids aligned tilings).
Each tiling has one extra cell per dimension so the shifted grids still cover
the box; states outside it fall into the edge cells.  A state activates exactly
one cell in each tiling, and the CMAC's output is the sum of the ``T`` weights
of those cells.  A *periodic* dimension (the angle of a joint without limits, kept in
``[-pi, pi)``) wraps instead: its cell index is taken modulo ``tiles[k]``, so the cells
at ``-pi`` and ``+pi`` are one and nearby angles on either side share cells.

*Mixed orders* (Sutton 1996, the Acrobot's 48 tilings): besides the tilings over the
whole state, groups of tilings may each cover only a subset of its dimensions (every
single variable, pair or triple; each joint's angle and velocity; all the angles; all
the velocities), ignoring the others.  Such a tiling generalises across the
dimensions it ignores, and its few cells learn fast; the tilings over all dimensions
keep the detail.  :data:`SUBSETS` names the groups (``CMACConfig.groups``).

Each tiling has its own block of the weight vector: dense (``prod(tiles + 1)`` over its
dimensions) unless it has more than ``max_cells`` cells (a tiling over the whole state
of an arm of three or more links), which are then hashed into ``max_cells`` weights;
either way the indices are deterministic.  The learners hold their CMACs' weights
(:mod:`armrl.learn.ahc`, :mod:`armrl.learn.qlearning`) and use :func:`tile_lane` inside
their kernels.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import NamedTuple

import numpy as np

from armrl.config import field
from armrl.errors import ConfigError
from armrl.jit import kernel

# The subsets of an arm's state ``[theta_1, dtheta_1, ...]`` a group of tilings may cover.
SUBSETS = ("singles", "pairs", "triples", "joints", "angles", "velocities", "tip")


@dataclass(frozen=True)
class CMACConfig:
    """Resolution of the CMACs (the same for every CMAC of an agent)."""

    tilings: int = field(8, ge=1, le=64, doc="number of offset tilings T")
    angle_tiles: int = field(6, ge=1, le=64, doc="cells per joint-angle dimension per tiling")
    velocity_tiles: int = field(5, ge=1, le=64, doc="cells per joint-velocity dimension")
    velocity_range: float = field(8.0, gt=0.0, doc="velocities covered: +-velocity_range (rad/s)")
    max_cells: int = field(
        8192, ge=16, doc="a tiling with more cells is hashed into this many (arms of 3+ links)"
    )
    dtype: str = field(
        "float32",
        choices=("float32", "float64"),
        doc="weight precision (sums and updates are computed in float64)",
    )
    groups: tuple[str, ...] = field(
        (),
        doc="tilings over subsets of the state besides the `tilings` over all of it "
        "(mixed orders, Sutton 1996), each 'SUBSET:COUNT', COUNT tilings per subset; SUBSET is "
        "singles, pairs or triples (every subset of that many variables), joints (each "
        "joint's angle and velocity), angles or velocities (all of them), or tip: the "
        "vector from the destination to the tip, two inputs the paper does not use; "
        "e.g. ['triples:3', 'pairs:2', 'singles:3']",
    )

    tip_tiles: int = field(
        8, ge=1, le=64, doc="cells per tip-to-destination dimension (group 'tip')"
    )
    tip_range: float = field(
        1.0, gt=0.0, doc="tip-to-destination offsets covered: +-tip_range (m) (group 'tip')"
    )

    def __post_init__(self) -> None:
        """Each group must parse, as :class:`~armrl.errors.ConfigError` naming the key."""
        parse_groups(self.groups)


def parse_groups(groups: tuple[str, ...]) -> list[tuple[str, int]]:
    """``[(subset, count), ...]`` of ``CMACConfig.groups`` entries ``'SUBSET:COUNT'``.

    Raises
    ------
    ConfigError
        Naming ``groups`` and the entry, for an unknown subset or a count outside 1..64.
    """
    out = []
    for entry in groups:
        name, _, count = str(entry).partition(":")
        if name not in SUBSETS or not count.isdigit() or not 1 <= int(count) <= 64:
            raise ConfigError(
                f"groups: {entry!r} must be 'SUBSET:COUNT' with SUBSET one of "
                f"{', '.join(SUBSETS)} and COUNT in 1..64"
            )
        out.append((name, int(count)))
    return out


def subsets(name: str, n: int) -> list[tuple[int, ...]]:
    """The dimensions of the inputs ``[theta_1, dtheta_1, ..., theta_n, dtheta_n, ex, ey]``
    of an ``n``-joint arm that each tiling of the group ``name`` (one of :data:`SUBSETS`)
    covers; ``(ex, ey)``, the tip's offset from the destination, only for ``tip``."""
    d = 2 * n
    if name in ("singles", "pairs", "triples"):
        return list(combinations(range(d), SUBSETS.index(name) + 1))
    if name == "joints":
        return [(2 * j, 2 * j + 1) for j in range(n)]
    if name == "tip":
        return [(d, d + 1)]
    return [tuple(range(0 if name == "angles" else 1, d, 2))]


class Coding(NamedTuple):
    """A :class:`TileCoder` as the kernels take it (:func:`tile_lane`)."""

    lower: np.ndarray  # (d,) float64: the box's lower corner
    inv_width: np.ndarray  # (d,) float64: cells per unit of each dimension
    tiles: np.ndarray  # (d,) int64: cells per dimension per tiling
    offsets: np.ndarray  # (T, d) float64: each tiling's shift, in cells
    strides: np.ndarray  # (T, d) int64: of each tiling's dense cell index (0: ignored)
    base: np.ndarray  # (T,) int64: where each tiling's block of weights starts
    blocks: np.ndarray  # (T,) int64: weights per tiling
    hashed: np.ndarray  # (T,) bool: the tiling's cells hashed into its block
    periodic: np.ndarray  # (d,) bool: dimensions whose cells wrap around
    wraps: bool  # whether any does


class TileCoder:
    """Maps states to active cells, for a batch.

    Parameters
    ----------
    lower, upper
        The box covered, ``(d,)``.
    tiles
        Cells per dimension per tiling, ``(d,)``.
    tilings
        Number of tilings over all ``d`` dimensions.
    max_cells
        A tiling with more cells than this is hashed into ``max_cells`` weights
        (Albus's hashing: distant cells may share a weight).  Dense otherwise.
    periodic
        ``(d,)`` bool: dimensions whose cells wrap around (default none).
    groups
        Further tilings over subsets of the dimensions: ``[(dims, count), ...]``, ``count``
        tilings over the dimensions ``dims`` each (default none).
    full
        The first ``full`` dimensions are those the ``tilings`` cover (default all ``d``).

    Attributes
    ----------
    tilings
        ``T``, all the tilings: ``tilings`` plus those of the groups.
    dims
        ``(T, d)`` bool: the dimensions each tiling covers.
    blocks
        ``(T,)``: weights per tiling, ``prod(tiles + 1)`` over its dimensions, or
        ``max_cells`` hashed.
    size
        Number of weights of one CMAC, ``blocks.sum()``.
    """

    def __init__(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        tiles: np.ndarray,
        tilings: int,
        max_cells: int | None = None,
        periodic: np.ndarray | None = None,
        groups: list[tuple[tuple[int, ...], int]] | None = None,
        full: int | None = None,
    ) -> None:
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.tiles = np.asarray(tiles, dtype=np.int64)
        if not (self.lower < self.upper).all():
            raise ValueError("TileCoder: lower must be below upper in every dimension")
        self.dim = len(self.lower)
        self.periodic = (
            np.zeros(self.dim, dtype=np.bool_)
            if periodic is None
            else np.asarray(periodic, dtype=np.bool_)
        )
        self.inv_width = self.tiles / (self.upper - self.lower)
        dims, offsets = [], []
        self.full = self.dim if full is None else int(full)
        everything = tuple(range(self.full))
        for subset, count in [(everything, int(tilings)), *(groups or [])]:
            disp = 2 * np.arange(len(subset)) + 1  # 1, 3, 5, ... over the covered dimensions
            for t in range(count):
                dims.append(np.isin(np.arange(self.dim), subset))
                offset = np.zeros(self.dim)
                offset[list(subset)] = ((t * disp) % count) / count
                offsets.append(offset)
        self.dims, self.offsets = np.array(dims, dtype=np.bool_), np.array(offsets)
        self.tilings = len(self.dims)
        cells = np.where(self.dims, self.tiles + 1, 1)  # (T, d)
        self.strides = np.where(
            self.dims, np.cumprod(cells[:, ::-1], axis=1)[:, ::-1] // cells, 0
        ).astype(np.int64)
        self.cells = np.prod(cells, axis=1)  # (T,): cells of each tiling
        self.hashed_tilings = (
            self.cells > max_cells if max_cells is not None else np.zeros(self.tilings, bool)
        )
        self.blocks = np.where(self.hashed_tilings, max_cells or 0, self.cells).astype(np.int64)
        self.base = np.concatenate([[0], np.cumsum(self.blocks)[:-1]]).astype(np.int64)
        self.size = int(self.blocks.sum())

    @property
    def hashed(self) -> bool:
        """Whether any tiling is hashed."""
        return bool(self.hashed_tilings.any())

    @classmethod
    def for_arm(
        cls,
        lower: np.ndarray,
        upper: np.ndarray,
        config: CMACConfig,
        continuous: np.ndarray | None = None,
    ) -> TileCoder:
        """The coder of an arm's state ``[theta_1, dtheta_1, ...]`` from its joint limits;
        the angles of the joints ``continuous`` ``(n,)`` (without limits) are periodic, and
        ``config.groups`` adds tilings over subsets of the state.  With a ``tip`` group the
        inputs end with the tip's offset from the destination ``(ex, ey)``, covered by that
        group only."""
        n = len(lower)
        wrap = np.zeros(n, dtype=bool) if continuous is None else np.asarray(continuous, bool)
        v = config.velocity_range
        lo = np.stack([lower, np.full(n, -v)], axis=1).ravel()
        hi = np.stack([upper, np.full(n, v)], axis=1).ravel()
        tiles = np.tile([config.angle_tiles, config.velocity_tiles], n)
        periodic = np.stack([wrap, np.zeros(n, dtype=bool)], axis=1).ravel()
        parsed = parse_groups(config.groups)
        if any(name == "tip" for name, _ in parsed):
            r = config.tip_range
            lo, hi = np.append(lo, [-r, -r]), np.append(hi, [r, r])
            tiles = np.append(tiles, [config.tip_tiles] * 2)
            periodic = np.append(periodic, [False, False])
        groups = [(dims, count) for name, count in parsed for dims in subsets(name, n)]
        return cls(lo, hi, tiles, config.tilings, config.max_cells, periodic, groups, 2 * n)

    @property
    def tip_inputs(self) -> bool:
        """Whether the inputs end with the tip's offset from the destination (group ``tip``)."""
        return self.full < self.dim

    def indices(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Active cell of every tiling for a batch of states.

        Parameters
        ----------
        x
            States ``(B, d)``.
        out
            Optional ``(B, T)`` int64 array to fill.

        Returns
        -------
        numpy.ndarray
            ``(B, T)`` indices into a weight vector of length :attr:`size`.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"states must have shape (B, {self.dim}), got {x.shape}")
        if out is None:
            out = np.empty((x.shape[0], self.tilings), dtype=np.int64)
        tile_indices(x, self.coding(), out)
        return out

    def coding(self) -> Coding:
        """The coder as the kernels take it, its arrays shared, not copied."""
        return Coding(
            self.lower,
            self.inv_width,
            self.tiles,
            self.offsets,
            self.strides,
            self.base,
            self.blocks,
            self.hashed_tilings,
            self.periodic,
            bool(self.periodic.any()),
        )


@kernel(inline="always")
def tile_lane(x, b, coder, out):  # pragma: no cover
    """Active cells ``out[b]`` ``(T,)`` of the state ``x[b]``; ``coder`` is a :class:`Coding`."""
    lower, inv_width, tiles, offsets = coder.lower, coder.inv_width, coder.tiles, coder.offsets
    strides, base, blocks, hashed = coder.strides, coder.base, coder.blocks, coder.hashed
    periodic, wraps = coder.periodic, coder.wraps
    for t in range(offsets.shape[0]):
        cell = 0
        for k in range(x.shape[1]):
            if strides[t, k] == 0:  # a dimension this tiling ignores
                continue
            c = int(np.floor((x[b, k] - lower[k]) * inv_width[k] + offsets[t, k]))
            if wraps and periodic[k]:
                c = c % tiles[k]  # Python's modulo: in [0, tiles) for negative c too
            elif c < 0:
                c = 0
            elif c > tiles[k]:
                c = tiles[k]
            cell += c * strides[t, k]
        if hashed[t]:  # SplitMix64's finaliser of (cell, tiling), reduced to the block
            z = np.uint64(cell) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(t + 1)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            cell = int((z ^ (z >> np.uint64(31))) % np.uint64(blocks[t]))
        out[b, t] = base[t] + cell


@kernel
def tile_indices(x, coder, out):  # pragma: no cover
    """Numba kernel behind :meth:`TileCoder.indices`: :func:`tile_lane` for every lane."""
    for b in range(x.shape[0]):
        tile_lane(x, b, coder, out)
