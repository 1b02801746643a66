//! A slice figure: a raster slice of a volume drawn inside a chart with axes in voxels (and in
//! millimetres on the top and right axes when the voxel size is known), a title, marks drawn
//! over the slice in the same coordinates, and a colour bar with its unit.
//!
//! Pixel `(r, c)` of the slice (`image[[r, c]]`, row 0 at the top) is centred at the in-plane
//! coordinates `(x_c, y_r) = (cols.start + c · cols.step, rows.start + r · rows.step)`, so the
//! slice covers `[x_0 − step/2, x_{n−1} + step/2]` on each axis and a voxel coordinate reads off
//! the axes directly; the row axis increases downwards, as in the picture. With a voxel size
//! `s` mm the secondary axes show `s · x`. The colour of a value `v` is the colour map at
//! `(v − lo) / (hi − lo)` (see [`super::colour_map`]); the colour bar shows the same map from
//! `lo` (bottom) to `hi` (top).

use std::cell::RefCell;
use std::ops::Range;

use ndarray::ArrayView2;
use plotters::coord::ReverseCoordTranslate;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::colour_map::ColourMap;
use super::picture::{Picture, Rgb};
use super::plot::register_font;
use crate::error::{Error, Result};

/// One in-plane axis of a slice: its name (`x`, `y`, `z`, `c1`, `dx`…), the coordinate of the
/// centre of pixel 0, the step between pixels, and the millimetres per unit when known.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceAxis {
    pub name: String,
    pub unit: String,
    pub start: f64,
    pub step: f64,
    pub mm_per_unit: Option<f64>,
}

impl SliceAxis {
    /// An axis in voxels: pixel `i` at voxel coordinate `i`.
    pub fn voxels(name: &str, mm_per_voxel: Option<f64>) -> Self {
        SliceAxis { name: name.into(), unit: "voxel".into(), start: 0.0, step: 1.0, mm_per_unit: mm_per_voxel }
    }

    /// The interval `n` pixels cover: from the first pixel's lower edge to the last one's upper.
    pub fn extent(&self, n: usize) -> (f64, f64) {
        (self.start - 0.5 * self.step, self.start + (n as f64 - 0.5) * self.step)
    }
}

/// The values the colours span, the map and the unit written on the colour bar.
#[derive(Debug, Clone, PartialEq)]
pub struct ColourScale {
    pub map: ColourMap,
    pub lo: f64,
    pub hi: f64,
    pub unit: String,
}

/// Something drawn over the slice, in the slice's (column, row) axis coordinates.
#[derive(Debug, Clone, PartialEq)]
pub enum Mark {
    /// A polyline; the segments leaving the slice are left out.
    Line { points: Vec<(f64, f64)>, colour: Rgb, width: u32 },
    /// Filled dots of `radius` pixels.
    Dots { points: Vec<(f64, f64)>, colour: Rgb, radius: u32 },
    /// A cross of half-size `size` pixels.
    Cross { at: (f64, f64), colour: Rgb, size: u32 },
    /// A short text beside a point.
    Text { at: (f64, f64), text: String, colour: Rgb },
}

/// A slice figure to draw.
#[derive(Debug, Clone)]
pub struct SliceFigure<'a> {
    pub title: String,
    /// `[row][column]`.
    pub image: ArrayView2<'a, f32>,
    pub cols: SliceAxis,
    pub rows: SliceAxis,
    pub scale: ColourScale,
    pub marks: Vec<Mark>,
    /// The longest side of the plotted slice, in pixels.
    pub max_side: u32,
}

/// A pixel rectangle: columns `x`, rows `y` (half-open).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelRect {
    pub x: Range<i32>,
    pub y: Range<i32>,
}

/// A drawn figure: its picture, where the slice and the colour bar landed, and the tick values
/// the axes carry.
#[derive(Debug, Clone)]
pub struct RenderedFigure {
    pub picture: Picture,
    pub plot: PixelRect,
    pub bar: PixelRect,
    pub col_ticks: Vec<f64>,
    pub row_ticks: Vec<f64>,
    pub bar_ticks: Vec<f64>,
    /// Ticks of the top and right axes in mm (empty without a voxel size).
    pub mm_col_ticks: Vec<f64>,
    pub mm_row_ticks: Vec<f64>,
}

