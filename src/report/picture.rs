//! An RGB picture: a grey-level slice mapped to 8 bits, with marks (crosses, lines, dots) drawn
//! over it, saved as PNG. Row 0 is the top of the picture; for a volume slice, picture column
//! `c` and row `r` are the slice's first and second in-plane axes as the caller lays them out.

use std::path::Path;

use ndarray::ArrayView2;

use crate::atomic::write_atomic;
use crate::error::{Error, Result};

/// An 8-bit RGB colour.
pub type Rgb = [u8; 3];

pub const RED: Rgb = [230, 40, 40];
pub const GREEN: Rgb = [40, 200, 60];
pub const BLUE: Rgb = [50, 110, 240];
pub const YELLOW: Rgb = [240, 220, 40];
pub const WHITE: Rgb = [255, 255, 255];

/// An RGB picture of `width` x `height` pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Picture {
    pub width: usize,
    pub height: usize,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

impl Picture {
    /// A picture filled with `colour`.
    pub fn filled(width: usize, height: usize, colour: Rgb) -> Self {
        Picture { width, height, rgb: colour.iter().copied().cycle().take(width * height * 3).collect() }
    }

    /// A grey picture of `img` (`img[[row, col]]`), mapping `range` (or the finite min..max when
    /// `None`) to 0..255; NaN shows as black.
    pub fn from_gray(img: ArrayView2<f32>, range: Option<(f32, f32)>) -> Self {
        let (h, w) = img.dim();
        let (lo, hi) = range.unwrap_or_else(|| {
            img.iter()
                .filter(|v| v.is_finite())
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)))
        });
        let scale = if hi > lo { 255.0 / (hi - lo) } else { 0.0 };
        let mut rgb = Vec::with_capacity(w * h * 3);
        for v in img.iter() {
            let g = if v.is_finite() { ((v - lo) * scale).clamp(0.0, 255.0) as u8 } else { 0 };
            rgb.extend_from_slice(&[g, g, g]);
        }
        Picture { width: w, height: h, rgb }
    }

    /// A picture of a signed field (`img[[row, col]]`): blue below zero, red above, white at zero,
    /// saturating at `±limit` (or the largest magnitude when `None`).
    pub fn from_signed(img: ArrayView2<f32>, limit: Option<f32>) -> Self {
        let (h, w) = img.dim();
        let lim = limit.unwrap_or_else(|| img.iter().filter(|v| v.is_finite()).fold(0.0f32, |a, v| a.max(v.abs())));
        let mut rgb = Vec::with_capacity(w * h * 3);
        for &v in img.iter() {
            let t = if lim > 0.0 && v.is_finite() { (v / lim).clamp(-1.0, 1.0) } else { 0.0 };
            let fade = (255.0 * (1.0 - t.abs())) as u8;
            rgb.extend_from_slice(&if t >= 0.0 { [255, fade, fade] } else { [fade, fade, 255] });
        }
        Picture { width: w, height: h, rgb }
    }

    /// Each pixel repeated `k` x `k` times.
    pub fn upscaled(&self, k: usize) -> Self {
        let k = k.max(1);
        let (w, h) = (self.width * k, self.height * k);
        let mut rgb = Vec::with_capacity(w * h * 3);
        for r in 0..h {
            for c in 0..w {
                let i = ((r / k) * self.width + c / k) * 3;
                rgb.extend_from_slice(&self.rgb[i..i + 3]);
            }
        }
        Picture { width: w, height: h, rgb }
    }

    /// Pictures side by side, top-aligned, with `gap` pixels of `background` between them.
    pub fn hstack(pictures: &[Picture], gap: usize, background: Rgb) -> Self {
        let width = pictures.iter().map(|p| p.width).sum::<usize>() + gap * pictures.len().saturating_sub(1);
        let height = pictures.iter().map(|p| p.height).max().unwrap_or(0);
        let mut out = Picture::filled(width, height, background);
        let mut x0 = 0;
        for p in pictures {
            for r in 0..p.height {
                let src = &p.rgb[r * p.width * 3..(r + 1) * p.width * 3];
                let dst = (r * width + x0) * 3;
                out.rgb[dst..dst + src.len()].copy_from_slice(src);
            }
            x0 += p.width + gap;
        }
        out
    }

    /// Pictures one above the other, left-aligned.
    pub fn vstack(pictures: &[Picture], gap: usize, background: Rgb) -> Self {
        let width = pictures.iter().map(|p| p.width).max().unwrap_or(0);
        let height = pictures.iter().map(|p| p.height).sum::<usize>() + gap * pictures.len().saturating_sub(1);
        let mut out = Picture::filled(width, height, background);
        let mut y0 = 0;
        for p in pictures {
            for r in 0..p.height {
                let src = &p.rgb[r * p.width * 3..(r + 1) * p.width * 3];
                let dst = ((y0 + r) * width) * 3;
                out.rgb[dst..dst + src.len()].copy_from_slice(src);
            }
            y0 += p.height + gap;
        }
        out
    }

    /// Sets the pixel nearest to (`col`, `row`) when it lies inside the picture.
    pub fn dot(&mut self, col: f64, row: f64, colour: Rgb) {
        let (c, r) = (col.round(), row.round());
        if c >= 0.0 && r >= 0.0 && (c as usize) < self.width && (r as usize) < self.height {
            let i = (r as usize * self.width + c as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&colour);
        }
    }

    /// A cross of half-size `radius` pixels centred at (`col`, `row`).
    pub fn cross(&mut self, col: f64, row: f64, radius: usize, colour: Rgb) {
        for d in -(radius as i64)..=(radius as i64) {
            self.dot(col + d as f64, row, colour);
            self.dot(col, row + d as f64, colour);
        }
    }

    /// A straight segment from (`c0`, `r0`) to (`c1`, `r1`).
    pub fn line(&mut self, c0: f64, r0: f64, c1: f64, r1: f64, colour: Rgb) {
        let n = (c1 - c0).abs().max((r1 - r0).abs()).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.dot(c0 + t * (c1 - c0), r0 + t * (r1 - r0), colour);
        }
    }

    /// The picture as 8-bit RGB PNG bytes.
    pub fn png_bytes(&self) -> Result<Vec<u8>> {
        use image::ImageEncoder;
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&self.rgb, self.width as u32, self.height as u32, image::ExtendedColorType::Rgb8)
            .map_err(|e| Error::InvalidInput(format!("cannot encode a PNG picture: {e}")))?;
        Ok(png)
    }

    /// Saves the picture as an 8-bit RGB PNG, atomically.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        use image::ImageEncoder;
        write_atomic(path, |w| {
            image::codecs::png::PngEncoder::new(w)
                .write_image(&self.rgb, self.width as u32, self.height as u32, image::ExtendedColorType::Rgb8)
                .map_err(|e| Error::format(path, format!("cannot encode PNG: {e}")))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn grey_mapping_stacking_and_png_round_trip() {
        let img = array![[0.0f32, 1.0], [2.0, f32::NAN]];
        let p = Picture::from_gray(img.view(), None);
        assert_eq!(&p.rgb[..], &[0, 0, 0, 127, 127, 127, 255, 255, 255, 0, 0, 0]);
        let s = Picture::hstack(&[p.clone(), p.upscaled(2)], 1, RED);
        assert_eq!((s.width, s.height), (2 + 1 + 4, 4));
        assert_eq!(&s.rgb[(3 * s.width) * 3..(3 * s.width) * 3 + 3], &RED, "below the short picture");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        s.save_png(&path).unwrap();
        let back = image::open(&path).unwrap().to_rgb8();
        assert_eq!((back.width() as usize, back.height() as usize), (s.width, s.height));
        assert_eq!(back.into_raw(), s.rgb);
    }

    #[test]
    fn signed_map_is_white_at_zero() {
        let p = Picture::from_signed(array![[-1.0f32, 0.0, 1.0]].view(), None);
        assert_eq!(&p.rgb[..], &[0, 0, 255, 255, 255, 255, 255, 0, 0]);
    }
}
