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

The weight table is dense (``T * prod(tiles + 1)`` weights) unless a tiling has more
than ``max_cells`` cells (arms of three or more links), which are then hashed into
``max_cells`` weights; either way the indices are deterministic.  The learners hold
their CMACs' weights (:mod:`armrl.learn.ahc`, :mod:`armrl.learn.qlearning`) and use
:func:`tile_lane` inside their kernels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from armrl.config import field
from armrl.jit import kernel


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


class Coding(NamedTuple):
    """A :class:`TileCoder` as the kernels take it (:func:`tile_lane`)."""

    lower: np.ndarray  # (d,) float64: the box's lower corner
    inv_width: np.ndarray  # (d,) float64: cells per unit of each dimension
    tiles: np.ndarray  # (d,) int64: cells per dimension per tiling
    offsets: np.ndarray  # (T, d) float64: each tiling's shift, in cells
    strides: np.ndarray  # (d,) int64: of the dense cell index
    per_tiling: int  # weights per tiling
    hashed: bool  # cells hashed into ``per_tiling`` weights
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
        Number of tilings ``T``.
    max_cells
        A tiling with more cells than this is hashed into ``max_cells`` weights
        (Albus's hashing: distant cells may share a weight).  Dense otherwise.
    periodic
        ``(d,)`` bool: dimensions whose cells wrap around (default none).

    Attributes
    ----------
    size
        Number of weights of one CMAC: ``T * prod(tiles + 1)``, or ``T * max_cells`` hashed.
    """

    def __init__(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        tiles: np.ndarray,
        tilings: int,
        max_cells: int | None = None,
        periodic: np.ndarray | None = None,
    ) -> None:
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.tiles = np.asarray(tiles, dtype=np.int64)
        if not (self.lower < self.upper).all():
            raise ValueError("TileCoder: lower must be below upper in every dimension")
        self.tilings, self.dim = int(tilings), len(self.lower)
        self.periodic = (
            np.zeros(self.dim, dtype=np.bool_)
            if periodic is None
            else np.asarray(periodic, dtype=np.bool_)
        )
        self.inv_width = self.tiles / (self.upper - self.lower)
        cells = self.tiles + 1
        self.strides = np.concatenate([np.cumprod(cells[::-1])[::-1][1:], [1]]).astype(np.int64)
        self.cells = int(np.prod(cells))
        self.hashed = max_cells is not None and self.cells > max_cells
        self.per_tiling = int(max_cells) if self.hashed else self.cells
        self.size = self.tilings * self.per_tiling
        disp = 2 * np.arange(self.dim) + 1
        self.offsets = (
            (np.arange(self.tilings)[:, None] * disp[None, :]) % self.tilings
        ) / self.tilings

    @classmethod
    def for_arm(
        cls,
        lower: np.ndarray,
        upper: np.ndarray,
        config: CMACConfig,
        continuous: np.ndarray | None = None,
    ) -> TileCoder:
        """The coder of an arm's state ``[theta_1, dtheta_1, ...]`` from its joint limits;
        the angles of the joints ``continuous`` ``(n,)`` (without limits) are periodic."""
        n = len(lower)
        wrap = np.zeros(n, dtype=bool) if continuous is None else np.asarray(continuous, bool)
        v = config.velocity_range
        lo = np.stack([lower, np.full(n, -v)], axis=1).ravel()
        hi = np.stack([upper, np.full(n, v)], axis=1).ravel()
        tiles = np.tile([config.angle_tiles, config.velocity_tiles], n)
        periodic = np.stack([wrap, np.zeros(n, dtype=bool)], axis=1).ravel()
        return cls(lo, hi, tiles, config.tilings, config.max_cells, periodic)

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
            self.per_tiling,
            self.hashed,
            self.periodic,
            bool(self.periodic.any()),
        )


@kernel(inline="always")
def tile_lane(x, b, coder, out):  # pragma: no cover
    """Active cells ``out[b]`` ``(T,)`` of the state ``x[b]``; ``coder`` is a :class:`Coding`."""
    lower, inv_width, tiles, offsets = coder.lower, coder.inv_width, coder.tiles, coder.offsets
    strides, per_tiling, hashed = coder.strides, coder.per_tiling, coder.hashed
    periodic, wraps = coder.periodic, coder.wraps
    for t in range(offsets.shape[0]):
        cell = 0
        for k in range(x.shape[1]):
            c = int(np.floor((x[b, k] - lower[k]) * inv_width[k] + offsets[t, k]))
            if wraps and periodic[k]:
                c = c % tiles[k]  # Python's modulo: in [0, tiles) for negative c too
            elif c < 0:
                c = 0
            elif c > tiles[k]:
                c = tiles[k]
            cell += c * strides[k]
        if hashed:  # SplitMix64's finaliser of (cell, tiling), reduced to the table
            z = np.uint64(cell) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(t + 1)
            z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
            z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
            cell = int((z ^ (z >> np.uint64(31))) % np.uint64(per_tiling))
        out[b, t] = t * per_tiling + cell


@kernel
def tile_indices(x, coder, out):  # pragma: no cover
    """Numba kernel behind :meth:`TileCoder.indices`: :func:`tile_lane` for every lane."""
    for b in range(x.shape[0]):
        tile_lane(x, b, coder, out)
