//! What a registration leaves behind, all inside one output folder:
//!
//! - `mesh.vtu`: the mesh with point data `u` (3 components, voxels), `b`, `c` and cell data
//!   `residual` (RMS residual per element);
//! - `residual.tif`: `R(x) = f(x)(1 + c(x)) + b(x) − g(x + u(x))` after registration;
//! - `initial_difference.tif`: `f(x) − g(x)` before it;
//! - `corrected.tif`: the corrected real volume `g(x + u(x))` on the reference grid;
//! - `convergence.csv` (`stage,length,iteration,update_norm,residual_rms,factor,functional_rms`:
//!   update norms in voxels of the full-resolution volume, the residual on the stage's images,
//!   `factor` the stage's image-pyramid factor, `functional_rms` the stage's functional
//!   `√((Σ r² + pᵀ R p) / n)`, which decreases within a stage) and `convergence.png`, the residual against the iteration
//!   coloured by stage.

use std::io::Write;
use std::path::{Path, PathBuf};

use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

use super::block::VoxelBox;
use super::cubic_sampler::{CubicCoefficients, LANES};
use super::functional::DvcImages;
use super::gauss_newton::IterationRecord;
use super::halo_prefilter::{halo_planes, read_range, slab_coefficients, HALO_TOLERANCE};
use super::region_images::RegionImages;
use super::schedule::{NodalFields, Registration};
use crate::atomic::{create_dir, write_atomic};
use crate::error::{Error, Result};
use crate::mesh::vtu::{write_vtu, DataArray};
use crate::mesh::StructuredTetMesh;
use crate::report::plot::{line_plot, PlotSpec, Series};
use crate::volume::io::{SlabWriteOptions, SlabWriter};
use crate::volume::VolumeMeta;

/// Which volume to compute on the reference grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldVolume {
    /// `f(1 + c) + b − g(x + u)` (0 outside the mesh).
    Residual,
    /// `f − g`.
    InitialDifference,
    /// `g(x + u)` (`g(x)` outside the mesh).
    Corrected,
}

impl FieldVolume {
    /// The three volumes, in the order of [`field_volumes_slabs`]' slabs.
    pub const ALL: [FieldVolume; 3] = [FieldVolume::Residual, FieldVolume::InitialDifference, FieldVolume::Corrected];

    fn index(self) -> usize {
        self as usize
    }

    /// The file the volume is written to.
    pub fn file_name(self) -> &'static str {
        match self {
            FieldVolume::Residual => "residual.tif",
            FieldVolume::InitialDifference => "initial_difference.tif",
            FieldVolume::Corrected => "corrected.tif",
        }
    }
}

impl std::str::FromStr for FieldVolume {
    type Err = String;

    /// `residual`, `initial_difference` or `corrected`.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim() {
            "residual" => Ok(FieldVolume::Residual),
            "initial_difference" => Ok(FieldVolume::InitialDifference),
            "corrected" => Ok(FieldVolume::Corrected),
            other => Err(format!("`{other}` is not a result volume (residual, initial_difference or corrected)")),
        }
    }
}

/// Computes `which` at every reference voxel.
pub fn field_volume(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    which: FieldVolume,
) -> Array3<f32> {
    let [nx, ny, nz] = images.shape();
    let mut out: [Array3<f32>; 3] = std::array::from_fn(|_| Array3::zeros((nz, ny, nx)));
    field_planes(images.reference.view(), images.origin[2], &images.g, mesh, fields, &mut out);
    out.into_iter().nth(which.index()).expect("three volumes")
}

/// [`field_volume`] over the region's images, whole or plane range by plane range (see
/// [`field_volumes_slabs`]).
pub fn field_volume_region(
    images: &RegionImages,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    which: FieldVolume,
) -> Result<Array3<f32>> {
    if let Some(whole) = images.as_whole() {
        return Ok(field_volume(whole, mesh, fields, which));
    }
    let [nx, ny, nz] = images.shape();
    let mut out = Array3::<f32>::zeros((nz, ny, nx));
    field_volumes_slabs(images, mesh, fields, &mut |k0, planes| {
        let p = &planes[which.index()];
        out.slice_mut(ndarray::s![k0..k0 + p.dim().0, .., ..]).assign(p);
        Ok(())
    })?;
    Ok(out)
}

/// Planes of voxels in each slab of [`field_volumes_slabs`].
pub const FIELD_SLAB_PLANES: usize = 32;

