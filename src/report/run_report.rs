//! `DIR/report.html`: the whole result of a finished `weavemap run --out DIR` on one
//! self-contained page (pictures embedded as PNG data URIs, inline CSS, no network).
//!
//! It reads only the stage folders' results: `lattice/lattice.json` (and the region again for
//! the autocorrelation planes, [`super::autocorrelation_planes`]), `cell/cell.tif` +
//! `cell/cell.json`, `segment/cell_yarns.json` + `cell_yarns.csv` and the segment stage's
//! pictures, `register/` (`register.log`, `convergence.csv`, `mesh.vtu`, `ideal`/`real`
//! slices, `corrected.tif`, `initial_difference.tif`, `residual.tif`), `transport/`
//! (`transport.json`, `yarns.csv`) and `summary.json` when present. Each section that cannot be
//! drawn (a stage that did not run) is replaced by a note naming the file and the problem; the
//! page is written atomically either way.
//!
//! Volume slices are the mid planes of the region (`y = ny/2` unless stated), read through the
//! reader's region of interest so a large scan is never loaded whole; the autocorrelation uses a
//! central box of at most 256³ samples.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use ndarray::{Array2, Array3, Axis};
use serde_json::Value;

use super::autocorrelation_planes::{autocorrelation_planes, central_box};
use super::colour_map::ColourMap;
use super::html_page::{HtmlPage, Table};
use super::mesh_slice::{field_on_plane, mesh_trace, InPlane};
use super::picture::Rgb;
use super::plot::{line_plot_png, PlotSpec, Series, PALETTE};
use super::run_folder::{read_convergence, read_json, read_slice, voxel_size_mm, RegisterLog};
use super::slice_figure::{ColourScale, Mark, SliceAxis, SliceFigure};
use crate::atomic::write_bytes_atomic;
use crate::dvc::outputs::FieldVolume;
use crate::error::{Error, Result};
use crate::lattice::autocorrelation::AutocorrelationOptions;
use crate::mesh::vtu_read::read_vtu;
use crate::volume::io::{probe, read_volume, ReadOptions};

/// The plotted side of a slice figure, in pixels.
const FIGURE_SIDE: u32 = 380;
/// Rows of the interpenetration table.
const MAX_OVERLAP_ROWS: usize = 25;

/// What the sections share: the folder, the registration log, the real volume and its shape.
struct Run {
    dir: PathBuf,
    log: RegisterLog,
    /// The volume g the registration used, when found.
    real: Option<PathBuf>,
    /// The region's shape (x, y, z), from the ideal volume f.
    shape: Option<[usize; 3]>,
    voxel_mm: Option<[f64; 3]>,
    summary: Option<Value>,
    transport: Option<Value>,
    lattice: Option<Value>,
}

impl Run {
    fn path(&self, rel: &str) -> PathBuf {
        self.dir.join(rel)
    }

    fn gather(dir: &Path) -> Run {
        let json = |rel: &str| read_json(&dir.join(rel)).ok();
        let log = std::fs::read_to_string(dir.join("register/register.log"))
            .map(|t| RegisterLog::parse(&t))
            .unwrap_or_default();
        let shape = probe(&dir.join("cell/ideal.tif"), &ReadOptions::default()).ok().map(|i| i.shape);
        // The log's path first (relative paths are the run's working folder's), then the run's own copies.
        let candidates = log.real.iter().cloned().chain([dir.join("region.tif"), dir.join("synth/real.tif")]);
        let mut real = None;
        let mut real_mm = None;
        for c in candidates {
            if let Ok(info) = probe(&c, &ReadOptions::default()) {
                if shape.is_none_or(|s| s == info.shape) {
                    real_mm = voxel_size_mm(&info.meta);
                    real = Some(c);
                    break;
                }
            }
        }
        let summary = json("summary.json");
        let transport = json("transport/transport.json");
        let mm_of = |v: Option<&Value>| -> Option<[f64; 3]> {
            let a = v?.as_array()?;
            let s: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
            (s.len() == 3 && s.iter().all(|x| *x > 0.0)).then(|| [s[0], s[1], s[2]])
        };
        let voxel_mm = mm_of(summary.as_ref().and_then(|s| s.get("voxel_size_mm")))
            .or_else(|| mm_of(transport.as_ref().and_then(|t| t.get("voxel_size_mm"))))
            .or(real_mm);
        Run {
            dir: dir.to_path_buf(),
            log,
            real,
            shape,
            voxel_mm,
            summary,
            transport,
            lattice: json("lattice/lattice.json"),
        }
    }

    fn mm(&self, axis: usize) -> Option<f64> {
        self.voxel_mm.map(|v| v[axis])
    }

    fn real(&self) -> Result<&Path> {
        self.real.as_deref().ok_or_else(|| {
            Error::Data(format!(
                "the real volume was not found (register/register.log names {}; no region.tif or synth/real.tif of the region's shape in {})",
                self.log.real.as_ref().map_or("none".into(), |p| p.display().to_string()),
                self.dir.display()
            ))
        })
    }
}

/// A number for a table: 4 significant digits, exponent form when very small or large.
fn num(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        let d = if a == 0.0 { 0 } else { (3 - a.log10().floor() as i32).clamp(0, 6) as usize };
        format!("{v:.d$}")
    }
}

