//! Line plots (convergence histories, profiles) as PNG, drawn with a vendored DejaVu Sans so the
//! text needs no system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::atomic::write_bytes_atomic;
use crate::error::{Error, Result};

static FONT: Once = Once::new();

pub(crate) fn register_font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        // A failure here only loses the text of plots; the caller still gets its picture.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

/// One named series of (x, y) points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// Axis labels, title and scale of a [`line_plot`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlotSpec<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    /// Logarithmic y axis (non-positive values are left out).
    pub log_y: bool,
}

pub(crate) const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Plots `series` as lines with markers, one colour each, with a legend, into a PNG at `path`.
pub fn line_plot(path: &Path, series: &[Series], spec: &PlotSpec) -> Result<()> {
    let png = line_plot_png(series, spec).map_err(|e| Error::format(path, e.to_string()))?;
    write_bytes_atomic(path, &png)
}

/// [`line_plot`] as PNG bytes.
pub fn line_plot_png(series: &[Series], spec: &PlotSpec) -> Result<Vec<u8>> {
    register_font();
    let (w, h) = (900u32, 560u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let keep = |y: f64| y.is_finite() && (!spec.log_y || y > 0.0);
    let pts = || series.iter().flat_map(|s| s.points.iter().copied()).filter(|&(x, y)| x.is_finite() && keep(y));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in pts() {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return Err(Error::InvalidInput(format!("plot `{}`: nothing to plot", spec.title)));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        (y0, y1) = if spec.log_y { (y0 / 2.0, y1 * 2.0) } else { (y0 - 1.0, y1 + 1.0) };
    }
    let err = |e: &dyn std::fmt::Display| Error::InvalidInput(format!("plot `{}`: cannot draw: {e}", spec.title));
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(spec.x_label)
                    .y_desc(spec.y_label)
                    .label_style(("sans-serif", 14))
                    .draw()
                    .map_err(|e| err(&e))?;
                for (i, s) in series.iter().enumerate() {
                    let c = PALETTE[i % PALETTE.len()];
                    let p: Vec<(f64, f64)> =
                        s.points.iter().copied().filter(|&(x, y)| x.is_finite() && keep(y)).collect();
                    chart
                        .draw_series(LineSeries::new(p.clone(), c.stroke_width(2)))
                        .map_err(|e| err(&e))?
                        .label(s.label.as_str())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
                    chart.draw_series(p.into_iter().map(|q| Circle::new(q, 3, c.filled()))).map_err(|e| err(&e))?;
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 14))
                    .draw()
                    .map_err(|e| err(&e))?;
            }};
        }
        let mut builder = ChartBuilder::on(&root);
        builder.caption(spec.title, ("sans-serif", 20)).margin(12).x_label_area_size(44).y_label_area_size(70);
        if spec.log_y {
            draw!(builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(|e| err(&e))?);
        } else {
            draw!(builder.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| err(&e))?);
        }
        root.present().map_err(|e| err(&e))?;
    }
    let mut png = Vec::new();
    {
        use image::ImageEncoder;
        image::codecs::png::PngEncoder::new(&mut png)
            .write_image(&buf, w, h, image::ExtendedColorType::Rgb8)
            .map_err(|e| err(&e))?;
    }
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_draws_each_series_in_its_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        let series = vec![
            Series { label: "l = 100".into(), points: (0..10).map(|i| (i as f64, 100.0 / (1.0 + i as f64))).collect() },
            Series { label: "l = 50".into(), points: (10..20).map(|i| (i as f64, 10.0 / (1.0 + i as f64))).collect() },
        ];
        line_plot(&path, &series, &PlotSpec { title: "residual", x_label: "iteration", y_label: "rms", log_y: true })
            .unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let has = |c: RGBColor| img.pixels().any(|p| p.0 == [c.0, c.1, c.2]);
        assert!(has(PALETTE[0]) && has(PALETTE[1]), "both series drawn");
        assert!(img.pixels().filter(|p| p.0 == [0, 0, 0]).count() > 100, "axes and text drawn");
        assert!(line_plot(&path, &[], &PlotSpec { title: "", x_label: "", y_label: "", log_y: false }).is_err());
    }
}
