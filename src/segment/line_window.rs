//! A periodic cell field averaged along a line: the window of a structure tensor stretched along
//! a yarn family's direction.
//!
//! For a field `F` on the periodic cell grid and a unit direction `d` (voxel units), the line
//! average of half-length `L` voxels at a sample `p` is
//!
//! ```text
//! F_L(p) = 1/(2m + 1) Σ_{s = −m..m} F(p + (s L/m) d),      m = ⌈L⌉,
//! ```
//!
//! each term interpolated trilinearly between the grid samples with the indices taken modulo the
//! grid's shape (the cell is periodic). In grid coordinates the step is `G d L/m` with
//! `G = grid_from_voxel`. `L = 0` leaves the field as it is.

use nalgebra::Vector3;
use ndarray::Array3;
use rayon::prelude::*;

use crate::cell::CellGrid;

/// The line averages of the fields `fields` (each `[c₃][c₂][c₁]` on `grid`) along the unit
/// direction `d` (x, y, z), half-length `half_length` voxels (module documentation).
pub fn line_average<const N: usize>(
    grid: &CellGrid,
    fields: &[Array3<f64>; N],
    d: &Vector3<f64>,
    half_length: f64,
) -> [Array3<f64>; N] {
    if half_length <= 0.0 || !half_length.is_finite() {
        return fields.clone();
    }
    let dim = fields[0].dim();
    let (n3, n2, n1) = dim;
    let m = half_length.ceil() as isize;
    let step = grid.grid_from_voxel() * d.normalize() * (half_length / m as f64);
    // Per term s: the whole-sample shift and the trilinear weights of its eight corners (the
    // same at every sample).
    let terms: Vec<([isize; 3], [f64; 8])> = (-m..=m)
        .map(|s| {
            let o = step * s as f64;
            let f = [o.x.floor(), o.y.floor(), o.z.floor()];
            let w = [o.x - f[0], o.y - f[1], o.z - f[2]];
            let weights = std::array::from_fn(|corner| {
                (0..3).map(|a| if (corner >> a) & 1 == 1 { w[a] } else { 1.0 - w[a] }).product()
            });
            ([f[0] as isize, f[1] as isize, f[2] as isize], weights)
        })
        .collect();
    let norm = 1.0 / terms.len() as f64;
    let wrap = |k: isize, n: usize| k.rem_euclid(n as isize) as usize;
    std::array::from_fn(|c| {
        let src = &fields[c];
        let mut out = Array3::<f64>::zeros(dim);
        let dst = out.as_slice_mut().expect("standard layout");
        dst.par_chunks_mut(n1).enumerate().for_each(|(row, line)| {
            let (k, j) = ((row / n2) as isize, (row % n2) as isize);
            for (i, v) in line.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (shift, weights) in &terms {
                    for (corner, &w) in weights.iter().enumerate() {
                        if w == 0.0 {
                            continue;
                        }
                        let b = |a: usize| ((corner >> a) & 1) as isize;
                        let ii = wrap(i as isize + shift[0] + b(0), n1);
                        let jj = wrap(j + shift[1] + b(1), n2);
                        let kk = wrap(k + shift[2] + b(2), n3);
                        acc += w * src[[kk, jj, ii]];
                    }
                }
                *v = acc * norm;
            }
        });
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    /// Along a lattice vector's direction with the half-length a whole number of its samples,
    /// the average is that of the samples on the line; a field constant along the line is kept.
    #[test]
    fn averages_the_samples_on_the_line() {
        let lattice = Lattice::new([[8.0, 0.0, 0.0], [0.0, 6.0, 0.0], [2.0, 0.0, 10.0]], [0.0; 3]).unwrap();
        let grid = CellGrid::with_shape(&lattice, [8, 6, 10]).unwrap();
        let f = Array3::from_shape_fn(grid.dim(), |(k, j, i)| (i + 10 * j + 100 * k) as f64);
        // Along a1 (x): the mean of i−1, i, i+1 (periodic in i).
        let [a] = line_average(&grid, std::array::from_ref(&f), &Vector3::x(), 1.0);
        for ((k, j, i), &v) in a.indexed_iter() {
            let want: f64 = [-1isize, 0, 1].iter().map(|&s| f[[k, j, (i as isize + s).rem_euclid(8) as usize]]).sum();
            assert!((v - want / 3.0).abs() < 1e-9, "({k},{j},{i}): {v} vs {}", want / 3.0);
        }
        // A field that varies along y only is unchanged by a line along a3.
        let g = Array3::from_shape_fn(grid.dim(), |(_, j, _)| j as f64);
        let d = lattice.a(2).normalize();
        let [b] = line_average(&grid, std::array::from_ref(&g), &d, lattice.a(2).norm() * 0.2);
        for (x, y) in b.iter().zip(g.iter()) {
            assert!((x - y).abs() < 1e-9);
        }
    }
}
