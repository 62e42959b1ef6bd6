"""The run's random streams (docs/wire-protocol.md, "The random streams").

A slot's numbers depend only on where they sit in the run: ``stream(seed, path)`` mixes the
seed and the path with SplitMix64 into the 128-bit state and stream of a PCG64 (XSL-RR
128/64, as Rust's ``rand_pcg::Pcg64::new(state, stream)``). numpy's PCG64 cannot be seeded
with a state and a stream this way, so the 128-bit LCG is written out here, in Python
integers: a few hundred nanoseconds a draw, which the environments' own work dwarfs.
"""

MASK64 = (1 << 64) - 1
MASK128 = (1 << 128) - 1
MULTIPLIER = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645
TWO_TO_MINUS_53 = 1.0 / 9_007_199_254_740_992.0


def mix(z: int) -> int:
    """SplitMix64's finaliser, on wrapping u64 arithmetic."""
    z = (z + 0x9E3779B97F4A7C15) & MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


class Stream:
    """PCG64 (XSL-RR 128/64) with rand_pcg's seeding, and the draws the actors use."""

    __slots__ = ("state", "increment")

    def __init__(self, state: int, stream_id: int):
        self.increment = ((stream_id << 1) | 1) & MASK128
        self.state = (state + self.increment) & MASK128
        self._step()

    def _step(self) -> None:
        self.state = (self.state * MULTIPLIER + self.increment) & MASK128

    def next_u64(self) -> int:
        self._step()
        s = self.state
        rot = s >> 122
        xsl = ((s >> 64) ^ s) & MASK64
        return ((xsl >> rot) | (xsl << (64 - rot))) & MASK64 if rot else xsl

    def next_u32(self) -> int:
        """The low half of one 64-bit output."""
        return self.next_u64() & 0xFFFF_FFFF

    def unit(self) -> float:
        """Uniform in [0, 1) on the 2^-53 grid."""
        return (self.next_u64() >> 11) * TWO_TO_MINUS_53

    def below(self, n: int) -> int:
        """Uniform in 0..n by Lemire's method on 32-bit draws."""
        if n <= 0:
            raise ValueError("below(n) needs n >= 1")
        m = self.next_u32() * n
        low = m & 0xFFFF_FFFF
        if low < n:
            reject_under = ((1 << 32) - n) % n
            while low < reject_under:
                m = self.next_u32() * n
                low = m & 0xFFFF_FFFF
        return m >> 32

    def chance(self, p: float) -> bool:
        """True with probability p: ``next_u64 < floor(p 2^64)``; one draw whatever p."""
        if p >= 1.0:
            self.next_u64()
            return True
        threshold = 0 if (p != p or p <= 0.0) else int(p * 18_446_744_073_709_551_616.0)
        return self.next_u64() < threshold

    def action(self, probs) -> int:
        """An action by the inverse CDF of ``probs`` at one :meth:`unit` draw (the last
        action with mass when rounding leaves the sum short of it)."""
        u = self.unit()
        cumulative = 0.0
        for a, p in enumerate(probs):
            cumulative += float(p)
            if u < cumulative:
                return a
        for a in range(len(probs) - 1, -1, -1):
            if probs[a] > 0.0:
                return a
        return 0


def stream(seed: int, path) -> Stream:
    """The stream at ``path`` of run ``seed`` (e.g. ``[iteration, slot, copy, purpose]``)."""
    h = mix((seed ^ 0x636F70735F726E67) & MASK64)
    for p in path:
        h = mix(h ^ mix(p & MASK64))
    h = mix(h ^ len(path))
    w = [mix(h ^ k) for k in (1, 2, 3, 4)]
    return Stream((w[0] << 64) | w[1], (w[2] << 64) | w[3])
