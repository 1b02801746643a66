//! The TexGen-made test weaves of `tests/data/texgen/` (made by `scripts/texgen_weaves.py`): the
//! grey volume rendered from TexGen's labels, the cell stages run on it as a user runs them (the
//! `weavemap lattice`, `cell` and `segment` commands with their default options), and the cell
//! yarns found scored against TexGen's own centrelines and sections.
//!
//! The rendering is what a CT scan of a carbon preform looks like at this resolution, with
//! settings fixed here once and not tuned on any case: matrix 0.30, yarn 0.70 with a fibre texture
//! along the yarn (TexGen's tangent at the voxel; value noise correlated over 8 voxels along the
//! fibres and 1.5 across, 8 % standard deviation), a Gaussian point-spread function of σ = 0.9
//! voxel, white noise of σ = 0.05 (a contrast-to-noise ratio of 8).
//!
//! Partial volume: each voxel's sharp grey level is the matrix plus its yarn fraction (TexGen's
//! point query on a 3 × 3 × 3 sub-grid of the voxel, `fraction.raw.gz`) times the textured yarn's
//! contrast, as a scan integrates the voxel; a voxel whose centre is in the matrix takes the texture
//! of its nearest neighbour inside a yarn. This replaced the rendering from the labels at the voxel
//! centres (still used for a case without `fraction.raw.gz`): with the layers tilted only 2–4° from
//! the voxel planes, centre sampling placed every yarn boundary normal to y to within ±0.5 voxel by
//! the grid, so two copies of the weave matched only when the vector between them was a whole
//! number of voxels in y (the noise-free labels shifted by a lattice vector left 0.004–0.010 of
//! their variance for vectors within 0.2 voxel of whole in y, 0.06–0.10 for vectors 0.3–0.42 off),
//! a bias no scan has that made `weavemap lattice` take wrong cells (BENCHMARKS.md, "The lattice on
//! the TexGen weaves").

#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Point3, Vector3};
use ndarray::Array3;
use serde::Deserialize;
use weavemap::lattice::Lattice;
use weavemap::segment::yarn_model::{CellModel, YarnModel};
use weavemap::volume::Volume;
use weavemap::yarns::YarnKind;

/// Grey level of the matrix and of the yarns in the sharp image.
pub const MATRIX: f32 = 0.30;
pub const YARN: f32 = 0.70;
/// Point-spread function σ and noise σ.
pub const PSF_SIGMA: f64 = 0.9;
pub const NOISE_SIGMA: f64 = 0.05;
/// Fibre texture: relative standard deviation, correlation lengths along and across, voxels.
pub const TEXTURE: f64 = 0.08;
pub const TEXTURE_ALONG: f64 = 8.0;
pub const TEXTURE_ACROSS: f64 = 1.5;

#[derive(Debug, Deserialize)]
pub struct TruthLattice {
    pub vectors: [[f64; 3]; 3],
    pub origin: [f64; 3],
}

#[derive(Debug, Deserialize)]
pub struct TruthYarn {
    pub texgen_index: usize,
    pub label: u8,
    pub kind: YarnKind,
    pub period: [i32; 3],
    pub section: String,
    pub semi_axes: [f64; 2],
    pub centreline: Vec<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
pub struct Truth {
    pub name: String,
    pub shape: [usize; 3],
    pub lattice: TruthLattice,
    pub yarn_volume_fraction: f64,
    pub yarns: Vec<TruthYarn>,
}

/// The folder of the committed cases (`WEAVEMAP_TEXGEN_DATA` names another, e.g. freshly made).
pub fn data_dir() -> PathBuf {
    match std::env::var_os("WEAVEMAP_TEXGEN_DATA") {
        Some(dir) => PathBuf::from(dir),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/texgen"),
    }
}

/// The case names, sorted.
pub fn case_names() -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(data_dir())
        .expect("tests/data/texgen")
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("truth.json").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

pub fn read_truth(name: &str) -> Truth {
    let path = data_dir().join(name).join("truth.json");
    serde_json::from_str(&std::fs::read_to_string(&path).expect("truth.json")).expect("valid truth.json")
}

/// The label volume `[z][y][x]`: 0 the matrix, 1 + TexGen's yarn index.
pub fn read_labels(name: &str, shape: [usize; 3]) -> Array3<u8> {
    let path = data_dir().join(name).join("labels.raw.gz");
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&path).expect("labels.raw.gz"))
        .read_to_end(&mut bytes)
        .expect("gzip");
    Array3::from_shape_vec((shape[2], shape[1], shape[0]), bytes).expect("labels of the truth's shape")
}

