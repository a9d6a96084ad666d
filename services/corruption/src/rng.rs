//! Counter-based randomness: every draw is a pure function of where it is made.
//!
//! A corruption never holds a generator between frames. Instead it asks a [`DrawKey`] — the
//! run's seed, the episode, the step and the camera — for a fresh [`Stream`], salted by the
//! corruption's name. Replaying a frame therefore needs nothing but its key, frames can be
//! corrupted in any order (or in parallel, or one at a time from the CLI) with the same result,
//! and two corruptions in one spec never share draws.
//!
//! Two kinds of stream separate what lives on the lens from what lives in the signal:
//! [`DrawKey::per_episode`] ignores the step, so a water drop or a dead pixel sits at the same
//! place for a whole episode; [`DrawKey::per_step`] includes it, so noise and scan lines are
//! drawn afresh every frame. Each corruption says which it is in its own module, as a
//! [`Draws`] constant (`DRAWS`), and the dispatch asks [`DrawKey::stream`] for that kind.
//!
//! The mixer is SplitMix64 (Steele, Lea & Flood, 2014): cheap, stateless to seed, and good enough
//! for image artifacts. It is not for anything that must resist an adversary.

/// Which frames share a corruption's draws. Every corruption module declares one as `DRAWS`,
/// next to what it models, and gets its stream through [`DrawKey::stream`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Draws {
    /// Once per episode and camera (the step is left out): what sits on the lens or the sensor.
    PerEpisode,
    /// Afresh at every step: what happens to the signal of one exposure.
    PerStep,
    /// No draws: the same on every frame of every run (a fixed function of the image).
    Never,
}

/// Where a frame sits in a run: everything its draws may depend on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DrawKey {
    pub seed: u64,
    pub episode: u64,
    pub step: u64,
    /// The camera name, hashed with [`hash_name`].
    pub camera: u64,
}

impl DrawKey {
    pub fn new(seed: u64, episode: u64, step: u64, camera: &str) -> Self {
        Self {
            seed,
            episode,
            step,
            camera: hash_name(camera),
        }
    }

    /// A stream fixed for the whole episode on this camera (lens and sensor artifacts).
    pub fn per_episode(&self, salt: u64) -> Stream {
        Stream::from_words(&[self.seed, self.episode, self.camera, salt, EPISODE_DOMAIN])
    }

    /// A stream fresh at every step (signal artifacts: noise, scan lines, compression).
    pub fn per_step(&self, salt: u64) -> Stream {
        Stream::from_words(&[self.seed, self.episode, self.step, self.camera, salt])
    }

    /// The stream of a corruption that draws as `draws`. [`Draws::Never`] gets a stream of its
    /// salt alone, so even a corruption that drew from it would be what it promises: the same
    /// on every frame, episode, camera and seed.
    pub fn stream(&self, draws: Draws, salt: u64) -> Stream {
        match draws {
            Draws::PerEpisode => self.per_episode(salt),
            Draws::PerStep => self.per_step(salt),
            Draws::Never => Stream::from_words(&[salt, NEVER_DOMAIN]),
        }
    }
}

/// Keeps a per-episode stream from ever equalling a per-step one whose step happens to collide.
const EPISODE_DOMAIN: u64 = 0x6570_6973_6f64_6521;
/// The same for the streams of corruptions that never draw.
const NEVER_DOMAIN: u64 = 0x6e65_7665_7221_2121;