impl RenderedFigure {
    /// The figure as PNG bytes.
    pub fn png(&self) -> Result<Vec<u8>> {
        self.picture.png_bytes()
    }
}

/// A tick label with as many decimals as ticks over an axis of length `range` need (about six
/// ticks: none for a range of 10 to 100, one for 1 to 10, …).
fn tick_text(v: f64, range: f64) -> String {
    let decimals = if range > 0.0 { (1.0 - range.log10().floor()).clamp(0.0, 6.0) as usize } else { 2 };
    let v = if v.abs() < 1e-12 * range.max(1e-300) { 0.0 } else { v };
    format!("{v:.decimals$}")
}

/// Round values covering `[lo, hi]`, about `n` of them: multiples of a step `1`, `2` or `5` × 10^k,
/// the smallest such step at least `(hi − lo) / n`.
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if hi <= lo || !lo.is_finite() || !hi.is_finite() {
        return vec![];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * p).find(|&s| s >= raw * (1.0 - 1e-9)).unwrap_or(10.0 * p);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

/// The top and right axes in millimetres over the plot: `mm = (s_col, s_row)` mm per unit of the
/// column and row axes, `extent` the plot's ((x0, x1), (y0, y1)) in axis units; returns the ticks.
fn draw_mm_axes<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    plot: &PixelRect,
    ((x0, x1), (y0, y1)): ((f64, f64), (f64, f64)),
    (sx, sy): (f64, f64),
    (col_name, row_name): (&str, &str),
    err: &dyn Fn(&dyn std::fmt::Display) -> Error,
) -> Result<(Vec<f64>, Vec<f64>)> {
    let (left, right) = (plot.x.start, plot.x.end - 1);
    let (top, bottom) = (plot.y.start, plot.y.end - 1);
    let col_px = |x: f64| left as f64 + (x - x0) / (x1 - x0) * (right - left) as f64;
    let row_px = |y: f64| top as f64 + (y - y0) / (y1 - y0) * (bottom - top) as f64;
    let font = ("sans-serif", 13).into_font().color(&BLACK);
    let line = |a: (i32, i32), b: (i32, i32)| root.draw(&PathElement::new(vec![a, b], BLACK)).map_err(|e| err(&e));
    line((left, top - 1), (right, top - 1))?;
    line((right + 1, top), (right + 1, bottom))?;
    let cols = nice_ticks(x0 * sx, x1 * sx, 6);
    let col_span = x1 * sx - x0 * sx;
    for &t in &cols {
        let px = col_px(t / sx).round() as i32;
        line((px, top - 1), (px, top - 6))?;
        let style = font.clone().pos(Pos::new(HPos::Center, VPos::Bottom));
        root.draw(&Text::new(tick_text(t, col_span), (px, top - 8), style)).map_err(|e| err(&e))?;
    }
    let rows = nice_ticks(y0 * sy, y1 * sy, 6);
    let row_span = y1 * sy - y0 * sy;
    for &t in &rows {
        let py = row_px(t / sy).round() as i32;
        line((right + 1, py), (right + 6, py))?;
        let style = font.clone().pos(Pos::new(HPos::Left, VPos::Center));
        root.draw(&Text::new(tick_text(t, row_span), (right + 9, py), style)).map_err(|e| err(&e))?;
    }
    let desc = ("sans-serif", 14).into_font().color(&BLACK);
    let style = desc.clone().pos(Pos::new(HPos::Center, VPos::Bottom));
    root.draw(&Text::new(format!("{col_name} (mm)"), ((left + right) / 2, top - 28), style)).map_err(|e| err(&e))?;
    let style = desc.transform(FontTransform::Rotate90).pos(Pos::new(HPos::Center, VPos::Top));
    root.draw(&Text::new(format!("{row_name} (mm)"), (right + 60, (top + bottom) / 2), style)).map_err(|e| err(&e))?;
    Ok((cols, rows))
}

