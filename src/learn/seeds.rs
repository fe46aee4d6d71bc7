//! Seeds for independent random streams, so every run can be reproduced bit for bit.

/// The golden-ratio increment of SplitMix64: successive multiples are well spread.
pub const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64's output function: a bijection of `u64` that spreads nearby inputs (a counter,
/// a seed plus an index) over the whole range.
pub fn scramble(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scrambling_is_splitmix64() {
        // The first outputs of SplitMix64 seeded with 0 (Vigna's reference implementation).
        assert_eq!(scramble(GOLDEN), 0xE220_A839_7B1D_CDAF);
        assert_eq!(scramble(GOLDEN.wrapping_mul(2)), 0x6E78_9E6A_A1B9_65F4);
    }
}