/// The yarn tangents `[z][y][x][3]` (unit, image coordinates; zero in the matrix).
pub fn read_tangents(name: &str, shape: [usize; 3]) -> ndarray::Array4<f32> {
    let path = data_dir().join(name).join("tangents.raw.gz");
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&path).expect("tangents.raw.gz"))
        .read_to_end(&mut bytes)
        .expect("gzip");
    let values: Vec<f32> = bytes.iter().map(|&b| (b as i8) as f32 / 127.0).collect();
    ndarray::Array4::from_shape_vec((shape[2], shape[1], shape[0], 3), values).expect("tangents of the truth's shape")
}

/// Separable Gaussian blur of σ voxels, clamped at the faces.
fn blur(a: &mut Array3<f32>, sigma: f64) {
    let r = (3.0 * sigma).ceil() as isize;
    let w: Vec<f32> = (-r..=r).map(|k| (-(k * k) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let s: f32 = w.iter().sum();
    let w: Vec<f32> = w.iter().map(|v| v / s).collect();
    for axis in 0..3 {
        let src = a.clone();
        let n = a.shape()[axis] as isize;
        ndarray::Zip::indexed(&mut *a).par_for_each(|(z, y, x), out| {
            let mut acc = 0.0;
            for (k, wk) in w.iter().enumerate() {
                let mut idx = [z as isize, y as isize, x as isize];
                idx[axis] = (idx[axis] + k as isize - r).clamp(0, n - 1);
                acc += wk * src[[idx[0] as usize, idx[1] as usize, idx[2] as usize]];
            }
            *out = acc;
        });
    }
}

/// The yarn fraction `[z][y][x]` × 255 of each voxel (`fraction.raw.gz`, TexGen's point query on a
/// 3 × 3 × 3 sub-grid of the voxel), or `None` for a case written without it.
pub fn read_fraction(name: &str, shape: [usize; 3]) -> Option<Array3<u8>> {
    let path = data_dir().join(name).join("fraction.raw.gz");
    let file = std::fs::File::open(&path).ok()?;
    let mut bytes = Vec::new();
    flate2::read::GzDecoder::new(file).read_to_end(&mut bytes).expect("gzip");
    Some(Array3::from_shape_vec((shape[2], shape[1], shape[0]), bytes).expect("fraction of the truth's shape"))
}

/// The grey volume of case `name` as the tests and examples use it: [`render`] of its labels,
/// tangents and (where the case has it) its yarn fraction, noise seed 1.
pub fn render_case(name: &str) -> Array3<f32> {
    let truth = read_truth(name);
    let labels = read_labels(name, truth.shape);
    let fraction = read_fraction(name, truth.shape);
    render(&labels, &read_tangents(name, truth.shape), fraction.as_ref(), 1)
}

/// The yarn whose texture a voxel takes: its own label and tangent when its centre is in a yarn,
/// else those of the nearest of its 26 neighbours whose centre is (faces first, then edges, then
/// corners); `None` when no neighbour's centre is in a yarn.
fn texture_source(labels: &Array3<u8>, (z, y, x): (usize, usize, usize)) -> Option<(usize, usize, usize)> {
    if labels[[z, y, x]] != 0 {
        return Some((z, y, x));
    }
    let (nz, ny, nx) = labels.dim();
    for order in 1..=3 {
        for dz in -1isize..=1 {
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    if dz.abs() + dy.abs() + dx.abs() != order {
                        continue;
                    }
                    let (k, j, i) = (z as isize + dz, y as isize + dy, x as isize + dx);
                    if k < 0 || j < 0 || i < 0 || k >= nz as isize || j >= ny as isize || i >= nx as isize {
                        continue;
                    }
                    if labels[[k as usize, j as usize, i as usize]] != 0 {
                        return Some((k as usize, j as usize, i as usize));
                    }
                }
            }
        }
    }
    None
}