fn vec3(v: &[f64]) -> String {
    format!("({})", v.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(", "))
}

/// Min, max, mean and RMS of the finite values.
fn stats(a: &Array2<f32>) -> (f64, f64, f64, f64) {
    let (mut lo, mut hi, mut s, mut s2, mut n) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0.0, 0usize);
    for &v in a.iter().filter(|v| v.is_finite()) {
        let v = v as f64;
        (lo, hi, s, s2, n) = (lo.min(v), hi.max(v), s + v, s2 + v * v, n + 1);
    }
    let n = n.max(1) as f64;
    (lo, hi, s / n, (s2 / n).sqrt())
}

/// The `q` quantile of the finite values (NaN when there are none).
fn quantile(a: impl Iterator<Item = f32>, q: f64) -> f64 {
    let mut v: Vec<f32> = a.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f32::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize] as f64
}

fn stats_table(a: &Array2<f32>, unit: &str) -> Table {
    let (lo, hi, mean, rms) = stats(a);
    Table::key_values(&[
        ("min", format!("{} {unit}", num(lo))),
        ("max", format!("{} {unit}", num(hi))),
        ("mean", format!("{} {unit}", num(mean))),
        ("RMS", format!("{} {unit}", num(rms))),
    ])
}

fn colour_name(c: Rgb) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

fn palette(i: usize) -> Rgb {
    let c = PALETTE[i % PALETTE.len()];
    [c.0, c.1, c.2]
}

/// Renders `fig` and adds it to the page.
fn add(page: &mut HtmlPage, id: &str, fig: &SliceFigure, caption: &str, numbers: Option<&Table>) -> Result<()> {
    let png = fig.render()?.png()?;
    page.figure(id, &png, &fig.title, caption, numbers);
    Ok(())
}

