"""The run's random streams for many copies at once, in numpy: stream k of a
:class:`VecStream` is ``stream(seed, paths[k])`` (:mod:`cops_actor.streams`), value for
value, and a draw takes one value from each stream it names and leaves the others where
they are.

PCG64's 128-bit state is two uint64 arrays (numpy has no 128-bit integers): products are
put together from 32-bit halves, with the carries written out (numpy's uint64 arithmetic
wraps, which is what the LCG wants), and each stream computes its next outputs ahead in one
pass, so that a draw is an index into them.
"""

import numpy as np

from .streams import MULTIPLIER, stream

_M32 = np.uint64(0xFFFF_FFFF)
_S32, _S11, _S58, _S63 = np.uint64(32), np.uint64(11), np.uint64(58), np.uint64(63)
_TWO_TO_MINUS_53 = 1.0 / 9_007_199_254_740_992.0
_MASK64 = (1 << 64) - 1
_MASK128 = (1 << 128) - 1

# Outputs each stream computes ahead. Its state k steps on is A_k s + B_k inc (mod 2^128),
# with A_k = MULTIPLIER^k and B_k = 1 + MULTIPLIER + ... + MULTIPLIER^(k-1): K of them come
# out of one vectorised pass, where one LCG step at a time would cost a pass per draw.
AHEAD = 64


def _powers():
    a, b = [], []
    ak, bk = 1, 0
    for _ in range(AHEAD):
        bk = (bk + ak) & _MASK128
        ak = (ak * MULTIPLIER) & _MASK128
        a.append(ak)
        b.append(bk)
    split = lambda xs: (np.array([x >> 64 for x in xs], dtype=np.uint64),
                        np.array([x & _MASK64 for x in xs], dtype=np.uint64))
    return split(a), split(b)


(_A_HI, _A_LO), (_B_HI, _B_LO) = _powers()


def _mul128(ah, al, bh, bl):
    """``(ah 2^64 + al) (bh 2^64 + bl) mod 2^128`` as (high, low), elementwise."""
    a0, a1 = al & _M32, al >> _S32
    b0, b1 = bl & _M32, bl >> _S32
    p00, p01 = a0 * b0, a0 * b1
    p10, p11 = a1 * b0, a1 * b1
    mid = (p00 >> _S32) + (p01 & _M32) + (p10 & _M32)
    low = (mid << _S32) | (p00 & _M32)
    high = p11 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32)
    return high + ah * bl + al * bh, low


class VecStream:
    """PCG64 streams, one per copy, drawn from together."""

    __slots__ = ("hi", "lo", "inc_hi", "inc_lo", "ahead", "used")

    def __init__(self, seed: int, paths):
        streams = [stream(seed, p) for p in paths]
        self.hi = np.array([s.state >> 64 for s in streams], dtype=np.uint64)
        self.lo = np.array([s.state & _MASK64 for s in streams], dtype=np.uint64)
        self.inc_hi = np.array([s.increment >> 64 for s in streams], dtype=np.uint64)
        self.inc_lo = np.array([s.increment & _MASK64 for s in streams], dtype=np.uint64)
        # The next AHEAD outputs of each stream; `used` of them are drawn.
        self.ahead = np.zeros((len(streams), AHEAD), dtype=np.uint64)
        self.used = np.full(len(streams), AHEAD, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.lo)

    def _refill(self, copies) -> None:
        """Computes the next AHEAD outputs of the streams ``copies``."""
        col = lambda v: v[copies][:, None]
        hi, lo = _mul128(_A_HI, _A_LO, col(self.hi), col(self.lo))
        bh, bl = _mul128(_B_HI, _B_LO, col(self.inc_hi), col(self.inc_lo))
        lo2 = lo + bl
        hi = hi + bh + (lo2 < lo).astype(np.uint64)
        rot = hi >> _S58
        xsl = hi ^ lo2
        # A rotation by 0 ORs xsl with itself; shifts stay below 64.
        self.ahead[copies] = (xsl >> rot) | (xsl << ((np.uint64(64) - rot) & _S63))
        self.hi[copies], self.lo[copies] = hi[:, -1], lo2[:, -1]
        self.used[copies] = 0

    def next_u64(self, copies) -> np.ndarray:
        """One 64-bit output from each stream in ``copies`` (an index array without repeats),
        in its order."""
        copies = np.asarray(copies, dtype=np.int64)
        used = self.used[copies]
        empty = used == AHEAD
        if empty.any():
            self._refill(copies[empty])
            used = self.used[copies]
        self.used[copies] = used + 1
        return self.ahead[copies, used]

    def unit(self, copies) -> np.ndarray:
        """Uniform in [0, 1) on the 2^-53 grid."""
        return (self.next_u64(copies) >> _S11).astype(np.float64) * _TWO_TO_MINUS_53

    def below(self, n: int, copies) -> np.ndarray:
        """Uniform in 0..n by Lemire's method on 32-bit draws; a rejected draw is drawn again
        from the same stream."""
        if n <= 0:
            raise ValueError("below(n) needs n >= 1")
        copies = np.asarray(copies)
        big_n = np.uint64(n)
        m = (self.next_u64(copies) & _M32) * big_n
        reject_under = np.uint64(((1 << 32) - n) % n)
        again = np.flatnonzero((m & _M32) < reject_under)
        while len(again):
            m[again] = (self.next_u64(copies[again]) & _M32) * big_n
            again = again[(m[again] & _M32) < reject_under]
        return (m >> _S32).astype(np.int64)

    def chance(self, p: float, copies) -> np.ndarray:
        """True with probability p (``next_u64 < floor(p 2^64)``), one draw whatever p."""
        u = self.next_u64(copies)
        if p >= 1.0:
            return np.ones(len(u), dtype=bool)
        if p != p or p <= 0.0:
            return np.zeros(len(u), dtype=bool)
        return u < np.uint64(int(p * 18_446_744_073_709_551_616.0))

    def actions(self, probs: np.ndarray, copies) -> np.ndarray:
        """An action per copy by the inverse CDF of its row of ``probs`` at one :meth:`unit`
        draw, summed left to right as the scalar draw sums (the last action with mass when
        rounding leaves the sum short)."""
        u = self.unit(copies)
        below = u[:, None] < np.cumsum(probs, axis=1)
        picked = below.argmax(axis=1)
        short = ~below.any(axis=1)
        if short.any():
            mass = probs[short] > 0.0
            last = probs.shape[1] - 1 - mass[:, ::-1].argmax(axis=1)
            picked[short] = np.where(mass.any(axis=1), last, 0)
        return picked
