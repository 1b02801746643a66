//! The image pyramid: the long-length stages of a registration run on block-averaged images.
//!
//! A stage of regularisation length `l` only resolves displacement modes longer than `l`, so its
//! images may be averaged over blocks of `s × s × s` voxels (`s` = 2 or 4) at little loss: the
//! sums then cost `1/s³` of the full-resolution ones. With the block of full-resolution voxels
//! `s I … s I + s − 1` along each axis averaged into the level's voxel `I`, the coordinates map as
//!
//! `X = (x − (s − 1)/2) / s`,   `U = u / s`,   `b`, `c` unchanged,
//!
//! (block averaging keeps grey levels), so that the level's mesh is the same cells with origin
//! `(o − (s − 1)/2)/s` and spacing `h/s`, and its unknowns are the full-resolution ones with the
//! displacement divided by `s`. Lengths and tolerances are divided by `s` as well. A trailing
//! incomplete block is dropped. A mask voxel of the level is inside when at least half its block
//! is.

use ndarray::Array3;
use rayon::prelude::*;

use super::block::VoxelBox;
use super::block_source::BlockSource;
use super::functional::DvcImages;
use super::sparse_pattern::DOFS_PER_NODE;
use super::spline_block_average::spline_block_average;
use crate::error::{Error, Result};
use crate::mesh::StructuredTetMesh;

/// Fewest voxels of a level's element edge: coarser levels are not used below it.
pub const MIN_LEVEL_ELEMENT: f64 = 3.5;

/// The downsampling factor of a stage of length `l` on a mesh of smallest element edge `h`: the
/// largest power of two `s ≤ max_factor` with `l / s ≥ min_length` and `h / s ≥`
/// [`MIN_LEVEL_ELEMENT`] (1 when none is).
pub fn stage_factor(l: f64, h: f64, max_factor: usize, min_length: f64) -> usize {
    let mut s = 1;
    while 2 * s <= max_factor.max(1) && l / (2 * s) as f64 >= min_length && h / (2 * s) as f64 >= MIN_LEVEL_ELEMENT {
        s *= 2;
    }
    s
}

/// Block average of `v` (`[z][y][x]`, read through `at(i, j, k)`) over blocks of `s` voxels.
pub(crate) fn block_average<T: Fn(usize, usize, usize) -> f32 + Sync>(
    shape: [usize; 3],
    s: usize,
    at: T,
) -> Array3<f32> {
    let [nx, ny, nz] = shape.map(|n| n / s);
    let mut out = Array3::<f32>::zeros((nz, ny, nx));
    let w = 1.0 / (s * s * s) as f64;
    out.axis_iter_mut(ndarray::Axis(0)).into_par_iter().enumerate().for_each(|(k, mut plane)| {
        for j in 0..ny {
            for i in 0..nx {
                let mut sum = 0.0f64;
                for dk in 0..s {
                    for dj in 0..s {
                        for di in 0..s {
                            sum += at(s * i + di, s * j + dj, s * k + dk) as f64;
                        }
                    }
                }
                plane[[j, i]] = (sum * w) as f32;
            }
        }
    });
    out
}

/// The images of the pyramid level of factor `s` (see the module documentation).
pub fn downsample(images: &DvcImages, s: usize) -> Result<DvcImages> {
    let shape = images.shape();
    let gshape = images.g.shape();
    if s < 2 || shape.iter().chain(&gshape).any(|&n| n / s < 2) {
        return Err(Error::InvalidInput(format!(
            "cannot downsample volumes of {shape:?} and {gshape:?} voxels by {s}"
        )));
    }
    let f = block_average(shape, s, |i, j, k| images.reference[[k, j, i]]);
    let g = spline_block_average(&images.g, s);
    let mask = images.mask.as_ref().map(|m| {
        let inside = block_average(shape, s, |i, j, k| (m[[k, j, i]] != 0) as u8 as f32);
        inside.mapv(|v| (v >= 0.5) as u8)
    });
    DvcImages::from_volumes(f, g, mask)
}