/// Writes `run_dir/report.html` and returns its path.
pub fn write_run_report(run_dir: &Path) -> Result<PathBuf> {
    if !run_dir.is_dir() {
        return Err(Error::InvalidInput(format!(
            "{}: not a folder (expected the output of weavemap run)",
            run_dir.display()
        )));
    }
    let run = Run::gather(run_dir);
    let mut page = HtmlPage::new(&format!("weavemap report — {}", run_dir.display()));
    type Section = fn(&Run, &mut HtmlPage) -> Result<()>;
    let sections: [(&str, Section); 7] = [
        ("Summary", header),
        ("Periodicity: the autocorrelation and the lattice (Fig. 3)", lattice_section),
        ("Unit cell", cell_section),
        ("Cell segmentation (Figs. 11–13)", segment_section),
        ("Registration: mesh, convergence, f, g and residuals (Figs. 7–10)", registration_section),
        ("Registration fields u, b, c", fields_section),
        ("Yarns in the real volume and their interpenetration (Fig. 15)", transport_section),
    ];
    let bar = crate::progress::bar(sections.len() as u64, "report");
    for (title, draw) in sections {
        page.section(title);
        if let Err(e) = draw(&run, &mut page) {
            page.note(&format!("Not shown: {e}"));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let path = run_dir.join("report.html");
    write_bytes_atomic(&path, page.finish().as_bytes())?;
    Ok(path)
}

fn header(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let s = run.summary.as_ref();
    let sget = |k: &str| s.and_then(|s| s.get(k)).filter(|v| !v.is_null());
    let version = sget("weavemap_version").and_then(Value::as_str).unwrap_or(env!("CARGO_PKG_VERSION"));
    let mut rows: Vec<(&str, String)> = vec![("weavemap", version.to_string())];
    let input = match (sget("volume").and_then(Value::as_str), sget("preset").and_then(Value::as_str)) {
        (Some(v), _) => v.to_string(),
        (None, Some(p)) => format!("embedded synthetic volume, preset {p}"),
        _ => run.log.real.as_ref().map_or("unknown".into(), |p| p.display().to_string()),
    };
    rows.push(("input", input));
    if let Some(r) = sget("roi").and_then(Value::as_str) {
        rows.push(("region of interest", r.to_string()));
    }
    if let Some(r) = &run.real {
        rows.push(("real volume g (registered)", r.display().to_string()));
    }
    if let Some(sh) = run.shape {
        rows.push(("region (x, y, z)", format!("{} × {} × {} voxels", sh[0], sh[1], sh[2])));
    }
    rows.push((
        "voxel size",
        run.voxel_mm.map_or("unknown (axes in voxels only)".into(), |v| format!("{} mm", vec3(&v))),
    ));
    if let Some(vs) = run.lattice.as_ref().and_then(|l| l.get("vectors")).and_then(Value::as_array) {
        for (name, v) in ["a1", "a2", "a3"].iter().zip(vs) {
            let c: Vec<f64> = v.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
            let len = c.iter().map(|x| x * x).sum::<f64>().sqrt();
            rows.push((name, format!("{} voxels, |{name}| = {}", vec3(&c), num(len))));
        }
    }
    if let Ok(cy) = read_json(&run.path("segment/cell_yarns.json")) {
        let kinds: Vec<&str> = cy
            .get("yarns")
            .and_then(Value::as_array)
            .map(|a| a.iter().filter_map(|y| y["kind"].as_str()).collect())
            .unwrap_or_default();
        let n = |k: &str| kinds.iter().filter(|x| **x == k).count();
        rows.push(("cell yarns", format!("{} warps, {} wefts", n("warp"), n("weft"))));
    }
    if let Some(ys) = run.transport.as_ref().and_then(|t| t.get("yarns")).and_then(Value::as_array) {
        let n = |k: &str| ys.iter().filter(|y| y["kind"].as_str() == Some(k)).count();
        rows.push(("whole yarns in the region", format!("{} ({} warps, {} wefts)", ys.len(), n("warp"), n("weft"))));
    }
    if let Some((a, b)) = run.log.residual {
        rows.push((
            "residual RMS (grey level)",
            format!("{} before, {} after registration ({:.0} %)", num(a), num(b), 100.0 * b / a),
        ));
    }
    if let Some(e) = &run.log.ending {
        rows.push(("registration", e.clone()));
    }
    if let Some(t) = sget("seconds").and_then(Value::as_f64) {
        rows.push(("total time", format!("{t:.1} s")));
    }
    page.table(&Table::key_values(&rows));
    if let Some(stages) = sget("stages").and_then(Value::as_array) {
        let mut t = Table::new(&["stage", "folder", "status", "time (s)", "peak memory (MiB)", "options"]);
        for st in stages {
            let text = |k: &str| st.get(k).and_then(Value::as_str).unwrap_or("").to_string();
            let args = st
                .get("args")
                .and_then(Value::as_array)
                .map_or(String::new(), |a| a.iter().filter_map(Value::as_str).collect::<Vec<_>>().join(" "));
            t.row(vec![
                text("name"),
                text("folder"),
                text("status"),
                st.get("seconds").and_then(Value::as_f64).map_or("–".into(), |v| format!("{v:.2}")),
                st.get("peak_memory_bytes")
                    .and_then(Value::as_f64)
                    .map_or("–".into(), |v| format!("{:.1}", v / 1048576.0)),
                args,
            ]);
        }
        page.table(&t);
    } else {
        page.note("No summary.json in the run folder: per-stage times and memory are not shown.");
    }
    Ok(())
}

fn lattice_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let lpath = run.path("lattice/lattice.json");
    let l = run.lattice.as_ref().ok_or_else(|| Error::format(&lpath, "missing or not valid JSON"))?;
    let vectors: Vec<Vector3<f64>> = l["vectors"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| {
                    let c: Vec<f64> = v.as_array()?.iter().filter_map(Value::as_f64).collect();
                    (c.len() == 3).then(|| Vector3::new(c[0], c[1], c[2]))
                })
                .collect()
        })
        .unwrap_or_default();
    if vectors.len() != 3 {
        return Err(Error::format(&lpath, "no `vectors` (three 3-vectors)"));
    }
    let k = l["downsample"].as_u64().unwrap_or(1).max(1) as usize;
    let ac = &l["options"]["autocorrelation"];
    let mut opts = AutocorrelationOptions::default();
    if let Some(f) = ac["max_lag_fraction"].as_f64() {
        opts.max_lag_fraction = f;
    }
    if let Ok(d) = serde_json::from_value(ac["detrend"].clone()) {
        opts.detrend = d;
    }
    opts.highpass_sigma = ac["highpass_sigma"].as_f64();
    let real = run.real()?;
    let shape = probe(real, &ReadOptions::default())?.shape;
    let roi = central_box(shape, k);
    let region = read_volume(real, &ReadOptions { roi: Some(roi.clone()), ..ReadOptions::default() })?.into_f32();
    let planes = autocorrelation_planes(region.data.view(), k, &opts, roi.clone())?;
    page.note(&format!(
        "C(d) recomputed from {} (the central {}×{}×{} voxels{}), lattice stage options (detrend {:?}). \
         Crosses: ±a1 red, ±a2 green, ±a3 blue, other lattice points n1 a1 + n2 a2 + n3 a3 yellow, when within {} voxels of the plane.",
        real.display(),
        roi.x.len(),
        roi.y.len(),
        roi.z.len(),
        if k > 1 { format!(", block means of {k}³") } else { String::new() },
        opts.detrend,
        1.5 * k as f64
    ));
    page.begin_figures();
    let colours: [Rgb; 3] = [[230, 40, 40], [40, 200, 60], [50, 110, 240]];
    for (normal, plane) in &planes.planes {
        let ip = InPlane::normal_to(*normal);
        let axis = |a: usize| SliceAxis {
            name: format!("d{}", InPlane::name(a)),
            unit: "voxel".into(),
            start: -((planes.half[a] * k) as f64),
            step: k as f64,
            mm_per_unit: run.mm(a),
        };
        let mut marks = Vec::new();
        let mut numbers = Table::new(&["lag", "d (voxels)", "C"]);
        let near = 1.5 * k as f64;
        let c_at = |d: &Vector3<f64>| -> f64 {
            let idx = |a: usize| (d[a] / k as f64).round() as i64 + planes.half[a] as i64;
            let (r, c) = (idx(ip.row), idx(ip.col));
            if r < 0 || c < 0 || r as usize >= plane.nrows() || c as usize >= plane.ncols() {
                f64::NAN
            } else {
                plane[[r as usize, c as usize]] as f64
            }
        };
        for n1 in -2i32..=2 {
            for n2 in -2i32..=2 {
                for n3 in -2i32..=2 {
                    let n = [n1, n2, n3];
                    let ones = n.iter().map(|x| x.abs()).sum::<i32>();
                    if ones == 0 {
                        continue;
                    }
                    let d = vectors[0] * n1 as f64 + vectors[1] * n2 as f64 + vectors[2] * n3 as f64;
                    if d[*normal].abs() > near {
                        continue;
                    }
                    let at = (d[ip.col], d[ip.row]);
                    if ones == 1 {
                        let i = n.iter().position(|&x| x != 0).unwrap_or(0);
                        marks.push(Mark::Line { points: vec![(0.0, 0.0), at], colour: colours[i], width: 2 });
                        marks.push(Mark::Cross { at, colour: colours[i], size: 6 });
                        let sign = if n[i] > 0 { "" } else { "−" };
                        numbers.row(vec![format!("{sign}a{}", i + 1), vec3(d.as_slice()), num(c_at(&d))]);
                    } else {
                        marks.push(Mark::Cross { at, colour: [240, 220, 40], size: 3 });
                    }
                }
            }
        }
        marks.sort_by_key(|m| matches!(m, Mark::Cross { size: 3, .. }) as u8 ^ 1);
        let (lo, hi, _, _) = stats(plane);
        numbers.row(vec!["plane range".into(), format!("{} … {}", num(lo), num(hi)), String::new()]);
        let name = ["x", "y", "z"][*normal];
        let fig = SliceFigure {
            title: format!("Autocorrelation, plane d{name} = 0"),
            image: plane.view(),
            cols: axis(ip.col),
            rows: axis(ip.row),
            scale: ColourScale {
                map: ColourMap::Grey,
                lo: -0.5,
                hi: 1.0,
                unit: "C (normalised autocorrelation)".into(),
            },
            marks,
            max_side: FIGURE_SIDE,
        };
        add(
            page,
            &format!("autocorrelation_{name}0"),
            &fig,
            "Lattice vectors in this plane and C at their lags:",
            Some(&numbers),
        )?;
    }
    page.end_figures();
    Ok(())
}