/// The grey volume of a case (see the module documentation); `seed` picks the noise.
///
/// With the yarn fraction `f` of each voxel (`fraction`, × 255): `g = M + f · (Y (1 + T τ) − M)`,
/// the matrix level `M`, the yarn level `Y`, the fibre texture `τ` (unit standard deviation, along
/// the tangent of the yarn [`texture_source`] picks) of relative strength `T`; then the PSF blur and
/// the noise. Without it (`None`), `f` is 1 where the voxel's centre is in a yarn, else 0.
pub fn render(
    labels: &Array3<u8>,
    tangents: &ndarray::Array4<f32>,
    fraction: Option<&Array3<u8>>,
    seed: u64,
) -> Array3<f32> {
    let mut a = Array3::from_shape_fn(labels.dim(), |(z, y, x)| {
        let f = match fraction {
            Some(f) => f[[z, y, x]] as f32 / 255.0,
            None => (labels[[z, y, x]] != 0) as u8 as f32,
        };
        if f == 0.0 {
            return MATRIX;
        }
        let texture = match texture_source(labels, (z, y, x)) {
            Some(src) => {
                let l = labels[src];
                let (k, j, i) = src;
                let t =
                    Vector3::new(tangents[[k, j, i, 0]], tangents[[k, j, i, 1]], tangents[[k, j, i, 2]]).cast::<f64>();
                let t = if t.norm() > 0.5 { t.normalize() } else { Vector3::x() };
                let p = Vector3::new(x as f64, y as f64, z as f64);
                let along = t * p.dot(&t);
                let q = along / TEXTURE_ALONG + (p - along) / TEXTURE_ACROSS;
                // value_noise has a standard deviation of about 0.3.
                weavemap::synth::noise::value_noise(seed ^ (l as u64) << 8, [q.x, q.y, q.z]) / 0.3
            }
            None => 0.0,
        };
        let yarn = YARN * (1.0 + (TEXTURE * texture) as f32);
        if f == 1.0 {
            yarn
        } else {
            MATRIX + f * (yarn - MATRIX)
        }
    });
    blur(&mut a, PSF_SIGMA);
    let mut rng = super_rng(seed);
    a.mapv_inplace(|v| v + (NOISE_SIGMA * rng.normal()) as f32);
    a
}

/// A small deterministic normal generator (xorshift64* and Box–Muller).
pub struct Rng(u64);
fn super_rng(seed: u64) -> Rng {
    Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
}
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-300), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The `weavemap` binary: cargo's for a test, the one beside `examples/` for an example.
fn weavemap_binary() -> PathBuf {
    match option_env!("CARGO_BIN_EXE_weavemap") {
        Some(path) => PathBuf::from(path),
        None => {
            let exe = std::env::current_exe().expect("the running example");
            exe.parent().and_then(Path::parent).expect("target/<profile>/examples").join("weavemap")
        }
    }
}

fn weavemap(args: &[&str]) -> Result<(), String> {
    let out = Command::new(weavemap_binary()).arg("-q").args(args).output().map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("weavemap {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr)))
    }
}

/// Renders the case into `dir/real.tif` and runs `weavemap cell` on TexGen's lattice into
/// `dir/cell`, returning the cell folder.
pub fn cell_on_true_lattice(name: &str, dir: &Path) -> Result<weavemap::cell::cell_folder::CellFolder, String> {
    let truth = read_truth(name);
    let grey = render_case(name);
    let real = dir.join("real.tif");
    weavemap::volume::io::write_volume(&real, &Volume::new(grey)).map_err(|e| e.to_string())?;
    let p = |s: &str| dir.join(s).to_string_lossy().into_owned();
    let json = serde_json::json!({"vectors": truth.lattice.vectors, "origin": truth.lattice.origin});
    std::fs::write(dir.join("lattice.json"), json.to_string()).map_err(|e| e.to_string())?;
    weavemap(&["cell", &p("real.tif"), "--lattice", &p("lattice.json"), "--out", &p("cell")])?;
    weavemap::cell::cell_folder::read_cell_folder(&dir.join("cell")).map_err(|e| e.to_string())
}

/// What the cell stages found on a case.
pub struct Found {
    pub lattice: Lattice,
    pub model: CellModel,
    pub seconds: f64,
}

/// Where the cell's lattice comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatticeSource {
    /// `weavemap lattice` on the volume, as a user runs it.
    Found,
    /// TexGen's, to look at the segmentation alone.
    Truth,
}

