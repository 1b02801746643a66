//! Base64 (RFC 4648, standard alphabet, `=` padding), for embedding PNG pictures in a page as
//! `data:image/png;base64,…` URIs.
//!
//! Every 3 input bytes `b0 b1 b2` become the 24-bit number `b0·2¹⁶ + b1·2⁸ + b2`, written as four
//! 6-bit digits of the alphabet `A–Z a–z 0–9 + /`; a last group of 1 or 2 bytes is padded with
//! zero bits and its missing digits written as `=`.

const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// The base64 text of `bytes`.
pub fn encode(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for group in bytes.chunks(3) {
        let n = (group[0] as u32) << 16
            | (group.get(1).copied().unwrap_or(0) as u32) << 8
            | group.get(2).copied().unwrap_or(0) as u32;
        let digits = group.len() + 1;
        for d in 0..4 {
            if d < digits {
                out.push(ALPHABET[(n >> (18 - 6 * d) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::encode;

    #[test]
    fn rfc_4648_test_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(encode(plain.as_bytes()), coded);
        }
        assert_eq!(encode(&[0xff, 0xfe, 0xfd]), "//79");
    }
}
