//! Seeds: every random choice derives from (graph seed, node id, frame index),
//! never from a thread's order.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64's finaliser: a cheap, well-mixing bijection on `u64`.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of a node: stable across runs, builds and platforms.
pub fn node_seed(graph_seed: u64, node_id: &str) -> u64 {
    // FNV-1a over the id, then mixed with the graph seed.
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in node_id.as_bytes() {
        h = (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01B3);
    }
    mix(graph_seed ^ mix(h))
}

/// The seed of one node on one frame.
pub fn frame_seed(graph_seed: u64, node_id: &str, frame: usize) -> u64 {
    mix(node_seed(graph_seed, node_id) ^ mix(frame as u64))
}

/// A reproducible random generator (ChaCha8: the same stream on every platform).
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `frame_seed(7, "objects", 12)` as first computed; graphs' results depend on it.
    const PINNED: u64 = 13_966_967_855_752_011_194;

    #[test]
    fn seeds_differ_by_node_and_frame_and_are_stable() {
        assert_ne!(frame_seed(7, "a", 0), frame_seed(7, "b", 0));
        assert_ne!(frame_seed(7, "a", 0), frame_seed(7, "a", 1));
        assert_ne!(frame_seed(7, "a", 0), frame_seed(8, "a", 0));
        assert_eq!(frame_seed(7, "a", 3), frame_seed(7, "a", 3));
        // Pinned so that a change of derivation (which changes every result) is noticed.
        assert_eq!(frame_seed(7, "objects", 12), PINNED);
    }
}
