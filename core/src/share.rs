//! Results handed between the workers of a spread run (`flow run --workers`): a node's
//! partial results ([`crate::plugin::Node::partial`]) and a worker's share of the run.
//!
//! The encoding is bincode, which timely already uses for what it exchanges: compact,
//! and floating-point values (NaN included) come back bit for bit, so the merged
//! summary equals the single-process one.

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Encodes a value for another worker.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, String> {
    bincode::serialize(value).map_err(|e| format!("cannot encode results for worker 0: {e}"))
}

/// Decodes what [`encode`] made.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    bincode::deserialize(bytes).map_err(|e| format!("cannot decode another worker's results: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_come_back_bit_for_bit() {
        let v = vec![
            (3usize, f64::NAN),
            (1, 0.1 + 0.2),
            (2, -0.0),
            (4, f64::INFINITY),
        ];
        let back: Vec<(usize, f64)> = decode(&encode(&v).unwrap()).unwrap();
        assert_eq!(v.len(), back.len());
        for (a, b) in v.iter().zip(&back) {
            assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()));
        }
        assert!(decode::<Vec<(usize, f64)>>(&[1, 2, 3]).is_err());
    }
}