/// Renders the case into `dir/real.tif`, runs `weavemap lattice` on it with its defaults into
/// `dir/lattice` and returns the lattice it wrote.
pub fn run_lattice(name: &str, dir: &Path) -> Result<Lattice, String> {
    let grey = render_case(name);
    let real = dir.join("real.tif");
    weavemap::volume::io::write_volume(&real, &Volume::new(grey)).map_err(|e| e.to_string())?;
    let p = |s: &str| dir.join(s).to_string_lossy().into_owned();
    weavemap(&["lattice", &p("real.tif"), "--out", &p("lattice")])?;
    let text = std::fs::read_to_string(dir.join("lattice/lattice.json")).map_err(|e| e.to_string())?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let vectors: [[f64; 3]; 3] = serde_json::from_value(v["vectors"].clone()).map_err(|e| e.to_string())?;
    Lattice::new(vectors, [0.0; 3]).map_err(|e| e.to_string())
}

/// Renders the case into `dir/real.tif` and runs `weavemap lattice` (or takes the true lattice),
/// `cell` and `segment` with their defaults (plus `extra_segment_args`) into `dir`.
pub fn run_cell_stages(
    name: &str,
    dir: &Path,
    lattice: LatticeSource,
    extra_segment_args: &[&str],
) -> Result<Found, String> {
    let truth = read_truth(name);
    let grey = render_case(name);
    let real = dir.join("real.tif");
    weavemap::volume::io::write_volume(&real, &Volume::new(grey)).map_err(|e| e.to_string())?;
    let p = |s: &str| dir.join(s).to_string_lossy().into_owned();
    let t0 = std::time::Instant::now();
    match lattice {
        LatticeSource::Found => weavemap(&["lattice", &p("real.tif"), "--out", &p("lattice")])?,
        LatticeSource::Truth => {
            std::fs::create_dir_all(dir.join("lattice")).map_err(|e| e.to_string())?;
            let json = serde_json::json!({"vectors": truth.lattice.vectors, "origin": truth.lattice.origin});
            std::fs::write(dir.join("lattice/lattice.json"), json.to_string()).map_err(|e| e.to_string())?;
        }
    }
    weavemap(&["cell", &p("real.tif"), "--lattice", &p("lattice/lattice.json"), "--out", &p("cell")])?;
    let (cell_dir, seg_dir) = (p("cell"), p("segment"));
    let mut seg = vec!["segment", &cell_dir, "--out", &seg_dir];
    seg.extend_from_slice(extra_segment_args);
    weavemap(&seg)?;
    let seconds = t0.elapsed().as_secs_f64();
    let model = CellModel::read_json(&dir.join("segment/cell_yarns.json")).map_err(|e| e.to_string())?;
    Ok(Found { lattice: model.lattice.clone(), model, seconds })
}

/// One truth yarn against the found yarn it is matched to.
#[derive(Debug, Clone)]
pub struct YarnScore {
    /// The TexGen yarn (the first of its class when the found cell is smaller than TexGen's).
    pub truth: usize,
    pub kind: YarnKind,
    pub found: Option<u32>,
    /// RMS over TexGen's centreline of the distance to the found yarn's nearest lattice image.
    pub rms: f64,
    pub period_ok: bool,
    /// Relative errors of the width and thickness semi-axes.
    pub semi_error: [f64; 2],
}

impl YarnScore {
    /// One line per truth yarn, for the logs of the test and the example.
    pub fn line(&self, case: &str) -> String {
        format!(
            "  {case} truth {} {}: found {:?} rms {:.2} period {} semi {:+.0}% {:+.0}%",
            self.truth,
            self.kind,
            self.found,
            self.rms,
            self.period_ok,
            100.0 * self.semi_error[0],
            100.0 * self.semi_error[1]
        )
    }
}

/// The case's score.
#[derive(Debug, Clone)]
pub struct CaseScore {
    pub name: String,
    /// Found cell volume over TexGen's (1/k when the weave repeats k times in TexGen's cell).
    pub volume_ratio: f64,
    /// The found lattice is the weave's: TexGen's lattice is a sub-lattice of it, and every
    /// found lattice vector carries every TexGen yarn onto a TexGen yarn of its kind.
    pub lattice_right: bool,
    /// (found, true) yarns per kind in the found cell.
    pub warps: (usize, usize),
    pub wefts: (usize, usize),
    pub yarns: Vec<YarnScore>,
}

