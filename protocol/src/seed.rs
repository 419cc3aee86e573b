//! Named seed streams.
//!
//! One `u64` mission seed drives everything random. Each consumer draws from its own ChaCha8
//! stream of that seed, so the map is the same on the core and in the world (the core never
//! draws survivors) and adding a draw in one place never shifts another's sequence. ChaCha8 is
//! named rather than `StdRng` because `StdRng`'s algorithm may change between rand releases.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The independent random streams of a mission.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Drawing a training scenario's ranged values.
    ScenarioDraw = 1,
    /// Obstacle placement.
    Map = 2,
    /// Survivor placement (ground truth; only the world uses it).
    Survivors = 3,
    /// Detection and false-alarm draws of scans.
    Sensing = 4,
    /// Baseline and learned policies' own randomness.
    Policy = 5,
    /// Learner initialisation and exploration.
    Learner = 6,
    /// Injected link loss.
    Link = 7,
    /// Drawing a training scenario's ranged `[truth]` values (only the world's crate).
    TruthDraw = 8,
}

/// The generator for `stream` of `seed`.
pub fn rng(seed: u64, stream: Stream) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream as u64);
    rng
}

/// A sub-seed for the `index`-th member of something (agent, run), via SplitMix64 so that
/// neighbouring indices give unrelated seeds.
pub fn derive(seed: u64, index: u64) -> u64 {
    let mut z = seed ^ index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_independent_and_repeatable() {
        let a: u64 = rng(7, Stream::Map).random();
        let b: u64 = rng(7, Stream::Survivors).random();
        assert_ne!(a, b);
        assert_eq!(a, rng(7, Stream::Map).random::<u64>());
        assert_ne!(derive(1, 0), derive(1, 1));
    }
}
