//! Seeded randomness: every random choice of a run comes from the config's seed and a stream
//! naming what it is for (frame, purpose, iteration), so a run is reproducible and one choice
//! does not shift another's draws.

use rodyn_field::SplitMix64;

/// What a stream of random numbers is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// Pixels drawn for tracking a frame.
    TrackRays = 1,
    /// Jitter of a tracking iteration.
    TrackJitter = 2,
    /// Rays drawn for a mapping iteration.
    MapRays = 3,
    /// Jitter of a mapping iteration.
    MapJitter = 4,
    /// Smoothness lattice of a mapping iteration.
    Lattice = 5,
    /// Pixels stored for a keyframe.
    Keyframe = 6,
}

/// The stream of `purpose` at `frame`, iteration `iteration`.
pub fn stream(purpose: Purpose, frame: usize, iteration: usize) -> u64 {
    ((purpose as u64) << 56) ^ ((frame as u64) << 20) ^ iteration as u64
}

/// A seeded generator.
#[derive(Clone, Debug)]
pub struct Rng(SplitMix64);

impl Rng {
    /// Stream `stream` of `seed`.
    pub fn new(seed: u64, stream: u64) -> Self {
        Self(SplitMix64::new(seed, stream))
    }

    /// The generator for `purpose` at `frame`, iteration `iteration`.
    pub fn for_(seed: u64, purpose: Purpose, frame: usize, iteration: usize) -> Self {
        Self::new(seed, stream(purpose, frame, iteration))
    }

    /// Next 64 bits (e.g. a seed for the engine's jitter).
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `0..n` (`n >= 1`; Lemire's multiply-shift, bias < n / 2^64).
    pub fn below(&mut self, n: usize) -> usize {
        ((self.0.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Shuffles `v` (Fisher-Yates).
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}
