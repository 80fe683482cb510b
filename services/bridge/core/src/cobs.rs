//! Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): removes every 0x00 from a frame so
//! that a single 0x00 can delimit it (docs/serial-protocol.md, section 2).
//!
//! The encoded data is a sequence of blocks, each a code byte n (1..=255) and n − 1 non-zero
//! bytes; a block with n < 255 stands for its bytes followed by a zero, except the last one.
//! Overhead: one byte per started 254 bytes.

/// Why COBS data could not be decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobsError {
    /// A 0x00 inside the encoded data (it must only delimit).
    ZeroByte,
    /// A code byte points past the end of the data.
    Truncated,
    /// The decoded data does not fit the output buffer.
    TooLong,
}

/// The largest encoded length of `n` bytes, without the delimiter.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Encodes `src` into `dst` (no delimiter); returns the encoded length, or `None` when `dst` is
/// shorter than [`max_encoded_len`]`(src.len())`.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    if dst.len() < max_encoded_len(src.len()) {
        return None;
    }
    let mut code_at = 0;
    let mut out = 1;
    let mut code: u8 = 1;
    for &b in src {
        if b == 0 {
            dst[code_at] = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            dst[out] = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                dst[code_at] = code;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    Some(out)
}

/// Decodes `src` (without its delimiter) into `dst`; returns the decoded length.
pub fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0;
    let mut out = 0;
    while i < src.len() {
        let code = src[i];
        if code == 0 {
            return Err(CobsError::ZeroByte);
        }
        let n = usize::from(code) - 1;
        let block = src.get(i + 1..i + 1 + n).ok_or(CobsError::Truncated)?;
        if block.contains(&0) {
            return Err(CobsError::ZeroByte);
        }
        dst.get_mut(out..out + n)
            .ok_or(CobsError::TooLong)?
            .copy_from_slice(block);
        out += n;
        i += 1 + n;
        if code != 0xFF && i < src.len() {
            *dst.get_mut(out).ok_or(CobsError::TooLong)? = 0;
            out += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand-encoded examples: the spec's (section 2) and the COBS paper's corner cases.
    #[test]
    fn known_encodings() {
        let cases: [(&[u8], &[u8]); 6] = [
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[], &[0x01]),
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x00], &[0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
        ];
        for (raw, encoded) in cases {
            let mut buf = [0u8; 16];
            let n = encode(raw, &mut buf).unwrap();
            assert_eq!(&buf[..n], encoded, "encode {raw:02X?}");
            let mut back = [0u8; 16];
            let m = decode(encoded, &mut back).unwrap();
            assert_eq!(&back[..m], raw, "decode {encoded:02X?}");
        }
    }

    #[test]
    fn a_254_byte_run_takes_a_full_block() {
        let raw: Vec<u8> = (1..=254).map(|i| i as u8).collect();
        let mut buf = [0u8; 300];
        let n = encode(&raw, &mut buf).unwrap();
        // 0xFF, the 254 bytes, then the final empty block 0x01.
        assert_eq!(n, 256);
        assert_eq!(buf[0], 0xFF);
        assert_eq!(buf[255], 0x01);
        let mut back = [0u8; 300];
        assert_eq!(decode(&buf[..n], &mut back), Ok(254));
        assert_eq!(&back[..254], &raw[..]);
    }

    #[test]
    fn malformed_input_is_an_error_not_a_panic() {
        let mut out = [0u8; 4];
        assert_eq!(decode(&[0x05, 0x11], &mut out), Err(CobsError::Truncated));
        assert_eq!(decode(&[0x02, 0x00], &mut out), Err(CobsError::ZeroByte));
        assert_eq!(decode(&[0x07, 1, 2, 3, 4, 5, 6], &mut out), Err(CobsError::TooLong));
        assert_eq!(encode(&[1, 2, 3], &mut out[..3]), None);
    }

    #[test]
    fn random_round_trips_never_contain_zero() {
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for len in 0..600 {
            let raw: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    // Many zeros and many 0xFF runs.
                    if x.is_multiple_of(5) { 0 } else { (x >> 24) as u8 }
                })
                .collect();
            let mut buf = vec![0u8; max_encoded_len(len)];
            let n = encode(&raw, &mut buf).unwrap();
            assert!(!buf[..n].contains(&0));
            let mut back = vec![0u8; len];
            assert_eq!(decode(&buf[..n], &mut back), Ok(len));
            assert_eq!(back, raw);
        }
    }
}