/// The unit cell: its samples `[c3][c2][c1]`, its shape, the map from samples to region voxels.
struct Cell {
    samples: Array3<f32>,
    /// `p_voxel = origin + voxel_from_grid · s`.
    voxel_from_grid: Matrix3<f64>,
    origin: Vector3<f64>,
}

impl Cell {
    fn read(run: &Run) -> Result<Cell> {
        let jpath = run.path("cell/cell.json");
        let j = read_json(&jpath)?;
        let m: Vec<f64> = j["voxel_from_grid"]
            .as_array()
            .map(|rows| {
                rows.iter().flat_map(|r| r.as_array().into_iter().flatten().filter_map(Value::as_f64)).collect()
            })
            .unwrap_or_default();
        let o: Vec<f64> =
            j["grid_origin_voxel"].as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
        if m.len() != 9 || o.len() != 3 {
            return Err(Error::format(&jpath, "needs `voxel_from_grid` (3×3) and `grid_origin_voxel` (3)"));
        }
        let samples = read_volume(&run.path("cell/cell.tif"), &ReadOptions::default())?.into_f32().data;
        Ok(Cell { samples, voxel_from_grid: Matrix3::from_row_slice(&m), origin: Vector3::new(o[0], o[1], o[2]) })
    }

    /// Voxels per sample step along cell axis `a`.
    fn step(&self, a: usize) -> f64 {
        self.voxel_from_grid.column(a).norm()
    }

    /// The mid plane normal to cell axis `normal` (0 = c1), as `[row][col]` with the in-plane axes
    /// of [`InPlane`], and its index.
    fn mid_plane(&self, normal: usize) -> (Array2<f32>, usize) {
        let n = self.samples.dim();
        let len = [n.2, n.1, n.0][normal];
        (self.samples.index_axis(Axis(2 - normal), len / 2).to_owned(), len / 2)
    }

    fn axis(&self, a: usize, run: &Run) -> SliceAxis {
        // A sample step along a_c is |column c| voxels; its length in mm when the voxel size is
        // isotropic enough to say so.
        let mm =
            run.voxel_mm.map(|v| self.voxel_from_grid.column(a).component_mul(&Vector3::from(v)).norm() / self.step(a));
        SliceAxis {
            name: format!("along a{}", a + 1),
            unit: "voxel".into(),
            start: 0.0,
            step: self.step(a),
            mm_per_unit: mm,
        }
    }
}

fn cell_slice_figure<'a>(cell: &Cell, run: &Run, normal: usize, plane: &'a Array2<f32>, what: &str) -> SliceFigure<'a> {
    let ip = InPlane::normal_to(normal);
    let lo = quantile(cell.samples.iter().copied(), 0.01);
    let hi = quantile(cell.samples.iter().copied(), 0.99);
    SliceFigure {
        title: format!("{what}, mid plane normal to a{}", normal + 1),
        image: plane.view(),
        cols: cell.axis(ip.col, run),
        rows: cell.axis(ip.row, run),
        scale: ColourScale { map: ColourMap::Grey, lo, hi, unit: "grey level".into() },
        marks: vec![],
        max_side: FIGURE_SIDE,
    }
}

