//! Colour maps from a value to an RGB colour, for slice figures and their colour bars.
//!
//! A value `v` on a scale `lo..hi` is first taken to `t = (v − lo) / (hi − lo)`, clamped to
//! `[0, 1]`; the map then gives the colour at `t`:
//! - [`ColourMap::Grey`]: black (0) to white (1), `g = round(255 t)`;
//! - [`ColourMap::Signed`]: blue (0) through white (½) to red (1), for differences on a scale
//!   symmetric about zero;
//! - [`ColourMap::Sequential`]: dark blue through teal and green to yellow, linear between five
//!   stops, for magnitudes and scores.
//!
//! NaN maps to a mid grey in every map (no data).

use super::picture::Rgb;

/// How values are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColourMap {
    Grey,
    Signed,
    Sequential,
}

/// The colour of values with no data (NaN).
pub const NO_DATA: Rgb = [128, 128, 128];

const SEQUENTIAL: [Rgb; 5] = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];

impl ColourMap {
    /// The colour at `t ∈ [0, 1]` (clamped).
    pub fn at(self, t: f64) -> Rgb {
        if t.is_nan() {
            return NO_DATA;
        }
        let t = t.clamp(0.0, 1.0);
        match self {
            ColourMap::Grey => {
                let g = (255.0 * t).round() as u8;
                [g, g, g]
            }
            ColourMap::Signed => {
                let s = 2.0 * t - 1.0;
                let fade = (255.0 * (1.0 - s.abs())).round() as u8;
                if s >= 0.0 {
                    [255, fade, fade]
                } else {
                    [fade, fade, 255]
                }
            }
            ColourMap::Sequential => {
                let x = t * (SEQUENTIAL.len() - 1) as f64;
                let i = (x.floor() as usize).min(SEQUENTIAL.len() - 2);
                let w = x - i as f64;
                let (a, b) = (SEQUENTIAL[i], SEQUENTIAL[i + 1]);
                [0, 1, 2].map(|k| (a[k] as f64 + w * (b[k] as f64 - a[k] as f64)).round() as u8)
            }
        }
    }

    /// The colour of `v` on the scale `lo..hi` (the low end when `hi <= lo`).
    pub fn of(self, v: f64, lo: f64, hi: f64) -> Rgb {
        if v.is_nan() {
            return NO_DATA;
        }
        let t = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
        self.at(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ends_and_middle_of_each_map() {
        assert_eq!(ColourMap::Grey.of(2.0, 2.0, 4.0), [0, 0, 0]);
        assert_eq!(ColourMap::Grey.of(4.0, 2.0, 4.0), [255, 255, 255]);
        assert_eq!(ColourMap::Grey.of(3.0, 2.0, 4.0), [128, 128, 128]);
        assert_eq!(ColourMap::Signed.of(-1.0, -1.0, 1.0), [0, 0, 255]);
        assert_eq!(ColourMap::Signed.of(0.0, -1.0, 1.0), [255, 255, 255]);
        assert_eq!(ColourMap::Signed.of(5.0, -1.0, 1.0), [255, 0, 0], "clamped above");
        assert_eq!(ColourMap::Sequential.at(0.0), SEQUENTIAL[0]);
        assert_eq!(ColourMap::Sequential.at(1.0), SEQUENTIAL[4]);
        assert_eq!(ColourMap::Sequential.at(0.5), SEQUENTIAL[2]);
        assert_eq!(ColourMap::Grey.of(f64::NAN, 0.0, 1.0), NO_DATA);
    }
}