/// [`downsample`] of the images of `source`, read plane range by plane range (`g` from its
/// samples rather than its spline at the voxel centres: the same up to the prefilter's
/// rounding); the level is held whole (`1/s³` of the voxels).
pub fn downsample_source(source: &dyn BlockSource, s: usize) -> Result<DvcImages> {
    let shape = source.region();
    let gshape = source.g_shape();
    if s < 2 || shape.iter().chain(&gshape).any(|&n| n / s < 2) {
        return Err(Error::InvalidInput(format!(
            "cannot downsample volumes of {shape:?} and {gshape:?} voxels by {s}"
        )));
    }
    // Level planes per read.
    const LEVEL_PLANES: usize = 8;
    let level = |n: [usize; 3], read: &mut dyn FnMut(usize, usize) -> Result<Array3<f32>>| -> Result<Array3<f32>> {
        let lz = n[2] / s;
        let mut out = Array3::<f32>::zeros((lz, n[1] / s, n[0] / s));
        for k0 in (0..lz).step_by(LEVEL_PLANES) {
            let k1 = (k0 + LEVEL_PLANES).min(lz);
            let slab = read(s * k0, s * k1)?;
            let part = block_average([n[0], n[1], s * (k1 - k0)], s, |i, j, k| slab[[k, j, i]]);
            out.slice_mut(ndarray::s![k0..k1, .., ..]).assign(&part);
        }
        Ok(out)
    };
    let f = level(shape, &mut |z0, z1| {
        source.fill_values(VoxelBox { origin: [0, 0, z0], shape: [shape[0], shape[1], z1 - z0] })
    })?;
    let g = level(gshape, &mut |z0, z1| source.read_g(z0, z1))?;
    let mask = match source.mask(VoxelBox::whole(shape)) {
        Some(_) => {
            let inside = level(shape, &mut |z0, z1| {
                let vbox = VoxelBox { origin: [0, 0, z0], shape: [shape[0], shape[1], z1 - z0] };
                Ok(source.mask(vbox).map(|m| m.mapv(|v| (v != 0) as u8 as f32)).unwrap_or_default())
            })?;
            Some(inside.mapv(|v| (v >= 0.5) as u8))
        }
        None => None,
    };
    DvcImages::from_volumes(f, g, mask)
}

/// The mesh of the level of factor `s`: the same cells in the level's voxel coordinates.
pub fn level_mesh(mesh: &StructuredTetMesh, s: usize) -> StructuredTetMesh {
    let sf = s as f64;
    let shift = (sf - 1.0) / 2.0;
    StructuredTetMesh {
        origin: mesh.origin.map(|o| (o - shift) / sf),
        spacing: mesh.spacing.map(|h| h / sf),
        cells: mesh.cells,
    }
}

/// Full-resolution unknowns (five per node) to the level of factor `s`.
pub fn to_level(p: &[f64], s: usize) -> Vec<f64> {
    scale_displacement(p, 1.0 / s as f64)
}

/// Unknowns of the level of factor `s` back to full resolution.
pub fn from_level(p: &[f64], s: usize) -> Vec<f64> {
    scale_displacement(p, s as f64)
}

fn scale_displacement(p: &[f64], k: f64) -> Vec<f64> {
    p.iter().enumerate().map(|(i, &v)| if i % DOFS_PER_NODE < 3 { v * k } else { v }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_follows_the_length_and_the_element_size() {
        assert_eq!(stage_factor(1600.0, 16.0, 4, 50.0), 4);
        assert_eq!(stage_factor(150.0, 16.0, 4, 50.0), 2);
        assert_eq!(stage_factor(50.0, 16.0, 4, 50.0), 1);
        assert_eq!(stage_factor(1600.0, 12.0, 4, 50.0), 2, "elements of 6 level voxels at most");
        assert_eq!(stage_factor(1600.0, 15.8, 4, 50.0), 4);
        assert_eq!(stage_factor(1600.0, 16.0, 1, 50.0), 1, "pyramid off");
    }

    #[test]
    fn a_linear_ramp_keeps_its_values_at_the_mapped_coordinates() {
        // f = 2x + 3y − z + 5: the block average at level voxel I equals f at its block centre,
        // x = s I + (s − 1)/2, which is where the level's coordinate X = I maps back to.
        let (nx, ny, nz) = (12, 10, 9);
        let ramp = |x: f64, y: f64, z: f64| 2.0 * x + 3.0 * y - z + 5.0;
        let f = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| ramp(i as f64, j as f64, k as f64) as f32);
        let mask = Array3::from_shape_fn((nz, ny, nx), |(_, _, i)| (i < 6) as u8);
        let images = DvcImages::new(f.view(), f.view(), Some(mask)).unwrap();
        let s = 2;
        let level = downsample(&images, s).unwrap();
        assert_eq!(level.shape(), [6, 5, 4]);
        for ((k, j, i), r) in level.reference.indexed_iter() {
            let x = [i, j, k].map(|v| (s * v) as f64 + 0.5);
            assert!((*r as f64 - ramp(x[0], x[1], x[2])).abs() < 1e-3, "f at {:?}", (i, j, k));
            let gv = level.g.value([i as f32, j as f32, k as f32]) as f64;
            assert!((gv - ramp(x[0], x[1], x[2])).abs() < 1e-2, "g at {:?}: {gv}", (i, j, k));
        }
        let m = level.mask.as_ref().unwrap();
        assert!(m.indexed_iter().all(|((_, _, i), &v)| (v != 0) == (i < 3)));
        let mesh = StructuredTetMesh::over_volume([nx, ny, nz], [4.0; 3]).unwrap();
        let lm = level_mesh(&mesh, s);
        for n in 0..mesh.n_nodes() {
            let (x, xl) = (mesh.node_position(n), lm.node_position(n));
            assert!((0..3).all(|a| (xl[a] - (x[a] - 0.5) / 2.0).abs() < 1e-12));
        }
        let p: Vec<f64> = (0..10).map(|v| v as f64).collect();
        assert_eq!(from_level(&to_level(&p, 4), 4), p);
        assert_eq!(to_level(&p, 2)[..5], [0.0, 0.5, 1.0, 3.0, 4.0]);
    }
}