fn cell_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let cell = Cell::read(run)?;
    let (n3, n2, n1) = cell.samples.dim();
    page.note(&format!(
        "cell/cell.tif: {n1} × {n2} × {n3} samples along a1, a2, a3 ({} × {} × {} voxels per sample); axes in voxels along each lattice vector.",
        num(cell.step(0)),
        num(cell.step(1)),
        num(cell.step(2))
    ));
    page.begin_figures();
    for normal in [2, 1, 0] {
        let (plane, i) = cell.mid_plane(normal);
        let fig = cell_slice_figure(&cell, run, normal, &plane, "Unit cell");
        let mut t = stats_table(&plane, "");
        t.rows.insert(0, vec!["sample plane".into(), format!("c{} = {i}", normal + 1)]);
        add(page, &format!("cell_normal_a{}", normal + 1), &fig, "Grey levels of the plane:", Some(&t))?;
    }
    page.end_figures();
    Ok(())
}

fn segment_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let jpath = run.path("segment/cell_yarns.json");
    let model = read_json(&jpath)?;
    let yarns = model["yarns"].as_array().cloned().unwrap_or_default();
    let mut t = Table::new(&[
        "yarn",
        "colour",
        "kind",
        "period",
        "semi-axes (voxels)",
        "harmonics",
        "fit RMS (voxel)",
        "source",
    ]);
    for (i, y) in yarns.iter().enumerate() {
        let f = |k: &str| {
            y[k].as_array().map(|a| a.iter().filter_map(Value::as_f64).collect::<Vec<_>>()).unwrap_or_default()
        };
        let id = y["id"].as_u64().unwrap_or(i as u64) as usize;
        t.row(vec![
            id.to_string(),
            colour_name(palette(id)),
            y["kind"].as_str().unwrap_or("").into(),
            format!("{:?}", f("period").iter().map(|v| *v as i64).collect::<Vec<_>>()),
            f("semi_axes").iter().map(|v| num(*v)).collect::<Vec<_>>().join(" × "),
            y["harmonics"].as_array().map_or(0, Vec::len).to_string(),
            y["fit_rms"].as_f64().map_or("–".into(), num),
            y["source"].as_str().unwrap_or("").into(),
        ]);
    }
    page.table(&t);
    let cell = Cell::read(run)?;
    let lines = crate::yarns::read_csv(&run.path("segment/cell_yarns.csv"))?;
    let grid_from_voxel = cell
        .voxel_from_grid
        .try_inverse()
        .ok_or_else(|| Error::format(run.path("cell/cell.json"), "voxel_from_grid is singular"))?;
    let (n3, n2, n1) = cell.samples.dim();
    let dims = [n1 as f64, n2 as f64, n3 as f64];
    // Each centreline point in cell samples, wrapped into the cell (the cell is periodic).
    let s_of = |p: &Vector3<f64>| -> [f64; 3] {
        let s = grid_from_voxel * (p - cell.origin);
        [0, 1, 2].map(|a| s[a].rem_euclid(dims[a]))
    };
    page.note("Cell yarn centrelines (segment/cell_yarns.csv, wrapped into the cell) where they pass within 1 sample of each mid plane, coloured as in the table.");
    page.begin_figures();
    for normal in [2, 1, 0] {
        let (plane, i) = cell.mid_plane(normal);
        let ip = InPlane::normal_to(normal);
        let mut fig = cell_slice_figure(&cell, run, normal, &plane, "Cell yarns");
        let mut counts = Table::new(&["yarn", "points on the plane"]);
        for y in &lines {
            let pts: Vec<(f64, f64)> = y
                .points
                .iter()
                .map(|p| s_of(&p.coords))
                .filter(|s| (s[normal] - i as f64).abs() <= 1.0)
                .map(|s| (s[ip.col] * cell.step(ip.col), s[ip.row] * cell.step(ip.row)))
                .collect();
            counts.row(vec![y.yarn_id.to_string(), pts.len().to_string()]);
            fig.marks.push(Mark::Dots { points: pts, colour: palette(y.yarn_id as usize), radius: 2 });
        }
        add(
            page,
            &format!("segment_normal_a{}", normal + 1),
            &fig,
            "Centreline samples drawn per yarn:",
            Some(&counts),
        )?;
    }
    let seg = |name: &str| run.path(&format!("segment/{name}"));
    for (name, caption) in [
        ("warp_heatmap.png", "The segment stage's warp correlation heatmap (drawn when a warp needed it): columns are the planes along one period of the yarn; per yarn, the upper panel is the line along the thickness and the lower the line along the width through the path; values from −0.2 (black) to 1 (white); detected points blue, fitted path red."),
        ("weft_heatmap.png", "The segment stage's weft correlation heatmap (Fig. 12): columns are the planes along one period of the weft; per yarn, the upper panel is the line along the thickness and the lower the line along the width through the path; values from −0.2 (black) to 1 (white); detected points blue, fitted path red."),
        ("warp_yarns_3d.png", "The segment stage's 3D view of the cell's warp yarns (Fig. 11)."),
        ("weft_yarns_3d.png", "The segment stage's 3D view of the cell's weft yarns (Fig. 13)."),
    ] {
        if let Ok(png) = std::fs::read(seg(name)) {
            let id = name.trim_end_matches(".png");
            page.figure(id, &png, name, caption, None);
        }
    }
    page.end_figures();
    Ok(())
}