impl CaseScore {
    pub fn passes(&self, rms_limit: f64, semi_limit: f64) -> bool {
        self.lattice_right
            && self.warps.0 == self.warps.1
            && self.wefts.0 == self.wefts.1
            && self.yarns.iter().all(|y| {
                y.found.is_some()
                    && y.period_ok
                    && y.rms <= rms_limit
                    && y.semi_error.iter().all(|e| e.abs() <= semi_limit)
            })
    }

    pub fn worst_rms(&self) -> f64 {
        self.yarns.iter().map(|y| y.rms).fold(0.0, f64::max)
    }

    pub fn worst_semi(&self) -> f64 {
        self.yarns.iter().flat_map(|y| y.semi_error).map(f64::abs).fold(0.0, f64::max)
    }

    /// One line of the table in BENCHMARKS.md.
    pub fn row(&self) -> String {
        let mean_rms = self.yarns.iter().map(|y| y.rms).sum::<f64>() / self.yarns.len().max(1) as f64;
        format!(
            "| {} | {} ({:.2}) | {}/{} | {}/{} | {:.2} / {:.2} | {:.0} % |",
            self.name,
            if self.lattice_right { "right" } else { "wrong" },
            self.volume_ratio,
            self.warps.0,
            self.warps.1,
            self.wefts.0,
            self.wefts.1,
            mean_rms,
            self.worst_rms(),
            100.0 * self.worst_semi()
        )
    }
}

fn is_integer_combination(basis: &Lattice, v: &Vector3<f64>) -> bool {
    let s = basis.cell_from_voxel() * v;
    s.iter().all(|c| (c - c.round()).abs() < 0.08)
}

/// The lattice vectors `n₁a₁ + n₂a₂ + n₃a₃`, `|nᵢ| ≤ 2`.
fn shifts(lattice: &Lattice) -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    for i in -2..=2 {
        for j in -2..=2 {
            for k in -2..=2 {
                out.push(lattice.a(0) * i as f64 + lattice.a(1) * j as f64 + lattice.a(2) * k as f64);
            }
        }
    }
    out
}

/// RMS over the points `a` of the distance to the nearest point of `dense` shifted by any of
/// `shifts`.
fn rms_to_images(a: &[Point3<f64>], dense: &[Point3<f64>], shifts: &[Vector3<f64>]) -> f64 {
    let mut sum = 0.0;
    for p in a {
        let mut best = f64::INFINITY;
        for s in shifts {
            let q = p + s;
            for d in dense {
                best = best.min((q - d).norm_squared());
            }
        }
        sum += best;
    }
    (sum / a.len() as f64).sqrt()
}

fn points(line: &[[f64; 3]]) -> Vec<Point3<f64>> {
    line.iter().map(|p| Point3::from(*p)).collect()
}

/// TexGen's centreline over three periods, densified to ≤ 0.25 voxel spacing.
fn dense_truth(y: &TruthYarn) -> Vec<Point3<f64>> {
    let one = points(&y.centreline);
    let period = one[one.len() - 1] - one[0];
    let mut out = Vec::new();
    for rep in -1..=1 {
        let shift = period * rep as f64;
        for w in one.windows(2) {
            let n = ((w[1] - w[0]).norm() / 0.25).ceil().max(1.0) as usize;
            for k in 0..n {
                out.push(w[0] + (w[1] - w[0]) * (k as f64 / n as f64) + shift);
            }
        }
    }
    out
}

/// The RMS distance from TexGen's centreline to the nearest lattice image of the found yarn.
pub fn centreline_rms(lattice: &Lattice, truth: &TruthYarn, y: &YarnModel) -> f64 {
    let n = 4 * y.samples_per_voxel();
    let dense: Vec<Point3<f64>> = (0..3 * n).map(|k| y.point(k as f64 / n as f64 - 1.0)).collect();
    let pts = points(&truth.centreline[..truth.centreline.len() - 1]);
    rms_to_images(&pts, &dense, &shifts(lattice))
}

