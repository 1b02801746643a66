//! The error map of a validation: `|u − ũ|` on the three mid slices of the region side by side
//! (axes in voxels), one colour scale from 0 to the largest value shown with its colour bar in
//! voxels, and the boundary band the statistics leave out outlined in white.

use std::path::Path;

use ndarray::Array2;
use plotters::prelude::*;

use crate::atomic::write_bytes_atomic;
use crate::error::{Error, Result};
use crate::report::plot::register_font;

use super::displacement_error::Slice;

/// One panel of the map: the slice and its values (`[vertical][horizontal]`, NaN: no value).
#[derive(Debug, Clone)]
pub struct Panel {
    pub slice: Slice,
    pub values: Array2<f64>,
}

/// A perceptually ordered dark-blue → green → yellow scale (viridis stops), `t ∈ [0, 1]`.
pub fn colour(t: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 5] = [(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)];
    let t = if t.is_finite() { t.clamp(0.0, 1.0) } else { 0.0 } * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    let mix = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

const AXIS: [&str; 3] = ["x", "y", "z"];

/// Draws `panels` with `title` into a PNG at `path`; `band` is the boundary band (voxels) and
/// `shape` the region's size (x, y, z).
pub fn write_error_map(path: &Path, title: &str, panels: &[Panel], shape: [usize; 3], band: f64) -> Result<()> {
    register_font();
    let vmax = panels.iter().flat_map(|p| p.values.iter().copied()).filter(|v| v.is_finite()).fold(0.0, f64::max);
    let vmax = if vmax > 0.0 { vmax } else { 1.0 };
    let (w, h) = (360 * panels.len().max(1) as u32 + 130, 430u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let err = |e: &dyn std::fmt::Display| Error::format(path, format!("cannot draw the error map: {e}"));
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let root = root.titled(title, ("sans-serif", 18)).map_err(|e| err(&e))?;
        let (left, bar) = root.split_horizontally(w - 130);
        let areas = left.split_evenly((1, panels.len().max(1)));
        for (area, p) in areas.iter().zip(panels) {
            let (ha, va) = p.slice.axes();
            let (nv, nh) = p.values.dim();
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{} = {}", AXIS[p.slice.normal], p.slice.index), ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(36)
                .y_label_area_size(44)
                .build_cartesian_2d(-0.5..nh as f64 - 0.5, -0.5..nv as f64 - 0.5)
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc(format!("{} (voxel)", AXIS[ha]))
                .y_desc(format!("{} (voxel)", AXIS[va]))
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(|e| err(&e))?;
            chart
                .draw_series(p.values.indexed_iter().map(|((r, c), &v)| {
                    let (x, y) = (c as f64, r as f64);
                    let fill = if v.is_finite() { colour(v / vmax) } else { RGBColor(200, 200, 200) };
                    Rectangle::new([(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)], fill.filled())
                }))
                .map_err(|e| err(&e))?;
            let (h1, v1) = (shape[ha] as f64 - 1.0 - band, shape[va] as f64 - 1.0 - band);
            if band > 0.0 && h1 > band && v1 > band {
                let outline = vec![(band, band), (h1, band), (h1, v1), (band, v1), (band, band)];
                chart
                    .draw_series(std::iter::once(PathElement::new(outline, WHITE.stroke_width(1))))
                    .map_err(|e| err(&e))?;
            }
        }
        let mut chart = ChartBuilder::on(&bar)
            .caption("|u − ũ| (voxel)", ("sans-serif", 13))
            .margin(8)
            .margin_top(30)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..1.0, 0.0..vmax)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        let steps = 100;
        chart
            .draw_series((0..steps).map(|i| {
                let (a, b) = (vmax * i as f64 / steps as f64, vmax * (i + 1) as f64 / steps as f64);
                Rectangle::new([(0.0, a), (1.0, b)], colour((i as f64 + 0.5) / steps as f64).filled())
            }))
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let mut png = Vec::new();
    {
        use image::ImageEncoder;
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&buf, w, h, image::ExtendedColorType::Rgb8)
            .map_err(|e| err(&e))?;
    }
    write_bytes_atomic(path, &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_shows_the_scale_and_the_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.png");
        let panel = |normal, n: (usize, usize)| Panel {
            slice: Slice { normal, index: 5 },
            values: Array2::from_shape_fn(n, |(r, c)| (r + c) as f64 / 30.0),
        };
        let panels = [panel(2, (12, 16)), panel(1, (10, 16)), panel(0, (10, 12))];
        write_error_map(&path, "error", &panels, [16, 12, 10], 2.0).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let has = |c: RGBColor| img.pixels().any(|p| p.0 == [c.0, c.1, c.2]);
        assert!(has(colour(0.0)) && has(colour(1.0)), "both ends of the scale drawn");
        assert!(img.pixels().filter(|p| p.0 == [0, 0, 0]).count() > 100, "axes and text drawn");
        assert_eq!(colour(-1.0), colour(0.0));
        assert_ne!(colour(0.5), colour(0.0));
    }
}
