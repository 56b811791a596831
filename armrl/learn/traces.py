"""The eligibility queue of section 3: the last ``K`` states (and actions) of a trial.

With ``lambda = 0.5`` the traces of Eq. 2, Eq. 4 and the Q-learning update decay fast,
so the paper keeps "a queue of 5 previous states (and actions for Q-POS and Q-TOR) and
update[s] the function values of these states or state-action pairs".  When a TD error
arrives, the entry ``k`` steps back is updated with weight ``lambda^k``: TD(lambda) with an
accumulating trace cut after ``K`` steps.  The queue is emptied when a trial ends.
"""

from __future__ import annotations

import numpy as np

from armrl.jit import kernel


class TraceQueue:
    """The queue of every lane: each entry's active cells and per-entry extras.

    Parameters
    ----------
    batch, length, tilings
        Lanes ``B``, entries ``K`` and tilings ``T``.
    extra, dtype
        Values kept per entry beside its cells, and their type (the AHC actor's
        eligibilities, or the Q learner's chosen actions).

    Attributes
    ----------
    idx
        ``(B, K, T)`` int64: the entries' active cells, newest first.
    extra
        ``(B, K, extra)``.
    length
        ``(B,)`` int64: entries in use.
    """

    def __init__(self, batch: int, length: int, tilings: int, extra: int, dtype) -> None:
        self.idx = np.zeros((batch, length, tilings), dtype=np.int64)
        self.extra = np.zeros((batch, length, extra), dtype=dtype)
        self.length = np.zeros(batch, dtype=np.int64)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by their names in saved agents."""
        return {"queue_idx": self.idx, "queue_extra": self.extra, "queue_len": self.length}

    @property
    def nbytes(self) -> int:
        """Bytes of one lane's queue."""
        return self.idx[0].nbytes + self.extra[0].nbytes + self.length[0:1].nbytes


@kernel(inline="always")
def push(queue_idx, queue_extra, queue_len, idx, b):  # pragma: no cover
    """Shift lane ``b``'s queue back by one entry (the oldest drops out), put the cells
    ``idx[b]`` in front and count it; the caller fills ``queue_extra[b, 0]``.

    Element by element, so that no temporary copies are made.
    """
    big_k, tilings = queue_idx.shape[1], queue_idx.shape[2]
    for k in range(big_k - 1, 0, -1):
        for t in range(tilings):
            queue_idx[b, k, t] = queue_idx[b, k - 1, t]
        for e in range(queue_extra.shape[2]):
            queue_extra[b, k, e] = queue_extra[b, k - 1, e]
    for t in range(tilings):
        queue_idx[b, 0, t] = idx[b, t]
    queue_len[b] = min(queue_len[b] + 1, big_k)