/// Classes of TexGen's yarns that are one yarn of the found cell: `class[i]` is the first yarn
/// of yarn `i`'s class; `None` when a found lattice vector carries a yarn onto no yarn.
fn classes(truth: &Truth, t: &Lattice, found: &Lattice) -> Option<Vec<usize>> {
    let t_shifts = shifts(t);
    let dense: Vec<Vec<Point3<f64>>> = truth.yarns.iter().map(dense_truth).collect();
    let mut class: Vec<usize> = (0..truth.yarns.len()).collect();
    fn root(c: &mut [usize], i: usize) -> usize {
        let mut r = i;
        while c[r] != r {
            r = c[r];
        }
        c[i] = r;
        r
    }
    for (i, y) in truth.yarns.iter().enumerate() {
        let pts = points(&y.centreline[..y.centreline.len() - 1]);
        for axis in 0..3 {
            let moved: Vec<Point3<f64>> = pts.iter().map(|p| p + found.a(axis)).collect();
            let onto = truth
                .yarns
                .iter()
                .enumerate()
                .filter(|(_, z)| z.kind == y.kind)
                .map(|(j, _)| (j, rms_to_images(&moved, &dense[j], &t_shifts)))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            if onto.1 > 0.5 {
                return None;
            }
            let (a, b) = (root(&mut class, i), root(&mut class, onto.0));
            class[a.max(b)] = a.min(b);
        }
    }
    Some((0..class.len()).map(|i| root(&mut class, i)).collect())
}

/// Whether `found` is the weave's lattice (the test of [`CaseScore::lattice_right`]): TexGen's
/// lattice is a sub-lattice of it and each of its vectors carries every TexGen yarn onto one of
/// its kind.
pub fn lattice_right(name: &str, found: &Lattice) -> bool {
    let truth = read_truth(name);
    let t = Lattice::new(truth.lattice.vectors, truth.lattice.origin).expect("the truth's lattice");
    (0..3).all(|i| is_integer_combination(found, &t.a(i))) && classes(&truth, &t, found).is_some()
}