/// The mid plane normal to y of the region, with the axes of the slices there.
fn y_plane(run: &Run) -> Result<(InPlane, usize, [usize; 3])> {
    let shape = run.shape.ok_or_else(|| Error::format(run.path("cell/ideal.tif"), "missing or unreadable"))?;
    Ok((InPlane::normal_to(1), shape[1] / 2, shape))
}

fn voxel_axis(run: &Run, a: usize) -> SliceAxis {
    SliceAxis::voxels(InPlane::name(a), run.mm(a))
}

fn registration_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let (ip, j, _) = y_plane(run)?;
    let real = run.real()?;
    let f = read_slice(&run.path("cell/ideal.tif"), 1, j)?.0;
    let g = read_slice(real, 1, j)?.0;
    let volume = |v: FieldVolume| read_slice(&run.path(&format!("register/{}", v.file_name())), 1, j);
    let corrected = volume(FieldVolume::Corrected)?.0;
    let initial = volume(FieldVolume::InitialDifference)?.0;
    let residual = volume(FieldVolume::Residual)?.0;
    let mesh_path = run.path("register/mesh.vtu");
    let mesh = read_vtu(&mesh_path)?;
    let u = mesh.array(&mesh_path, "u", 3)?;
    let (lo, hi) = (quantile(f.iter().copied(), 0.01), quantile(f.iter().copied(), 0.99));
    let grey = |unit: &str| ColourScale { map: ColourMap::Grey, lo, hi, unit: unit.into() };
    page.begin_figures();
    // The mesh, as cut by the plane, where it lies in f (grey) and where u carries it in g (orange).
    let plain = mesh_trace(&mesh.mesh, ip, j as f64, None);
    let moved = mesh_trace(&mesh.mesh, ip, j as f64, Some(u));
    let segs = |s: &[[(f64, f64); 2]], colour: Rgb, width: u32| -> Vec<Mark> {
        s.iter().map(|seg| Mark::Line { points: seg.to_vec(), colour, width }).collect()
    };
    let mut marks = segs(&plain, [90, 200, 255], 1);
    marks.extend(segs(&moved, [255, 150, 0], 1));
    let umax = u.chunks(3).map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()).fold(0.0, f64::max);
    let m = &mesh.mesh;
    let numbers = Table::key_values(&[
        ("nodes", m.n_nodes().to_string()),
        ("tetrahedra", m.n_elements().to_string()),
        ("hexahedra", format!("{} × {} × {}", m.cells[0], m.cells[1], m.cells[2])),
        ("element size", format!("{} voxels", vec3(&m.spacing))),
        ("largest |u| at a node", format!("{} voxel", num(umax))),
    ]);
    let fig = SliceFigure {
        title: format!("Mesh over g, plane y = {j}"),
        image: g.view(),
        cols: voxel_axis(run, ip.col),
        rows: voxel_axis(run, ip.row),
        scale: grey("grey level (g)"),
        marks,
        max_side: FIGURE_SIDE,
    };
    add(
        page,
        "mesh",
        &fig,
        "Mesh cut by the plane: blue where it lies in f, orange moved by u (x + u(x), in-plane part) onto g.",
        Some(&numbers),
    )?;
    // Convergence (Fig. 7).
    let rows = read_convergence(&run.path("register/convergence.csv"))?;
    let mut series: BTreeMap<usize, Series> = BTreeMap::new();
    let mut t = Table::new(&[
        "stage",
        "length (voxels)",
        "images",
        "iterations",
        "residual RMS start",
        "end",
        "last update (voxel)",
    ]);
    for (n, r) in rows.iter().enumerate() {
        let s = series
            .entry(r.stage)
            .or_insert_with(|| Series { label: format!("l = {} (1/{})", num(r.length), r.factor), points: vec![] });
        s.points.push((n as f64, r.residual_rms));
    }
    for stage in series.keys() {
        let its: Vec<_> = rows.iter().filter(|r| r.stage == *stage).collect();
        let last_update = its.iter().rev().find_map(|r| r.update_norm);
        t.row(vec![
            stage.to_string(),
            num(its[0].length),
            format!("1/{}", its[0].factor),
            its.iter().filter(|r| r.update_norm.is_some()).count().to_string(),
            num(its[0].residual_rms),
            num(its[its.len() - 1].residual_rms),
            last_update.map_or("–".into(), num),
        ]);
    }
    let series: Vec<Series> = series.into_values().collect();
    let png = line_plot_png(
        &series,
        &PlotSpec {
            title: "Residual RMS per regularisation length",
            x_label: "Gauss–Newton iteration (all stages in order)",
            y_label: "residual RMS (grey level)",
            log_y: false,
        },
    )?;
    page.figure(
        "convergence",
        &png,
        "convergence",
        "register/convergence.csv: one series per length (1/k: images averaged over k³ voxels).",
        Some(&t),
    );
    page.end_figures();
    // f, g, corrected g over the residuals (Figs. 8–10).
    page.begin_figures();
    for (id, title, img) in [
        ("f", "f (ideal periodic volume)", &f),
        ("g", "g (real volume)", &g),
        ("corrected", "corrected g, g(x + u(x))", &corrected),
    ] {
        let fig = SliceFigure {
            title: format!("{title}, y = {j}"),
            image: img.view(),
            cols: voxel_axis(run, ip.col),
            rows: voxel_axis(run, ip.row),
            scale: grey("grey level"),
            marks: vec![],
            max_side: FIGURE_SIDE,
        };
        add(
            page,
            id,
            &fig,
            "Grey levels on the plane (f, g and corrected g on one scale: the 1st–99th percentile of f):",
            Some(&stats_table(img, "")),
        )?;
    }
    let limit = quantile(initial.iter().map(|v| v.abs()), 0.99).max(1e-12);
    for (id, title, img, whole) in [
        ("initial_difference", "Residual before, f − g", &initial, run.log.residual.map(|r| r.0)),
        ("residual", "Residual after, f(1 + c) + b − g(x + u)", &residual, run.log.residual.map(|r| r.1)),
    ] {
        let fig = SliceFigure {
            title: format!("{title}, y = {j}"),
            image: img.view(),
            cols: voxel_axis(run, ip.col),
            rows: voxel_axis(run, ip.row),
            scale: ColourScale { map: ColourMap::Signed, lo: -limit, hi: limit, unit: "grey level difference".into() },
            marks: vec![],
            max_side: FIGURE_SIDE,
        };
        let mut t = stats_table(img, "");
        t.rows.push(vec!["RMS, whole region".into(), whole.map_or("–".into(), num)]);
        add(
            page,
            id,
            &fig,
            "Both residuals on one signed scale (±the 99th percentile of |f − g| on the plane):",
            Some(&t),
        )?;
    }
    page.end_figures();
    Ok(())
}

