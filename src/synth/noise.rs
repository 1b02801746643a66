//! Counter-based random numbers: every value is a pure function of `(seed, stream, counter)`, so
//! a volume rendered in parallel (in any order, on any number of threads) has the same bytes.
//!
//! The mixer is the SplitMix64 finaliser (Steele, Lea and Flood, 2014) applied to a combination of
//! the key words; Gaussian values come from the Box–Muller transform of two uniforms.

/// Named streams, so that the noise of two volumes is independent even with the same seed.
pub mod stream {
    /// Noise of the real (deformed) volume g.
    pub const REAL: u64 = 0x5245_414c;
    /// Noise of the undeformed volume f.
    pub const UNDEFORMED: u64 = 0x554e_4445;
    /// Fibre texture inside the yarns (shared by f and g: it moves with the material).
    pub const TEXTURE: u64 = 0x5445_5854;
}

/// SplitMix64's finaliser: a bijective avalanche mix of 64 bits.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A 64-bit hash of a key made of several words.
#[inline]
pub fn hash(words: &[u64]) -> u64 {
    let mut h = 0x9e37_79b9_7f4a_7c15u64;
    for &w in words {
        h = mix64(h ^ w.wrapping_mul(0x9e37_79b9_7f4a_7c15).wrapping_add(0x632b_e59b_d9b4_e019));
    }
    h
}

/// A uniform value in `[0, 1)` from the top 53 bits of `h`.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard normal value for `(seed, stream, counter)`.
#[inline]
pub fn gaussian(seed: u64, stream: u64, counter: u64) -> f64 {
    let h1 = hash(&[seed, stream, counter]);
    let h2 = mix64(h1 ^ 0xd6e8_feb8_6659_fd93);
    // u1 in (0, 1] so that the logarithm is finite.
    let u1 = 1.0 - unit(h1);
    let u2 = unit(h2);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Smooth value noise in 3-D: hashed values in `[-1, 1]` at the integer points of `p`, blended
/// with the quintic fade `6t⁵ − 15t⁴ + 10t³` (C² across cells). `key` selects an independent field.
/// Its standard deviation is about 0.3.
#[inline]
pub fn value_noise(key: u64, p: [f64; 3]) -> f64 {
    let cell = p.map(f64::floor);
    let f = [p[0] - cell[0], p[1] - cell[1], p[2] - cell[2]];
    let w = f.map(|t| t * t * t * (t * (t * 6.0 - 15.0) + 10.0));
    let c = cell.map(|v| v as i64);
    let mut acc = 0.0;
    for corner in 0..8u32 {
        let d = [(corner & 1) as i64, ((corner >> 1) & 1) as i64, ((corner >> 2) & 1) as i64];
        let h = hash(&[key, (c[0] + d[0]) as u64, (c[1] + d[1]) as u64, (c[2] + d[2]) as u64]);
        let v = 2.0 * unit(h) - 1.0;
        let mut weight = 1.0;
        for a in 0..3 {
            weight *= if d[a] == 1 { w[a] } else { 1.0 - w[a] };
        }
        acc += weight * v;
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_has_unit_moments_and_is_repeatable() {
        let n = 200_000u64;
        let (mut s1, mut s2) = (0.0, 0.0);
        for i in 0..n {
            let g = gaussian(7, stream::REAL, i);
            s1 += g;
            s2 += g * g;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard error of the mean is 1/sqrt(n) = 0.0022; of the variance about sqrt(2/n) = 0.0032.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        assert_eq!(gaussian(7, stream::REAL, 12345), gaussian(7, stream::REAL, 12345));
        assert_ne!(gaussian(7, stream::REAL, 12345), gaussian(7, stream::UNDEFORMED, 12345));
    }

    #[test]
    fn value_noise_is_continuous_and_interpolates_lattice_values() {
        let a = value_noise(3, [1.0, 2.0, 3.0]);
        let b = value_noise(3, [1.0 + 1e-7, 2.0, 3.0 - 1e-7]);
        assert!((a - b).abs() < 1e-5);
        assert!(a.abs() <= 1.0);
        let mut s2 = 0.0;
        let n = 20_000;
        for i in 0..n {
            let v = value_noise(9, [i as f64 * 0.37, i as f64 * 0.11, 0.5]);
            assert!(v.abs() <= 1.0);
            s2 += v * v;
        }
        let std = (s2 / n as f64).sqrt();
        assert!(std > 0.15 && std < 0.5, "std {std}");
    }
}
