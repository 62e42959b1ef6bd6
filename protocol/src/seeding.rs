//! Random streams derived from a path of integers.
//!
//! Determinism across actor counts (docs/design.md Section 4) rests on one rule: the random
//! numbers an environment copy consumes depend only on *where* it sits in the run, the path
//! `(run_seed, iteration, slot, copy, purpose)`, never on which process or thread steps it.
//! [`stream_rng`] turns such a path into an independent PCG64 stream.

use rand_pcg::Pcg64;

/// The generator every simulator and sampler uses: PCG64 (XSL-RR 128/64), value-stable
/// across platforms and `rand_pcg` releases.
pub type StreamRng = Pcg64;

/// One round of SplitMix64, a bijective mixer with good avalanche; used only to spread
/// structured seeds (small consecutive integers) over the generator's state space.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The stream at `path` below `seed`. Different paths give unrelated streams; the same path
/// always gives the same one.
pub fn stream_rng(seed: u64, path: &[u64]) -> StreamRng {
    // Chain the mixer over the path so that every element (and the path length) affects all
    // output words; then draw four words for the 128-bit state and the 128-bit stream.
    let mut h = splitmix64(seed ^ 0x636f_7073_5f72_6e67);
    for &p in path {
        h = splitmix64(h ^ splitmix64(p));
    }
    h = splitmix64(h ^ path.len() as u64);
    let w0 = splitmix64(h ^ 1);
    let w1 = splitmix64(h ^ 2);
    let w2 = splitmix64(h ^ 3);
    let w3 = splitmix64(h ^ 4);
    let state = (u128::from(w0) << 64) | u128::from(w1);
    let stream = (u128::from(w2) << 64) | u128::from(w3);
    Pcg64::new(state, stream)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::Rng;

    #[test]
    fn the_same_path_gives_the_same_stream() {
        let mut a = stream_rng(7, &[1, 2, 3]);
        let mut b = stream_rng(7, &[1, 2, 3]);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn neighbouring_paths_give_different_streams() {
        let first = |seed, path: &[u64]| stream_rng(seed, path).next_u64();
        let base = first(7, &[1, 2, 3]);
        assert_ne!(base, first(8, &[1, 2, 3]));
        assert_ne!(base, first(7, &[1, 2, 4]));
        assert_ne!(base, first(7, &[2, 1, 3]));
        assert_ne!(base, first(7, &[1, 2, 3, 0]));
        assert_ne!(first(7, &[]), first(7, &[0]));
    }

    #[test]
    fn streams_are_value_stable() {
        // Pinned outputs: if this fails, every recorded run would change its numbers.
        let mut rng = stream_rng(42, &[0, 1, 2]);
        let got = [rng.next_u64(), rng.next_u64()];
        assert_eq!(got, PINNED, "stream derivation changed: {got:#x?}");
    }

    const PINNED: [u64; 2] = [0xdcd2_bf45_f0bb_1337, 0x210e_b877_dd60_c306];
}
