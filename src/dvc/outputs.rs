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

use ndarray::{Array3, Axis};
use rayon::prelude::*;

use super::block::VoxelBox;
use super::cubic_sampler::CubicCoefficients;
use super::functional::DvcImages;
use super::gauss_newton::IterationRecord;
use super::halo_prefilter::{halo_planes, read_range, slab_coefficients, HALO_TOLERANCE};
use super::reference_gradient::ReferenceGradient;
use super::region_images::RegionImages;
use super::schedule::{NodalFields, Registration};
use crate::atomic::{create_dir, write_atomic};
use crate::error::{Error, Result};
use crate::mesh::vtu::{write_vtu, DataArray};
use crate::mesh::StructuredTetMesh;
use crate::report::plot::{line_plot, PlotSpec, Series};
use crate::volume::io::{write_volume, SlabWriteOptions, SlabWriter};
use crate::volume::{Volume, VolumeMeta};

/// Which volume to compute on the reference grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldVolume {
    /// `f(1 + c) + b − g(x + u)` (0 outside the mesh).
    Residual,
    /// `g(x + u)` (`g(x)` outside the mesh).
    Corrected,
    /// `f − g`.
    InitialDifference,
}

/// Computes `which` at every reference voxel.
pub fn field_volume(
    images: &DvcImages,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    which: FieldVolume,
) -> Array3<f32> {
    let [nx, ny, nz] = images.shape();
    let mut out = Array3::<f32>::zeros((nz, ny, nx));
    field_planes(&images.reference, images.origin[2], &images.g, mesh, fields, which, &mut out);
    out
}

/// [`field_volume`] over the region's images, whole or plane range by plane range (the
/// reference of each range and the planes of `g` its sampling points reach, with the halo of
/// [`super::halo_prefilter`]).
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
    field_volume_slabs(images, mesh, fields, which, &mut |k0, planes| {
        out.slice_mut(ndarray::s![k0..k0 + planes.dim().0, .., ..]).assign(&planes);
        Ok(())
    })?;
    Ok(out)
}

/// Planes of voxels in each slab of [`field_volume_slabs`].
pub const FIELD_SLAB_PLANES: usize = 32;

/// `which` at the region's voxels, [`FIELD_SLAB_PLANES`] z-planes at a time, handed to `sink` in
/// order with the first plane's index: each slab's `f` (from the source) and `g` (its planes,
/// prefiltered with the halo) are made, used and dropped, so the region is never held. On whole
/// images the slabs are cut from the whole computation.
pub fn field_volume_slabs(
    images: &RegionImages,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    which: FieldVolume,
    sink: &mut dyn FnMut(usize, Array3<f32>) -> Result<()>,
) -> Result<()> {
    let source = match (images.as_whole(), images.source()) {
        (Some(whole), _) => {
            let all = field_volume(whole, mesh, fields, which);
            for k0 in (0..all.dim().0).step_by(FIELD_SLAB_PLANES) {
                let k1 = (k0 + FIELD_SLAB_PLANES).min(all.dim().0);
                sink(k0, all.slice(ndarray::s![k0..k1, .., ..]).to_owned())?;
            }
            return Ok(());
        }
        (None, Some(source)) => source,
        (None, None) => unreachable!("region images are whole or blocked"),
    };
    let [nx, ny, nz] = images.shape();
    let g_shape = images.g_shape();
    let uz = fields.u.iter().map(|u| u[2]);
    let (lo, hi) = uz.fold((0.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    for k0 in (0..nz).step_by(FIELD_SLAB_PLANES) {
        let k1 = (k0 + FIELD_SLAB_PLANES).min(nz);
        let vbox = VoxelBox { origin: [0, 0, k0], shape: [nx, ny, k1 - k0] };
        let mut f = Array3::zeros((0, 0, 0));
        let mut grad = ReferenceGradient::from_fixed_point(Vec::new(), 1.0);
        source.fill_reference(vbox, &mut f, &mut grad)?;
        drop(grad);
        let clampz = |v: f64| v.clamp(0.0, g_shape[2] as f64) as usize;
        let z0 = clampz((k0 as f64 + lo).floor() - 2.0).min(g_shape[2] - 1);
        let z1 = clampz((k1 as f64 + hi).ceil() + 2.0).max(z0 + 1);
        let (e0, e1) = read_range(z0, z1, g_shape[2], halo_planes(HALO_TOLERANCE));
        let g = slab_coefficients(source.read_g(e0, e1)?, e0, g_shape, z0, z1)?;
        let mut planes = Array3::<f32>::zeros((k1 - k0, ny, nx));
        field_planes(&f, k0, &g, mesh, fields, which, &mut planes);
        sink(k0, planes)?;
    }
    Ok(())
}

/// `which` at the reference voxels of planes `k0 .. k0 + f.dim().0` (`f` their grey levels),
/// into `out` (the same shape).
fn field_planes(
    f: &Array3<f32>,
    k0: usize,
    g: &CubicCoefficients,
    mesh: &StructuredTetMesh,
    fields: &NodalFields,
    which: FieldVolume,
    out: &mut Array3<f32>,
) {
    let (_, ny, nx) = f.dim();
    out.axis_iter_mut(Axis(0)).into_par_iter().enumerate().for_each(|(kl, mut plane)| {
        let k = k0 + kl;
        for j in 0..ny {
            for i in 0..nx {
                let x = [i as f64, j as f64, k as f64];
                let r = f[[kl, j, i]];
                let (u, b, c) = match mesh.locate(x) {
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
                        (Some(u), b, c)
                    }
                    None => (None, 0.0, 0.0),
                };
                let at = |d: [f64; 3]| g.value([(x[0] + d[0]) as f32, (x[1] + d[1]) as f32, (x[2] + d[2]) as f32]);
                plane[[j, i]] = match (which, u) {
                    (FieldVolume::InitialDifference, _) => r - at([0.0; 3]),
                    (FieldVolume::Residual, Some(u)) => (r as f64 * (1.0 + c) + b - at(u) as f64) as f32,
                    (FieldVolume::Residual, None) => 0.0,
                    (FieldVolume::Corrected, Some(u)) => at(u),
                    (FieldVolume::Corrected, None) => at([0.0; 3]),
                };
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
    write_outputs_region(dir, &RegionImages::whole(images), reg, meta)
}

/// [`write_outputs`] over the region's images, whole or by plane ranges.
pub fn write_outputs_region(
    dir: &Path,
    images: &RegionImages,
    reg: &Registration,
    meta: &VolumeMeta,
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
    for (name, which) in [
        ("residual.tif", FieldVolume::Residual),
        ("initial_difference.tif", FieldVolume::InitialDifference),
        ("corrected.tif", FieldVolume::Corrected),
    ] {
        let path = dir.join(name);
        if images.as_whole().is_some() {
            let data = field_volume_region(images, mesh, &reg.fields, which)?;
            write_volume(&path, &Volume { data, meta: meta.clone() })?;
        } else {
            // By blocks, each volume is computed and written slab by slab.
            let mut writer = SlabWriter::<f32>::create(&path, images.shape(), meta, &SlabWriteOptions::default())?;
            field_volume_slabs(images, mesh, &reg.fields, which, &mut |_, planes| writer.write_slab(planes.view()))?;
            writer.finish()?;
        }
        written.push(path);
    }
    let csv = dir.join("convergence.csv");
    write_convergence_csv(&csv, &reg.log)?;
    written.push(csv);
    let png = dir.join("convergence.png");
    write_convergence_plot(&png, &reg.log)?;
    written.push(png);
    Ok(written)
}