/// Scores what the cell stages found against the truth of the case.
pub fn score(name: &str, found: &Found) -> CaseScore {
    let truth = read_truth(name);
    let t = Lattice::new(truth.lattice.vectors, truth.lattice.origin).expect("the truth's lattice");
    let volume_ratio = found.lattice.cell_volume() / t.cell_volume();
    let sub_lattice = (0..3).all(|i| is_integer_combination(&found.lattice, &t.a(i)));
    let classes = if sub_lattice { classes(&truth, &t, &found.lattice) } else { None };
    let lattice_right = classes.is_some();
    // The yarns to find: one per class on the right lattice, else every TexGen yarn.
    let wanted: Vec<usize> = match &classes {
        Some(c) => (0..c.len()).filter(|&i| c[i] == i).collect(),
        None => (0..truth.yarns.len()).collect(),
    };
    let images = if lattice_right { found.lattice.clone() } else { t.clone() };
    let count = |k: YarnKind| {
        (
            found.model.yarns.iter().filter(|y| y.kind == k).count(),
            wanted.iter().filter(|&&i| truth.yarns[i].kind == k).count(),
        )
    };
    let mut used = vec![false; found.model.yarns.len()];
    let mut yarns = Vec::new();
    for &ti in &wanted {
        let ty = &truth.yarns[ti];
        let best = found
            .model
            .yarns
            .iter()
            .enumerate()
            .filter(|(j, y)| !used[*j] && y.kind == ty.kind)
            .map(|(j, y)| (j, centreline_rms(&images, ty, y)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let score = match best {
            Some((j, rms)) => {
                used[j] = true;
                let y = &found.model.yarns[j];
                let p_truth = Vector3::from(*ty.centreline.last().unwrap()) - Vector3::from(ty.centreline[0]);
                let p_found = Vector3::from(y.period_vector);
                // On a cell smaller than TexGen's the yarn's period may be a fraction of TexGen's.
                let m = (p_truth.norm() / p_found.norm()).round().max(1.0);
                let period_ok = (p_found * m - p_truth).norm() < 1.0 || (p_found * m + p_truth).norm() < 1.0;
                YarnScore {
                    truth: ti,
                    kind: ty.kind,
                    found: Some(y.id),
                    rms,
                    period_ok,
                    semi_error: [0, 1].map(|i| y.semi_axes[i] / ty.semi_axes[i] - 1.0),
                }
            }
            None => YarnScore {
                truth: ti,
                kind: ty.kind,
                found: None,
                rms: f64::INFINITY,
                period_ok: false,
                semi_error: [f64::INFINITY; 2],
            },
        };
        yarns.push(score);
    }
    CaseScore {
        name: name.to_string(),
        volume_ratio,
        lattice_right,
        warps: count(YarnKind::Warp),
        wefts: count(YarnKind::Weft),
        yarns,
    }
}

/// TexGen's family of every sample of a cell (`[c₃][c₂][c₁]` on `grid`, counted from cell
/// `anchor`), as [`weavemap::segment::orientation_families::Family`] values: the label at the
/// sample's nearest voxel; a warp sample whose tangent leaves the layers (normal `n` of TexGen's
/// a3 × a1) by more than 30° a binder's; matrix outside the volume.
pub fn true_families(name: &str, grid: &weavemap::cell::CellGrid, anchor: weavemap::cell::CellIndex) -> Array3<u8> {
    use weavemap::segment::orientation_families::Family;
    let truth = read_truth(name);
    let labels = read_labels(name, truth.shape);
    let tangents = read_tangents(name, truth.shape);
    let (warp, weft) = texgen_directions(&truth);
    let n = warp.cross(&weft).normalize();
    let kind_of = |l: u8| truth.yarns.iter().find(|y| y.label == l).map(|y| y.kind);
    let start = grid.cell_start(anchor);
    let v_from_g = grid.voxel_from_grid();
    Array3::from_shape_fn(grid.dim(), |(k, j, i)| {
        let p = start + v_from_g * Vector3::new(i as f64, j as f64, k as f64);
        let v = [p.x.round(), p.y.round(), p.z.round()];
        if v.iter().zip(truth.shape).any(|(&c, s)| c < 0.0 || c >= s as f64) {
            return Family::Matrix as u8;
        }
        let (x, y, z) = (v[0] as usize, v[1] as usize, v[2] as usize);
        let family = match kind_of(labels[[z, y, x]]) {
            None => Family::Matrix,
            Some(YarnKind::Weft) => Family::Weft,
            Some(YarnKind::Warp) => {
                let tg = Vector3::new(tangents[[z, y, x, 0]], tangents[[z, y, x, 1]], tangents[[z, y, x, 2]]);
                if (tg.cast::<f64>().dot(&n)).abs() > 0.5 {
                    Family::Binder
                } else {
                    Family::Warp
                }
            }
        };
        family as u8
    })
}

/// TexGen's warp and weft directions: its a3 and a1, unit.
pub fn texgen_directions(truth: &Truth) -> (Vector3<f64>, Vector3<f64>) {
    let t = Lattice::new(truth.lattice.vectors, truth.lattice.origin).expect("TexGen's lattice");
    (t.a(2).normalize(), t.a(0).normalize())
}

/// A classification of the yarn samples against TexGen's families.
#[derive(Debug, Clone, Copy, Default)]
pub struct ClassificationScore {
    /// Yarn samples (grey level at or above the threshold and a yarn in TexGen's labels).
    pub samples: usize,
    /// Of those, the share given a family (warp, weft or binder).
    pub classified: f64,
    /// Of the classified, the share given the right kind (warps and binders are both the warps'
    /// kind).
    pub right: f64,
    /// `confusion[true][found]`: true warp, weft, binder against found matrix, warp, weft,
    /// binder, ambiguous.
    pub confusion: [[usize; 5]; 3],
}

/// Scores `found` (family labels of the cell's samples) against `truth` (from
/// [`true_families`]) over the samples of `cell` at or above `threshold`.
pub fn classification_score(
    cell: &Array3<f32>,
    threshold: f32,
    truth: &Array3<u8>,
    found: &Array3<u8>,
) -> ClassificationScore {
    use weavemap::segment::orientation_families::Family;
    let mut confusion = [[0usize; 5]; 3];
    for ((idx, &t), &f) in truth.indexed_iter().zip(found.iter()) {
        if t == Family::Matrix as u8 || cell[idx].is_nan() || cell[idx] < threshold {
            continue;
        }
        confusion[t as usize - 1][f as usize] += 1;
    }
    let samples: usize = confusion.iter().flatten().sum();
    let classified: usize = confusion.iter().map(|r| r[1] + r[2] + r[3]).sum();
    let right = confusion[0][1] + confusion[0][3] + confusion[1][2] + confusion[2][1] + confusion[2][3];
    ClassificationScore {
        samples,
        classified: classified as f64 / samples.max(1) as f64,
        right: right as f64 / classified.max(1) as f64,
        confusion,
    }
}