/// One nodal field drawn on the plane: component `comp` of `comps`, on the signed scale ±`limit`.
struct FieldPlot<'a> {
    id: &'a str,
    title: &'a str,
    values: &'a [f64],
    comps: usize,
    comp: usize,
    limit: f64,
    unit: &'a str,
}

fn fields_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let (ip, j, shape) = y_plane(run)?;
    let mesh_path = run.path("register/mesh.vtu");
    let mesh = read_vtu(&mesh_path)?;
    let u = mesh.array(&mesh_path, "u", 3)?;
    let b = mesh.array(&mesh_path, "b", 1)?;
    let c = mesh.array(&mesh_path, "c", 1)?;
    let largest = |v: &[f64]| v.iter().fold(0.0f64, |a, x| a.max(x.abs())).max(1e-12);
    let ulim = largest(u);
    page.note(&format!(
        "P1 interpolation of the nodal fields of register/mesh.vtu on the plane y = {j}; NaN (grey) outside the mesh."
    ));
    page.begin_figures();
    let fields = [
        FieldPlot {
            id: "u_x",
            title: "u_x (displacement along x)",
            values: u,
            comps: 3,
            comp: 0,
            limit: ulim,
            unit: "voxel",
        },
        FieldPlot {
            id: "u_y",
            title: "u_y (displacement along y)",
            values: u,
            comps: 3,
            comp: 1,
            limit: ulim,
            unit: "voxel",
        },
        FieldPlot {
            id: "u_z",
            title: "u_z (displacement along z)",
            values: u,
            comps: 3,
            comp: 2,
            limit: ulim,
            unit: "voxel",
        },
        FieldPlot {
            id: "b",
            title: "b (brightness correction)",
            values: b,
            comps: 1,
            comp: 0,
            limit: largest(b),
            unit: "grey level",
        },
        FieldPlot {
            id: "c",
            title: "c (contrast correction)",
            values: c,
            comps: 1,
            comp: 0,
            limit: largest(c),
            unit: "relative contrast (1)",
        },
    ];
    for FieldPlot { id, title, values, comps, comp, limit: lim, unit } in fields {
        let img = field_on_plane(&mesh.mesh, values, comps, comp, ip, j as f64, shape);
        let nodal: Vec<f64> = values.iter().skip(comp).step_by(comps).copied().collect();
        let (nlo, nhi) = nodal.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let fig = SliceFigure {
            title: format!("{title}, y = {j}"),
            image: img.view(),
            cols: voxel_axis(run, ip.col),
            rows: voxel_axis(run, ip.row),
            scale: ColourScale { map: ColourMap::Signed, lo: -lim, hi: lim, unit: unit.into() },
            marks: vec![],
            max_side: FIGURE_SIDE,
        };
        let mut t = stats_table(&img, unit);
        t.rows.push(vec!["nodal range".into(), format!("{} … {} {unit}", num(nlo), num(nhi))]);
        let caption = if comps == 3 { "On the plane (the three u components on one scale):" } else { "On the plane:" };
        add(page, &format!("field_{id}"), &fig, caption, Some(&t))?;
    }
    page.end_figures();
    Ok(())
}