/// Sorted distinct values.
fn distinct(v: &RefCell<Vec<f64>>) -> Vec<f64> {
    let mut v = v.borrow().clone();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

impl SliceFigure<'_> {
    /// Draws the figure.
    pub fn render(&self) -> Result<RenderedFigure> {
        register_font();
        let (nr, nc) = self.image.dim();
        let bad = |m: String| Error::InvalidInput(format!("slice figure `{}`: {m}", self.title));
        if nr == 0 || nc == 0 {
            return Err(bad("empty slice".into()));
        }
        if !(self.cols.step > 0.0 && self.rows.step > 0.0) {
            return Err(bad("axis steps must be positive".into()));
        }
        if !(self.scale.lo.is_finite() && self.scale.hi.is_finite()) {
            return Err(bad("the colour scale has no finite range".into()));
        }
        let (lo, hi) = if self.scale.hi > self.scale.lo {
            (self.scale.lo, self.scale.hi)
        } else {
            (self.scale.lo - 0.5, self.scale.lo + 0.5)
        };
        let (x0, x1) = self.cols.extent(nc);
        let (y0, y1) = self.rows.extent(nr);
        let longest = (x1 - x0).max(y1 - y0);
        let px_per_unit = (self.max_side.max(64) as f64 / longest).min(12.0);
        let pw = ((x1 - x0) * px_per_unit).round().max(1.0) as u32;
        let ph = ((y1 - y0) * px_per_unit).round().max(1.0) as u32;
        let mm = self.cols.mm_per_unit.zip(self.rows.mm_per_unit);
        let (left, bottom) = (64u32, 50u32);
        let (top, right) = if mm.is_some() { (50u32, 64u32) } else { (0, 0) };
        let (margin, caption) = (10u32, 34u32);
        let bar_w = 130u32;
        // Small slices get room around them rather than a stretched plot (square voxels).
        let main_w = (pw + left + right + 2 * margin).max(260);
        let extra_w = main_w - (pw + left + right + 2 * margin);
        let width = main_w + bar_w;
        let height = (ph + top + bottom + caption + 2 * margin).max(220);
        let extra_h = height - (ph + top + bottom + caption + 2 * margin);
        let mut rgb = vec![255u8; (width * height * 3) as usize];
        let err = |e: &dyn std::fmt::Display| bad(format!("cannot draw: {e}"));
        let (col_ticks, row_ticks, bar_ticks) = (RefCell::new(vec![]), RefCell::new(vec![]), RefCell::new(vec![]));
        let (plot, bar);
        let mut mm_ticks = (vec![], vec![]);
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            let (main, bar_area) = root.split_horizontally(main_w);
            let (title_area, main) = main.split_vertically(caption);
            let title_style = ("sans-serif", 17).into_font().color(&BLACK).pos(Pos::new(HPos::Center, VPos::Center));
            title_area
                .draw(&Text::new(self.title.clone(), ((main_w / 2) as i32, (caption / 2 + 2) as i32), title_style))
                .map_err(|e| err(&e))?;
            let mut chart = ChartBuilder::on(&main)
                // The mm axes (top, right) are drawn by `draw_mm_axes` in the room left by these margins.
                .margin_top(margin + top)
                .margin_left(margin)
                .margin_right(margin + right + extra_w)
                .margin_bottom(margin + extra_h)
                .set_label_area_size(LabelAreaPosition::Left, left)
                .set_label_area_size(LabelAreaPosition::Bottom, bottom)
                // The row axis increases downwards: the chart's y is minus the row coordinate.
                .build_cartesian_2d(x0..x1, -y1..-y0)
                .map_err(|e| err(&e))?;
            let (xspan, yspan) = (x1 - x0, y1 - y0);
            let col_fmt = |v: &f64| {
                col_ticks.borrow_mut().push(*v);
                tick_text(*v, xspan)
            };
            let row_fmt = |v: &f64| {
                row_ticks.borrow_mut().push(-*v);
                tick_text(-*v, yspan)
            };
            let x_desc = format!("{} ({})", self.cols.name, self.cols.unit);
            let y_desc = format!("{} ({})", self.rows.name, self.rows.unit);
            chart
                .configure_mesh()
                .disable_mesh()
                .x_labels(6)
                .y_labels(6)
                .x_desc(x_desc)
                .y_desc(y_desc)
                .x_label_formatter(&col_fmt)
                .y_label_formatter(&row_fmt)
                .label_style(("sans-serif", 13))
                .axis_desc_style(("sans-serif", 14))
                .draw()
                .map_err(|e| err(&e))?;
            plot = self.draw_slice_and_marks(&root, &chart, (x0, y0), lo, hi, &err)?;
            if let Some(mm) = mm {
                mm_ticks =
                    draw_mm_axes(&root, &plot, ((x0, x1), (y0, y1)), mm, (&self.cols.name, &self.rows.name), &err)?;
            }
            bar = self.draw_colour_bar(&bar_area, &plot, height, (lo, hi), &bar_ticks, &err)?;
            root.present().map_err(|e| err(&e))?;
        }
        Ok(RenderedFigure {
            picture: Picture { width: width as usize, height: height as usize, rgb },
            plot,
            bar,
            col_ticks: distinct(&col_ticks),
            row_ticks: distinct(&row_ticks),
            bar_ticks: distinct(&bar_ticks),
            mm_col_ticks: mm_ticks.0,
            mm_row_ticks: mm_ticks.1,
        })
    }

    /// Fills the chart's plotting area with the slice (nearest pixel) and draws the marks.
    fn draw_slice_and_marks<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, plotters::coord::Shift>,
        chart: &ChartContext<
            DB,
            Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
        >,
        (x0, y0): (f64, f64),
        lo: f64,
        hi: f64,
        err: &dyn Fn(&dyn std::fmt::Display) -> Error,
    ) -> Result<PixelRect> {
        let (nr, nc) = self.image.dim();
        let area = chart.plotting_area();
        let (xr, yr) = area.get_pixel_range();
        let spec = chart.as_coord_spec();
        for py in yr.clone() {
            for px in xr.clone() {
                let Some((x, minus_y)) = spec.reverse_translate((px, py)) else { continue };
                let c = ((x - x0) / self.cols.step).floor();
                let r = ((-minus_y - y0) / self.rows.step).floor();
                if c < 0.0 || r < 0.0 || c as usize >= nc || r as usize >= nr {
                    continue;
                }
                let v = self.image[[r as usize, c as usize]] as f64;
                let [cr, cg, cb] = self.scale.map.of(v, lo, hi);
                root.draw_pixel((px, py), &RGBColor(cr, cg, cb)).map_err(|e| err(&e))?;
            }
        }
        let (xe, ye) = (self.cols.extent(nc), self.rows.extent(nr));
        let inside = |p: &(f64, f64)| p.0 >= xe.0 && p.0 <= xe.1 && p.1 >= ye.0 && p.1 <= ye.1;
        let colour = |c: &Rgb| RGBColor(c[0], c[1], c[2]);
        for mark in &self.marks {
            match mark {
                Mark::Line { points, colour: c, width } => {
                    for seg in points.windows(2).filter(|s| inside(&s[0]) && inside(&s[1])) {
                        area.draw(&PathElement::new(
                            vec![(seg[0].0, -seg[0].1), (seg[1].0, -seg[1].1)],
                            colour(c).stroke_width(*width),
                        ))
                        .map_err(|e| err(&e))?;
                    }
                }
                Mark::Dots { points, colour: c, radius } => {
                    for p in points.iter().filter(|p| inside(p)) {
                        area.draw(&Circle::new((p.0, -p.1), *radius, colour(c).filled())).map_err(|e| err(&e))?;
                    }
                }
                Mark::Cross { at, colour: c, size } => {
                    if inside(at) {
                        let s = *size as i32;
                        let style = colour(c).stroke_width(2);
                        let at = (at.0, -at.1);
                        area.draw(&(EmptyElement::at(at) + PathElement::new(vec![(-s, 0), (s, 0)], style)))
                            .map_err(|e| err(&e))?;
                        area.draw(&(EmptyElement::at(at) + PathElement::new(vec![(0, -s), (0, s)], style)))
                            .map_err(|e| err(&e))?;
                    }
                }
                Mark::Text { at, text, colour: c } => {
                    if inside(at) {
                        let style = ("sans-serif", 13).into_font().color(&colour(c));
                        area.draw(&Text::new(text.clone(), (at.0, -at.1), style)).map_err(|e| err(&e))?;
                    }
                }
            }
        }
        Ok(PixelRect { x: xr, y: yr })
    }

    /// The colour bar beside the slice, as tall as the slice, with its unit on the right.
    fn draw_colour_bar<DB: DrawingBackend>(
        &self,
        bar_area: &DrawingArea<DB, plotters::coord::Shift>,
        plot: &PixelRect,
        height: u32,
        (lo, hi): (f64, f64),
        ticks: &RefCell<Vec<f64>>,
        err: &dyn Fn(&dyn std::fmt::Display) -> Error,
    ) -> Result<PixelRect> {
        let top = plot.y.start.max(0) as u32;
        let bottom = height.saturating_sub(plot.y.end.max(0) as u32);
        let mut chart = ChartBuilder::on(bar_area)
            .margin_top(top)
            .margin_bottom(bottom)
            .margin_left(14)
            .margin_right(10)
            .set_label_area_size(LabelAreaPosition::Right, 90)
            .build_cartesian_2d(0.0..1.0, lo..hi)
            .map_err(|e| err(&e))?;
        let n = 256;
        let step = (hi - lo) / n as f64;
        chart
            .draw_series((0..n).map(|i| {
                let v0 = lo + i as f64 * step;
                let [r, g, b] = self.scale.map.of(v0 + 0.5 * step, lo, hi);
                Rectangle::new([(0.0, v0), (1.0, v0 + step)], RGBColor(r, g, b).filled())
            }))
            .map_err(|e| err(&e))?;
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let span = hi - lo;
        let fmt = |v: &f64| {
            ticks.borrow_mut().push(*v);
            tick_text(*v, span)
        };
        let mut chart = chart.set_secondary_coord(0.0..1.0, lo..hi);
        chart
            .configure_secondary_axes()
            .x_labels(0)
            .y_labels(6)
            .y_desc(self.scale.unit.as_str())
            .y_label_formatter(&fmt)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 14))
            .draw()
            .map_err(|e| err(&e))?;
        Ok(PixelRect { x: xr, y: yr })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn gradient_figure(img: &Array2<f32>, mm: Option<f64>) -> RenderedFigure {
        SliceFigure {
            title: "gradient".into(),
            image: img.view(),
            cols: SliceAxis::voxels("x", mm),
            rows: SliceAxis { start: 10.0, step: 2.0, ..SliceAxis::voxels("z", mm) },
            scale: ColourScale { map: ColourMap::Grey, lo: 0.0, hi: 99.0, unit: "grey level".into() },
            marks: vec![Mark::Cross { at: (50.0, 30.0), colour: [255, 0, 0], size: 5 }],
            max_side: 300,
        }
        .render()
        .unwrap()
    }

    #[test]
    fn gradient_slice_colour_bar_and_ticks_match_the_values() {
        // Columns 0..100 carry the value of their column: black on the left, white on the right.
        let img = Array2::from_shape_fn((20, 100), |(_, c)| c as f32);
        let fig = gradient_figure(&img, None);
        let p = &fig.picture;
        let px = |x: i32, y: i32| {
            let i = (y as usize * p.width + x as usize) * 3;
            [p.rgb[i], p.rgb[i + 1], p.rgb[i + 2]]
        };
        let (plot, bar) = (&fig.plot, &fig.bar);
        // Square voxels: 100 columns of 1 voxel, 20 rows of 2 voxels.
        let (w, h) = (plot.x.end - plot.x.start, plot.y.end - plot.y.start);
        assert!((w as f64 / h as f64 - 100.0 / 40.0).abs() < 0.05, "{w} x {h}");
        let mid_y = (plot.y.start + plot.y.end) / 2;
        assert_eq!(px(plot.x.start + 1, mid_y), [0, 0, 0], "column 0 is the low end");
        assert_eq!(px(plot.x.end - 2, mid_y), [255, 255, 255], "column 99 is the high end");
        let mid = px((plot.x.start + plot.x.end) / 2, plot.y.start + 2)[0] as i32;
        assert!((mid - 128).abs() <= 5, "the middle column is mid grey: {mid}");
        // The colour bar runs from the low end at its bottom to the high end at its top.
        let bx = (bar.x.start + bar.x.end) / 2;
        // (256 bands over the bar's height, each the colour of its middle value: the ends are
        // within one band of black and white.)
        let (bottom, top) = (px(bx, bar.y.end - 2), px(bx, bar.y.start + 1));
        assert!(bottom.iter().all(|&c| c <= 8) && bottom[0] == bottom[2], "bottom of the bar {bottom:?}");
        assert!(top.iter().all(|&c| c >= 247) && top[0] == top[2], "top of the bar {top:?}");
        let quarter = px(bx, bar.y.end - (bar.y.end - bar.y.start) / 4)[0] as i32;
        assert!((quarter - 64).abs() <= 6, "a quarter up the bar is a quarter grey: {quarter}");
        assert_eq!((bar.y.start, bar.y.end), (plot.y.start, plot.y.end), "the bar is as tall as the slice");
        // Ticks: within each axis' extent, several of them, on round values; the bar's reach its ends.
        let in_range = |t: &[f64], a: f64, b: f64| t.len() >= 3 && t.iter().all(|&v| v >= a - 1e-9 && v <= b + 1e-9);
        assert!(in_range(&fig.col_ticks, -0.5, 99.5), "{:?}", fig.col_ticks);
        assert!(in_range(&fig.row_ticks, 9.0, 49.0), "{:?}", fig.row_ticks);
        assert!(fig.col_ticks.iter().all(|v| (v / 10.0).fract().abs() < 1e-9), "{:?}", fig.col_ticks);
        assert!(in_range(&fig.bar_ticks, 0.0, 99.0), "{:?}", fig.bar_ticks);
        assert!(fig.bar_ticks[0] <= 20.0 && *fig.bar_ticks.last().unwrap() >= 80.0, "{:?}", fig.bar_ticks);
        // The row axis increases downwards: row 0 (z = 10) at the top, the cross at z = 30 below the middle.
        let red =
            (0..p.height as i32).filter(|&y| (0..p.width as i32).any(|x| px(x, y) == [255, 0, 0])).collect::<Vec<_>>();
        let (zc, xc) = (plot.y.start as f64 + (30.0 - 9.0) / 40.0 * h as f64, 0);
        assert!(!red.is_empty() && (red[red.len() / 2] as f64 - zc).abs() <= 2.0, "cross at row {zc}: {red:?} {xc}");
        // Tick marks and labels: dark pixels under the slice.
        let dark_below = (plot.y.end + 2..plot.y.end + 20)
            .flat_map(|y| (plot.x.start..plot.x.end).map(move |x| (x, y)))
            .filter(|&(x, y)| px(x, y)[0] < 100)
            .count();
        assert!(dark_below > 20, "tick marks and labels drawn ({dark_below} dark pixels)");
        assert!(fig.png().unwrap().starts_with(b"\x89PNG"));
    }

    #[test]
    fn millimetre_axes_widen_the_figure_and_bad_input_is_refused() {
        let img = Array2::from_shape_fn((20, 100), |(_, c)| c as f32);
        let plain = gradient_figure(&img, None);
        let mm = gradient_figure(&img, Some(0.1));
        assert!(mm.plot.y.start > plain.plot.y.start, "room for the mm axis on top");
        // Columns −0.5 … 99.5 voxels of 0.1 mm: −0.05 … 9.95 mm, ticks every 2 mm; rows (z from 9
        // to 49 voxels) 0.9 … 4.9 mm, ticks every 1 mm (4 mm / 6 rounds up to 1).
        assert_eq!(mm.mm_col_ticks, vec![0.0, 2.0, 4.0, 6.0, 8.0]);
        assert_eq!(mm.mm_row_ticks, vec![1.0, 2.0, 3.0, 4.0]);
        assert!(plain.mm_col_ticks.is_empty());
        assert_eq!(nice_ticks(0.0, 1.0, 5), vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]);
        assert_eq!(nice_ticks(-3.0, 12.0, 3), vec![0.0, 5.0, 10.0]);
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        let empty = Array2::<f32>::zeros((0, 3));
        let mut f = SliceFigure {
            title: "e".into(),
            image: empty.view(),
            cols: SliceAxis::voxels("x", None),
            rows: SliceAxis::voxels("y", None),
            scale: ColourScale { map: ColourMap::Grey, lo: 0.0, hi: 1.0, unit: "".into() },
            marks: vec![],
            max_side: 100,
        };
        assert!(f.render().is_err());
        f.image = img.view();
        f.scale.hi = f64::NAN;
        assert!(f.render().is_err());
    }
}