/// The three volumes of [`FieldVolume::ALL`] at the region's voxels, [`FIELD_SLAB_PLANES`]
/// z-planes at a time, handed to `sink` in order with the first plane's index. Each voxel is
/// located in the mesh once and `g` sampled at `x` and at `x + u(x)` once for all three. By
/// blocks, each slab's `f` (from the source) and `g` (its planes, prefiltered with the halo of
/// [`super::halo_prefilter`]) are made, used and dropped, so the region is never held; on whole
/// images the slabs are cut from the held `f` and `g`.
pub fn field_volumes_slabs(
    images: &RegionImages,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    sink: &mut dyn FnMut(usize, [Array3<f32>; 3]) -> Result<()>,
) -> Result<()> {
    let [nx, ny, nz] = images.shape();
    let new_slab = |planes: usize| -> [Array3<f32>; 3] { std::array::from_fn(|_| Array3::zeros((planes, ny, nx))) };
    let source = match (images.as_whole(), images.source()) {
        (Some(whole), _) => {
            for k0 in (0..nz).step_by(FIELD_SLAB_PLANES) {
                let k1 = (k0 + FIELD_SLAB_PLANES).min(nz);
                let mut out = new_slab(k1 - k0);
                let f = whole.reference.slice(ndarray::s![k0..k1, .., ..]);
                field_planes(f, whole.origin[2] + k0, &whole.g, mesh, fields, &mut out);
                sink(k0, out)?;
            }
            return Ok(());
        }
        (None, Some(source)) => source,
        (None, None) => unreachable!("region images are whole or blocked"),
    };
    let g_shape = images.g_shape();
    let uz = fields.u.iter().map(|u| u[2]);
    let (lo, hi) = uz.fold((0.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    for k0 in (0..nz).step_by(FIELD_SLAB_PLANES) {
        let k1 = (k0 + FIELD_SLAB_PLANES).min(nz);
        let vbox = VoxelBox { origin: [0, 0, k0], shape: [nx, ny, k1 - k0] };
        let f = source.fill_values(vbox)?;
        let clampz = |v: f64| v.clamp(0.0, g_shape[2] as f64) as usize;
        let z0 = clampz((k0 as f64 + lo).floor() - 2.0).min(g_shape[2] - 1);
        let z1 = clampz((k1 as f64 + hi).ceil() + 2.0).max(z0 + 1);
        let (e0, e1) = read_range(z0, z1, g_shape[2], halo_planes(HALO_TOLERANCE));
        let g = slab_coefficients(source.read_g(e0, e1)?, e0, g_shape, z0, z1)?;
        let mut out = new_slab(k1 - k0);
        field_planes(f.view(), k0, &g, mesh, fields, &mut out);
        sink(k0, out)?;
    }
    Ok(())
}

/// The three volumes of [`FieldVolume::ALL`] at the reference voxels of planes
/// `k0 .. k0 + f.dim().0` (`f` their grey levels), into `out` (each of `f`'s shape).
fn field_planes(
    f: ArrayView3<f32>,
    k0: usize,
    g: &CubicCoefficients,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    out: &mut [Array3<f32>; 3],
) {
    let (_, ny, nx) = f.dim();
    let [res, diff, corr] = out;
    let planes = res.axis_iter_mut(Axis(0)).zip(diff.axis_iter_mut(Axis(0))).zip(corr.axis_iter_mut(Axis(0)));
    planes.collect::<Vec<_>>().into_par_iter().enumerate().for_each(|(kl, ((mut res, mut diff), mut corr))| {
        let k = k0 + kl;
        // g at the plane's voxel centres, then per row the sampling points x + u(x) (and b, c)
        // of the voxels inside the mesh, g there eight at a time.
        let mut g0 = vec![0.0f32; nx * ny];
        g.plane_values(k, &mut g0);
        let padded = nx.div_ceil(LANES) * LANES;
        let [mut px, mut py, mut pz, mut gu] = std::array::from_fn(|_| vec![0.0f32; padded]);
        let (mut b_row, mut c_row) = (vec![0.0f64; nx], vec![0.0f64; nx]);
        let mut inside = vec![false; nx];
        for j in 0..ny {
            for i in 0..nx {
                let x = [i as f64, j as f64, k as f64];
                inside[i] = match mesh.locate(x) {
                    Some(loc) => {
                        let nodes = mesh.element_nodes(loc.element);
                        let mut u = [0.0; 3];
                        let (mut b, mut c) = (0.0, 0.0);
                        for a in 0..4 {
                            let l = loc.lambda[a];
                            for d in 0..3 {
                                u[d] += l * fields.u[nodes[a]][d];
                            }
                            b += l * fields.b[nodes[a]];
                            c += l * fields.c[nodes[a]];
                        }
                        (px[i], py[i], pz[i]) = ((x[0] + u[0]) as f32, (x[1] + u[1]) as f32, (x[2] + u[2]) as f32);
                        (b_row[i], c_row[i]) = (b, c);
                        true
                    }
                    None => {
                        (px[i], py[i], pz[i]) = (i as f32, j as f32, k as f32);
                        false
                    }
                };
            }
            // Padding lanes continue the row by whole voxels.
            for v in nx..padded {
                (px[v], py[v], pz[v]) = (px[nx - 1] + (v - nx + 1) as f32, py[nx - 1], pz[nx - 1]);
            }
            for b0 in (0..padded).step_by(LANES) {
                let lane = |v: &[f32]| -> [f32; LANES] { v[b0..b0 + LANES].try_into().expect("lane block") };
                gu[b0..b0 + LANES].copy_from_slice(&g.values_lanes(&lane(&px), &lane(&py), &lane(&pz)));
            }
            let f_row = f.slice(ndarray::s![kl, j, ..]);
            let rows = [res.row_mut(j), diff.row_mut(j), corr.row_mut(j)];
            let [res_row, diff_row, corr_row] = rows.map(|r| r.into_slice().expect("rows are contiguous"));
            let g0_row = &g0[j * nx..(j + 1) * nx];
            for (i, &r) in f_row.iter().enumerate() {
                let g_at_x = g0_row[i];
                diff_row[i] = r - g_at_x;
                if inside[i] {
                    res_row[i] = (r as f64 * (1.0 + c_row[i]) + b_row[i] - gu[i] as f64) as f32;
                    corr_row[i] = gu[i];
                } else {
                    res_row[i] = 0.0;
                    corr_row[i] = g_at_x;
                }
            }
        }
    });
}

/// Writes the convergence log as CSV.
pub fn write_convergence_csv(path: &Path, log: &[IterationRecord]) -> Result<()> {
    write_atomic(path, |w| {
        let io = |e| Error::io(path, e);
        writeln!(w, "stage,length,iteration,update_norm,residual_rms,factor,functional_rms").map_err(io)?;
        for r in log {
            let un = r.update_norm.map_or(String::new(), |v| format!("{v:.6e}"));
            writeln!(
                w,
                "{},{},{},{},{:.6e},{},{:.6e}",
                r.stage, r.length, r.iteration, un, r.residual_rms, r.factor, r.functional_rms
            )
            .map_err(io)?;
        }
        Ok(())
    })
}

/// Plots the residual RMS against the global iteration count, one series per stage.
pub fn write_convergence_plot(path: &Path, log: &[IterationRecord]) -> Result<()> {
    let mut series: Vec<Series> = Vec::new();
    for (n, r) in log.iter().enumerate() {
        let label = match r.factor {
            1 => format!("l = {}", r.length),
            s => format!("l = {} (images 1/{s})", r.length),
        };
        match series.last_mut() {
            Some(s) if s.label == label => s.points.push((n as f64, r.residual_rms)),
            _ => series.push(Series { label, points: vec![(n as f64, r.residual_rms)] }),
        }
    }
    line_plot(
        path,
        &series,
        &PlotSpec {
            title: "Residual against iteration, by regularisation length",
            x_label: "iteration",
            y_label: "residual RMS",
            log_y: true,
        },
    )
}

/// Writes every output of `reg` into `dir` (created if needed); returns the paths written.
pub fn write_outputs(dir: &Path, images: &DvcImages, reg: &Registration, meta: &VolumeMeta) -> Result<Vec<PathBuf>> {
    write_outputs_region(dir, &RegionImages::whole(images), reg, meta, &FieldVolume::ALL)
}

/// [`write_outputs`] over the region's images, whole or by plane ranges, with the result
/// volumes `volumes` only (each 4 bytes per voxel of the region: on a whole scan, a user may keep
/// the residual alone, or none).
pub fn write_outputs_region(
    dir: &Path,
    images: &RegionImages,
    reg: &Registration,
    meta: &VolumeMeta,
    volumes: &[FieldVolume],
) -> Result<Vec<PathBuf>> {
    create_dir(dir)?;
    let mesh = &reg.mesh;
    let mut written = Vec::new();
    let u: Vec<f64> = reg.fields.u.iter().flatten().copied().collect();
    let vtu = dir.join("mesh.vtu");
    write_vtu(
        &vtu,
        mesh,
        &[
            DataArray { name: "u", components: 3, values: &u },
            DataArray { name: "b", components: 1, values: &reg.fields.b },
            DataArray { name: "c", components: 1, values: &reg.fields.c },
        ],
        &[DataArray { name: "residual", components: 1, values: &reg.element_residual }],
    )?;
    written.push(vtu);
    // The volumes asked for in one pass over slabs; the slabs are written by a second thread while
    // the next ones are computed.
    let chosen: Vec<FieldVolume> = FieldVolume::ALL.into_iter().filter(|v| volumes.contains(v)).collect();
    let paths: Vec<PathBuf> = chosen.iter().map(|v| dir.join(v.file_name())).collect();
    let mut writers = Vec::with_capacity(3);
    for p in &paths {
        writers.push(SlabWriter::<f32>::create(p, images.shape(), meta, &SlabWriteOptions::default())?);
    }
    let (send, receive) = std::sync::mpsc::sync_channel::<[Array3<f32>; 3]>(1);
    std::thread::scope(|scope| -> Result<()> {
        if chosen.is_empty() {
            return Ok(());
        }
        let writing = scope.spawn(move || -> Result<()> {
            for slabs in receive {
                for (w, v) in writers.iter_mut().zip(&chosen) {
                    w.write_slab(slabs[v.index()].view())?;
                }
            }
            writers.into_iter().try_for_each(|w| w.finish())
        });
        let computed = field_volumes_slabs(images, mesh, &reg.fields, &mut |_, slabs| {
            // A closed channel means the writer stopped on an error, which `join` reports.
            send.send(slabs).map_err(|_| Error::Numerical("the output writer stopped".into()))
        });
        drop(send);
        let written = writing.join().map_err(|_| Error::Numerical("the output writer thread panicked".into()))?;
        written.and(computed)
    })?;
    written.extend(paths);
    let csv = dir.join("convergence.csv");
    write_convergence_csv(&csv, &reg.log)?;
    written.push(csv);
    let png = dir.join("convergence.png");
    write_convergence_plot(&png, &reg.log)?;
    written.push(png);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_three_volumes_are_the_fields_formulas_at_every_voxel() {
        // A smooth texture; a mesh over part of the volume (voxels outside it keep g), and an
        // affine field that moves some sampling points out of g (clamped onto its border).
        let (nx, ny, nz) = (29, 17, 13);
        let tex = |x: f64, y: f64, z: f64| 100.0 + 30.0 * ((0.6 * x + 0.2 * y).sin() + (0.45 * z - 0.3 * y).cos());
        let f = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64, j as f64, k as f64) as f32);
        let gvol = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64 + 0.4, j as f64, k as f64) as f32);
        let g = CubicCoefficients::from_volume(gvol.view());
        let mesh = StructuredTetMesh::over_box([2.0, 1.0, 0.0], [26.0, 16.0, 12.0], [6.0, 5.0, 4.0]).unwrap();
        let n = mesh.n_nodes();
        let fields = NodalFields {
            u: (0..n).map(|a| mesh.node_position(a)).map(|x| [0.4 + 0.05 * x[2], -0.3 + 0.02 * x[0], 0.6]).collect(),
            b: (0..n).map(|a| 0.1 * mesh.node_position(a)[1]).collect(),
            c: (0..n).map(|a| 0.002 * mesh.node_position(a)[0]).collect(),
        };
        let mut out: [Array3<f32>; 3] = std::array::from_fn(|_| Array3::zeros((nz, ny, nx)));
        field_planes(f.view(), 0, &g, &mesh, &fields, &mut out);
        let [res, diff, corr] = &out;
        let mut inside = 0;
        for ((k, j, i), &r) in f.indexed_iter() {
            let x = [i as f64, j as f64, k as f64];
            let g0 = g.value(x.map(|v| v as f32));
            assert!((diff[[k, j, i]] - (r - g0)).abs() < 1e-3, "initial difference at {x:?}");
            match mesh.locate(x) {
                Some(loc) => {
                    inside += 1;
                    // The fields are affine: their interpolants are the formulas themselves.
                    let u = [0.4 + 0.05 * x[2], -0.3 + 0.02 * x[0], 0.6];
                    let (b, c) = (0.1 * x[1], 0.002 * x[0]);
                    assert!(loc.lambda.iter().all(|&l| l > -1e-9));
                    let gu = g.value([0, 1, 2].map(|a| (x[a] + u[a]) as f32)) as f64;
                    assert!((corr[[k, j, i]] as f64 - gu).abs() < 1e-3, "corrected at {x:?}");
                    let expected = r as f64 * (1.0 + c) + b - gu;
                    assert!((res[[k, j, i]] as f64 - expected).abs() < 1e-3, "residual at {x:?}");
                }
                None => {
                    assert_eq!(res[[k, j, i]], 0.0);
                    assert!((corr[[k, j, i]] - g0).abs() < 1e-3);
                }
            }
        }
        assert!(inside > 0 && inside < f.len());
    }
}
