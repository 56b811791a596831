"""Per-lane random streams (SplitMix64), so that each lane's draws depend only on its
own state and never on the other lanes: the Gaussian actor's deviates (Eq. 3) and the
Boltzmann choices (Eq. 6) are drawn from them inside the kernels."""

from __future__ import annotations

import numpy as np

from armrl.jit import kernel


def seed_streams(seeds: np.ndarray) -> np.ndarray:
    """States ``(B,)`` uint64 of independent SplitMix64 streams, one per seed.

    The seed is hashed into the starting state by the SplitMix64 output function (twice; a
    bijection, so distinct seeds give distinct streams).  A state linear in the seed would not
    do: the stream of seed ``s + 1`` would be that of seed ``s`` shifted by one draw.
    """
    state = np.array(seeds, dtype=np.uint64).reshape(-1)
    for _ in range(2):
        state = next_u64(state)
    return state


def next_u64(state: np.ndarray) -> np.ndarray:
    """The next value of every stream ``(B,)``, advancing them."""
    out = np.empty(state.shape, dtype=np.uint64)
    _splitmix_fill(state, out)
    return out


@kernel
def _splitmix_fill(state, out):  # pragma: no cover
    """``out[b]``: the next value of lane ``b``'s stream."""
    for b in range(state.shape[0]):
        out[b] = splitmix64(state, b)


@kernel(inline="always")
def splitmix64(state, b):  # pragma: no cover
    """Advance lane ``b``'s SplitMix64 stream and return the next 64-bit value."""
    state[b] = state[b] + np.uint64(0x9E3779B97F4A7C15)
    z = state[b]
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@kernel(inline="always")
def uniform(state, b):  # pragma: no cover
    """A float in [0, 1) from lane ``b``'s stream (53 random bits)."""
    return (splitmix64(state, b) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel(inline="always")
def normal(state, b):  # pragma: no cover
    """A standard normal deviate from lane ``b``'s stream (Box-Muller)."""
    u1 = 1.0 - uniform(state, b)
    u2 = uniform(state, b)
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
