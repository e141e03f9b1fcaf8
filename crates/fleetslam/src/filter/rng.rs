//! Seeded random streams. Every draw of a filter step comes from a stream keyed by
//! (seed, step, particle), so results do not depend on thread scheduling.

use rand_pcg::Pcg64Mcg;

/// SplitMix64's finaliser: a good 64-bit mix.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The stream for one (seed, step, lane); lane is a particle index or a named use.
pub fn stream(seed: u64, step: u64, lane: u64) -> Pcg64Mcg {
    let a = mix64(mix64(mix64(seed) ^ step) ^ lane);
    let b = mix64(a ^ 0xD1B5_4A32_D192_ED03);
    Pcg64Mcg::new(((a as u128) << 64 | b as u128) | 1)
}

/// Lane used by the resampler.
pub const RESAMPLE_LANE: u64 = u64::MAX;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: u64 = stream(1, 2, 3).gen();
        let b: u64 = stream(1, 2, 3).gen();
        let c: u64 = stream(1, 2, 4).gen();
        let d: u64 = stream(1, 3, 3).gen();
        let e: u64 = stream(2, 2, 3).gen();
        assert_eq!(a, b);
        assert!(a != c && a != d && a != e && c != d);
    }

    #[test]
    fn adjacent_lanes_differ() {
        // Guard against accidental correlation between adjacent lanes.
        let x: Vec<u64> = (0..100).map(|l| stream(0, 0, l).gen()).collect();
        let mut y = x.clone();
        y.sort();
        y.dedup();
        assert_eq!(y.len(), 100);
    }
}