/// FNV-1a of a name: stable across runs, platforms and Rust versions (unlike `DefaultHasher`).
pub fn hash_name(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |hash, byte| {
        (hash ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// SplitMix64's finaliser: a bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// A SplitMix64 sequence. Cheap to create, so corruptions make one per purpose.
#[derive(Debug, Clone)]
pub struct Stream {
    state: u64,
}

impl Stream {
    /// Folds the words into one state; order matters, so (1, 2) and (2, 1) differ.
    pub fn from_words(words: &[u64]) -> Self {
        let state = words
            .iter()
            .fold(0x243f_6a88_85a3_08d3, |acc, &word| mix(acc ^ mix(word)));
        Self { state }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [low, high).
    pub fn range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.unit()
    }

    /// Uniform integer in [0, bound), `bound > 0`. Lemire's multiply-shift; its bias (below
    /// 2^-32 for image-sized bounds) is irrelevant here.
    pub fn below(&mut self, bound: usize) -> usize {
        ((u128::from(self.next_u64()) * bound as u128) >> 64) as usize
    }

    /// Two independent standard normal values (Box–Muller), for callers that consume pairs.
    pub fn normal_pair(&mut self) -> (f64, f64) {
        // 1 - unit() is in (0, 1], so the logarithm is finite.
        let radius = (-2.0 * (1.0 - self.unit()).ln()).sqrt();
        let angle = std::f64::consts::TAU * self.unit();
        (radius * angle.cos(), radius * angle.sin())
    }

    /// Chooses exactly `count` distinct indices of `0..len` (partial Fisher–Yates), in `pool`,
    /// which is reused between frames so the choice allocates nothing once warm.
    pub fn choose_exact<'a>(
        &mut self,
        len: usize,
        count: usize,
        pool: &'a mut Vec<usize>,
    ) -> &'a [usize] {
        let count = count.min(len);
        pool.clear();
        pool.extend(0..len);
        for i in 0..count {
            let j = i + self.below(len - i);
            pool.swap(i, j);
        }
        &pool[..count]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_key_gives_the_same_stream() {
        let key = DrawKey::new(7, 1, 2, "agentview");
        let a: Vec<u64> = (0..4).map(|_| key.per_step(9).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
    }

    #[test]
    fn every_field_of_the_key_changes_per_step_draws() {
        let base = DrawKey::new(7, 1, 2, "agentview");
        let first = |key: DrawKey| key.per_step(9).next_u64();
        for other in [
            DrawKey { seed: 8, ..base },
            DrawKey { episode: 2, ..base },
            DrawKey { step: 3, ..base },
            DrawKey::new(7, 1, 2, "wrist"),
        ] {
            assert_ne!(first(base), first(other), "{other:?}");
        }
        assert_ne!(base.per_step(9).next_u64(), base.per_step(10).next_u64());
    }

    #[test]
    fn per_episode_draws_ignore_the_step_only() {
        let base = DrawKey::new(7, 1, 2, "agentview");
        let first = |key: DrawKey| key.per_episode(9).next_u64();
        assert_eq!(first(base), first(DrawKey { step: 500, ..base }));
        assert_ne!(first(base), first(DrawKey { episode: 2, ..base }));
        assert_ne!(first(base), first(DrawKey { seed: 8, ..base }));
    }

    #[test]
    fn stream_picks_the_kind_of_key_the_corruption_declares() {
        let base = DrawKey::new(7, 1, 2, "agentview");
        let first = |key: DrawKey, draws| key.stream(draws, 9).next_u64();
        assert_eq!(first(base, Draws::PerStep), base.per_step(9).next_u64());
        assert_eq!(
            first(base, Draws::PerEpisode),
            base.per_episode(9).next_u64()
        );
        let elsewhere = DrawKey::new(8, 5, 40, "wrist");
        assert_eq!(first(base, Draws::Never), first(elsewhere, Draws::Never));
        assert_ne!(
            first(base, Draws::Never),
            base.stream(Draws::Never, 10).next_u64()
        );
    }

    #[test]
    fn unit_draws_stay_in_range_and_look_uniform() {
        let mut stream = Stream::from_words(&[1]);
        let draws: Vec<f64> = (0..100_000).map(|_| stream.unit()).collect();
        assert!(draws.iter().all(|&u| (0.0..1.0).contains(&u)));
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean - 0.5).abs() < 0.005, "mean {mean}");
    }

    #[test]
    fn normal_pairs_have_unit_variance() {
        let mut stream = Stream::from_words(&[2]);
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        let n = 50_000;
        for _ in 0..n {
            let (a, b) = stream.normal_pair();
            sum += a + b;
            sum_sq += a * a + b * b;
        }
        let mean = sum / (2 * n) as f64;
        let var = sum_sq / (2 * n) as f64 - mean * mean;
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
    }

    #[test]
    fn choose_exact_picks_distinct_indices() {
        let mut pool = Vec::new();
        let mut stream = Stream::from_words(&[3]);
        let mut chosen = stream.choose_exact(100, 37, &mut pool).to_vec();
        chosen.sort_unstable();
        chosen.dedup();
        assert_eq!(chosen.len(), 37);
        assert!(chosen.iter().all(|&i| i < 100));
    }
}