fn transport_section(run: &Run, page: &mut HtmlPage) -> Result<()> {
    let tpath = run.path("transport/transport.json");
    let t = run.transport.as_ref().ok_or_else(|| Error::format(&tpath, "missing or not valid JSON"))?;
    let yarns = t["yarns"].as_array().cloned().unwrap_or_default();
    // id → (kind, cell yarn, length)
    let table: BTreeMap<u64, (String, usize, f64)> = yarns
        .iter()
        .filter_map(|y| {
            Some((
                y["id"].as_u64()?,
                (
                    y["kind"].as_str()?.to_string(),
                    y["cell_yarn"].as_u64()? as usize,
                    y["length"].as_f64().unwrap_or(0.0),
                ),
            ))
        })
        .collect();
    let mut per_cell: BTreeMap<usize, (String, usize, f64)> = BTreeMap::new();
    for (kind, cy, len) in table.values() {
        let e = per_cell.entry(*cy).or_insert((kind.clone(), 0, 0.0));
        e.1 += 1;
        e.2 += len.max(0.0);
    }
    let mut summary = Table::new(&["cell yarn", "colour", "kind", "whole yarns", "total length (voxels)"]);
    for (cy, (kind, n, len)) in &per_cell {
        summary.row(vec![cy.to_string(), colour_name(palette(*cy)), kind.clone(), n.to_string(), num(*len)]);
    }
    page.table(&summary);
    let lines = crate::yarns::read_csv(&run.path("transport/yarns.csv"))?;
    let real = run.real()?;
    let shape = run.shape.ok_or_else(|| Error::format(run.path("cell/ideal.tif"), "missing or unreadable"))?;
    page.note("Transported centrelines (transport/yarns.csv) within 1 voxel of each mid plane of g, coloured by the cell yarn each whole yarn is a copy of.");
    page.begin_figures();
    for normal in [1usize, 0, 2] {
        let ip = InPlane::normal_to(normal);
        let at = shape[normal] / 2;
        let (g, _) = read_slice(real, normal, at)?;
        let (lo, hi) = (quantile(g.iter().copied(), 0.01), quantile(g.iter().copied(), 0.99));
        let mut by_cell: BTreeMap<usize, Vec<(f64, f64)>> = BTreeMap::new();
        let mut crossing = std::collections::BTreeSet::new();
        for y in &lines {
            let cy = table.get(&(y.yarn_id as u64)).map_or(0, |e| e.1);
            for p in y.points.iter().filter(|p| (p[normal] - at as f64).abs() <= 1.0) {
                by_cell.entry(cy).or_default().push((p[ip.col], p[ip.row]));
                crossing.insert(y.yarn_id);
            }
        }
        let mut counts = Table::new(&["cell yarn", "points drawn"]);
        let mut marks = Vec::new();
        for (cy, pts) in by_cell {
            counts.row(vec![cy.to_string(), pts.len().to_string()]);
            marks.push(Mark::Dots { points: pts, colour: palette(cy), radius: 1 });
        }
        counts.row(vec!["whole yarns".into(), crossing.len().to_string()]);
        let name = InPlane::name(normal);
        let fig = SliceFigure {
            title: format!("Yarns over g, plane {name} = {at}"),
            image: g.view(),
            cols: voxel_axis(run, ip.col),
            rows: voxel_axis(run, ip.row),
            scale: ColourScale { map: ColourMap::Grey, lo, hi, unit: "grey level (g)".into() },
            marks,
            max_side: FIGURE_SIDE,
        };
        add(
            page,
            &format!("yarns_normal_{name}"),
            &fig,
            "Centreline points on the plane per cell yarn:",
            Some(&counts),
        )?;
    }
    page.end_figures();
    let mut overlaps = t["overlaps"].as_array().cloned().unwrap_or_default();
    overlaps.sort_by(|a, b| b["voxels"].as_f64().unwrap_or(0.0).total_cmp(&a["voxels"].as_f64().unwrap_or(0.0)));
    let shared: f64 = overlaps.iter().filter_map(|o| o["voxels"].as_f64()).sum();
    page.paragraph(&format!(
        "Interpenetration: {} touching pairs share {} voxels (transport.json \"overlaps\"); the {} largest:",
        overlaps.len(),
        shared,
        overlaps.len().min(MAX_OVERLAP_ROWS)
    ));
    let mut ot = Table::new(&[
        "yarn a",
        "yarn b",
        "kinds",
        "cell yarns",
        "shared voxels",
        "fraction of a (%)",
        "fraction of b (%)",
    ]);
    for o in overlaps.iter().take(MAX_OVERLAP_ROWS) {
        let (a, b) = (o["a"].as_u64().unwrap_or(0), o["b"].as_u64().unwrap_or(0));
        let info =
            |id: u64| table.get(&id).map_or(("?".to_string(), "?".to_string()), |e| (e.0.clone(), e.1.to_string()));
        let (ia, ib) = (info(a), info(b));
        let pct = |k: &str| o[k].as_f64().map_or("–".into(), |f| num(100.0 * f));
        ot.row(vec![
            a.to_string(),
            b.to_string(),
            format!("{} / {}", ia.0, ib.0),
            format!("{} / {}", ia.1, ib.1),
            o["voxels"].as_u64().unwrap_or(0).to_string(),
            pct("fraction_a"),
            pct("fraction_b"),
        ]);
    }
    page.table(&ot);
    Ok(())
}
