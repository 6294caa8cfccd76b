//! Parameter vectors as little-endian f32 bytes.

/// A packed byte buffer that does not hold the expected number of f32 values.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("packed parameters hold {got_bytes} bytes, expected {expected_values} f32 values ({} bytes)", expected_values * 4)]
pub struct PackingError {
    /// Bytes received.
    pub got_bytes: usize,
    /// Values expected.
    pub expected_values: usize,
}

/// Appends `values` to `out` as little-endian f32 bytes.
pub fn pack_f32(values: &[f32], out: &mut Vec<u8>) {
    // Sized once, then filled in place: a tight loop the compiler vectorises (extending
    // four bytes at a time checked the capacity for every value).
    let start = out.len();
    out.resize(start + values.len() * 4, 0);
    for (bytes, v) in out[start..].chunks_exact_mut(4).zip(values) {
        bytes.copy_from_slice(&v.to_le_bytes());
    }
}

/// Reads exactly `expected_values` little-endian f32 values from `bytes`.
pub fn unpack_f32(bytes: &[u8], expected_values: usize) -> Result<Vec<f32>, PackingError> {
    if bytes.len() != expected_values.saturating_mul(4) {
        return Err(PackingError {
            got_bytes: bytes.len(),
            expected_values,
        });
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_bit_exactly_including_specials() {
        let values = [
            0.0,
            -0.0,
            1.5,
            f32::MIN_POSITIVE,
            f32::NAN,
            f32::INFINITY,
            -3.25e-7,
        ];
        let mut bytes = Vec::new();
        pack_f32(&values, &mut bytes);
        assert_eq!(bytes.len(), values.len() * 4);
        let back = unpack_f32(&bytes, values.len()).expect("right length");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&values));
    }

    #[test]
    fn wrong_length_is_rejected() {
        let err = unpack_f32(&[0u8; 7], 2).expect_err("7 bytes is not 2 floats");
        assert_eq!(err.got_bytes, 7);
    }
}
