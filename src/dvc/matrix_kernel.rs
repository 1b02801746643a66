//! The fast correlation-matrix kernel: one hexahedron's element matrices `Σ φ φᵀ` by moments,
//! eight voxels at a time.
//!
//! With `φ = λₐ ⊗ q` and `q = (−∇f, 1, f)`, the entry of unknowns `(a, k)`, `(b, l)` of a
//! tetrahedron's matrix is `Σ_v λₐ λ_b q_k q_l`. Over the tetrahedron `λₐ(o) = αₐ + βₐ · o` is
//! affine in the voxel offset `o` from the hexahedron's first voxel ([`super::tet_runs`]), so
//! `λₐ λ_b` is a quadratic polynomial in `o`,
//!
//! `λₐ λ_b = αₐα_b + Σᵢ (αₐβ_bᵢ + α_bβₐᵢ) oᵢ + Σᵢ βₐᵢβ_bᵢ oᵢ² + Σ_{i<j} (βₐᵢβ_bⱼ + βₐⱼβ_bᵢ) oᵢoⱼ`,
//!
//! and the kernel accumulates per tetrahedron only the moments `S_{μ,kl} = Σ_v μ(o) q_k q_l` of
//! the ten monomials `μ ∈ (1, oₓ, o_y, o_z, oₓ², oₓo_y, oₓo_z, o_y², o_yo_z, o_z²)` and the fifteen
//! pairs `k ≤ l`: along a row (where `o_y`, `o_z` are fixed) the moments of `1, oₓ, oₓ²`, eight
//! lanes wide; at the row's end those are folded into the ten with the row's `o_y`, `o_z`; the
//! single-precision lanes are added into double-precision ones every
//! [`FLUSH_ROWS`](super::rhs_kernel::FLUSH_ROWS) rows (as in the right-hand-side kernel); at the
//! hexahedron's end the 210 entries of each tetrahedron are formed from the moments in double
//! precision. Per voxel that is 45 multiply-adds over eight lanes (and the fold, per row), where
//! the direct `φ φᵀ` takes 210 double-precision ones. On x86-64 the kernel is compiled a second
//! time for AVX2 + FMA and chosen at run time.

use super::assemble::{HexTerms, VoxelCells, ED};
use super::cubic_sampler::LANES;
use super::functional::DvcImages;
use super::rhs_kernel::{flush_lanes, FLUSH_ROWS};
use super::sparse_pattern::DOFS_PER_NODE;
use super::tet_runs::{lambda_affine, row_runs, Run};
use super::voxel_set::VoxelSet;
use crate::mesh::StructuredTetMesh;

/// Voxels evaluated together.
const W: usize = LANES;

/// Pairs `k ≤ l` of the five components of `q`.
const PAIRS: usize = DOFS_PER_NODE * (DOFS_PER_NODE + 1) / 2;

/// Monomials of the offsets: 1, x, y, z, xx, xy, xz, yy, yz, zz.
const MONOMIALS: usize = 10;

/// The pair index of components `k ≤ l`.
const fn pair_of(k: usize, l: usize) -> usize {
    // Rows k of the upper triangle before row k hold 5 + 4 + … entries.
    k * DOFS_PER_NODE - k * (k + 1) / 2 + l
}

/// The per-hexahedron kernel signature: the element matrices of hexahedron `h` over the voxels
/// of `mask` (indexed like `images.reference`; `None`: every voxel), written into `out`.
pub type MatrixKernel =
    fn(&DvcImages, Option<VoxelSet<'_>>, &StructuredTetMesh, &VoxelCells, usize, &mut MatrixScratch, &mut HexTerms);

/// The fastest kernel this processor runs.
pub fn select() -> MatrixKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return cell_matrix_avx2;
        }
    }
    cell_matrix_portable
}

/// The kernel compiled for the baseline instruction set.
pub fn cell_matrix_portable(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    scratch: &mut MatrixScratch,
    out: &mut HexTerms,
) {
    cell_matrix_impl(images, mask, mesh, cells, h, scratch, out)
}

#[cfg(target_arch = "x86_64")]
fn cell_matrix_avx2(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    scratch: &mut MatrixScratch,
    out: &mut HexTerms,
) {
    #[target_feature(enable = "avx2,fma")]
    unsafe fn inner(
        images: &DvcImages,
        mask: Option<VoxelSet<'_>>,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        h: usize,
        scratch: &mut MatrixScratch,
        out: &mut HexTerms,
    ) {
        cell_matrix_impl(images, mask, mesh, cells, h, scratch, out)
    }
    // SAFETY: `select` returns this kernel only when the processor has AVX2 and FMA.
    unsafe { inner(images, mask, mesh, cells, h, scratch, out) }
}

/// Per-thread row buffers of the kernel: `q₀ … q₂ = −∇f`, `q₄ = f` and the voxel weights (1 in
/// the set, 0 out of it or past the row).
#[derive(Debug, Clone, Default)]
pub struct MatrixScratch {
    q: [Vec<f32>; 4],
    w: Vec<f32>,
}

impl MatrixScratch {
    fn resize(&mut self, n: usize) {
        for v in self.q.iter_mut().chain([&mut self.w]) {
            v.resize(n, 0.0);
        }
    }
}

#[inline(always)]
fn cell_matrix_impl(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    scratch: &mut MatrixScratch,
    out: &mut HexTerms,
) {
    for e in out.iter_mut() {
        e.fill(0.0);
    }
    let rbox = images.reference_box();
    let reference = images.reference.as_slice().expect("reference volume is contiguous");
    let c = mesh.cell_ijk(h);
    let [rx, ry, rz] = cells.of(c);
    let len = rx.1 - rx.0;
    if len == 0 || ry.1 == ry.0 || rz.1 == rz.0 {
        return;
    }
    let padded_len = len.div_ceil(W) * W;
    scratch.resize(padded_len);
    let inv = mesh.spacing.map(|s| 1.0 / s);
    let xi_of = |a: usize, i: usize| ((i as f64 - mesh.origin[a]) * inv[a] - c[a] as f64) as f32;
    let dxi = inv[0] as f32;
    let clamp = |v: f32| v.clamp(0.0, 1.0);
    let mut runs = [Run::default(); 3];
    // Per tetrahedron, pair and lane: the row's moments of 1, oₓ, oₓ², and the hexahedron's of the
    // ten monomials (single precision, flushed into double precision every FLUSH_ROWS rows).
    let mut row_mom = [[[[0.0f32; W]; 3]; PAIRS]; 6];
    let mut mom = [[[[0.0f32; W]; MONOMIALS]; PAIRS]; 6];
    let mut mom64 = [[[[0.0f64; W]; MONOMIALS]; PAIRS]; 6];
    let mut touched = [false; 6];
    let mut rows = 0;
    let lane_offsets: [f32; W] = std::array::from_fn(|l| l as f32);
    // The pairs, as (k, l) with q₃ = 1.
    const KL: [(usize, usize); PAIRS] = {
        let mut kl = [(0, 0); PAIRS];
        let mut k = 0;
        while k < DOFS_PER_NODE {
            let mut l = k;
            while l < DOFS_PER_NODE {
                kl[pair_of(k, l)] = (k, l);
                l += 1;
            }
            k += 1;
        }
        kl
    };
    for k in rz.0..rz.1 {
        let xz = xi_of(2, k);
        for j in ry.0..ry.1 {
            let xy = xi_of(1, j);
            let row = rbox.index(rx.0, j, k);
            {
                let [q0, q1, q2, q4] = &mut scratch.q;
                images.gradient.row(row, len, q0, q1, q2);
                for v in 0..len {
                    q0[v] = -q0[v];
                    q1[v] = -q1[v];
                    q2[v] = -q2[v];
                }
                q4[..len].copy_from_slice(&reference[row..row + len]);
                let w = &mut scratch.w[..len];
                match mask {
                    None => w.fill(1.0),
                    Some(m) => {
                        for (t, w) in w.iter_mut().enumerate() {
                            *w = m.contains(row + t) as u8 as f32;
                        }
                    }
                }
                for v in len..padded_len {
                    scratch.w[v] = 0.0;
                    for q in scratch.q.iter_mut() {
                        q[v] = 0.0;
                    }
                }
            }
            let n_runs = row_runs(xi_of(0, rx.0), dxi, clamp(xy), clamp(xz), len, &mut runs);
            for run in &runs[..n_runs] {
                let (a0, a1) = (run.start, run.end);
                let rm = &mut row_mom[run.t];
                for b0 in (a0 / W * W..a1).step_by(W) {
                    let lane: [u32; W] = std::array::from_fn(|l| (b0 + l) as u32);
                    let w: &[f32; W] = scratch.w[b0..b0 + W].try_into().expect("block");
                    let m: [f32; W] =
                        std::array::from_fn(|l| ((lane[l] >= a0 as u32) & (lane[l] < a1 as u32)) as u32 as f32 * w[l]);
                    let ox: [f32; W] = std::array::from_fn(|l| b0 as f32 + lane_offsets[l]);
                    let ox2: [f32; W] = std::array::from_fn(|l| ox[l] * ox[l]);
                    let q: [&[f32; W]; 4] =
                        std::array::from_fn(|d| scratch.q[d][b0..b0 + W].try_into().expect("block"));
                    // m q_k, with q₃ = 1.
                    let mq: [[f32; W]; DOFS_PER_NODE] = std::array::from_fn(|k| match k {
                        3 => m,
                        4 => std::array::from_fn(|l| m[l] * q[3][l]),
                        _ => std::array::from_fn(|l| m[l] * q[k][l]),
                    });
                    for (p, &(k, l)) in KL.iter().enumerate() {
                        let v: [f32; W] = match l {
                            3 => mq[k],
                            4 => std::array::from_fn(|n| mq[k][n] * q[3][n]),
                            _ => std::array::from_fn(|n| mq[k][n] * q[l][n]),
                        };
                        let acc = &mut rm[p];
                        for n in 0..W {
                            acc[0][n] += v[n];
                            acc[1][n] += ox[n] * v[n];
                            acc[2][n] += ox2[n] * v[n];
                        }
                    }
                }
            }
            // Fold the row's moments into the hexahedron's with its o_y and o_z.
            let (oy, oz) = ((j - ry.0) as f32, (k - rz.0) as f32);
            let (oyy, oyz, ozz) = (oy * oy, oy * oz, oz * oz);
            // (The runs of a row are in distinct tetrahedra; a second fold would add zeros.)
            for run in &runs[..n_runs] {
                let t = run.t;
                touched[t] = true;
                for (h, r) in mom[t].iter_mut().zip(row_mom[t].iter_mut()) {
                    for n in 0..W {
                        let (r0, r1, r2) = (r[0][n], r[1][n], r[2][n]);
                        h[0][n] += r0;
                        h[1][n] += r1;
                        h[2][n] += oy * r0;
                        h[3][n] += oz * r0;
                        h[4][n] += r2;
                        h[5][n] += oy * r1;
                        h[6][n] += oz * r1;
                        h[7][n] += oyy * r0;
                        h[8][n] += oyz * r0;
                        h[9][n] += ozz * r0;
                    }
                    *r = [[0.0; W]; 3];
                }
            }
            rows += 1;
            let last = k + 1 == rz.1 && j + 1 == ry.1;
            if rows < FLUSH_ROWS && !last {
                continue;
            }
            rows = 0;
            for t in 0..6 {
                if !std::mem::take(&mut touched[t]) {
                    continue;
                }
                for (acc, lanes) in mom64[t].iter_mut().flatten().zip(mom[t].iter_mut().flatten()) {
                    flush_lanes(acc, lanes);
                }
            }
        }
    }
    // The entries from the moments, with λₐλ_b's coefficients on the monomials.
    let xi0 = [0, 1, 2].map(|a| ([rx.0, ry.0, rz.0][a] as f64 - mesh.origin[a]) * inv[a] - c[a] as f64);
    for t in 0..6 {
        let s: [[f64; MONOMIALS]; PAIRS] =
            std::array::from_fn(|p| std::array::from_fn(|m| mom64[t][p][m].iter().sum::<f64>()));
        if s[pair_of(3, 3)][0] == 0.0 {
            // No voxel counts: every moment is exactly 0.
            continue;
        }
        let (al, be) = lambda_affine(t, xi0, inv);
        let coef = |a: usize, b: usize| -> [f64; MONOMIALS] {
            let (x, y) = (&be[a], &be[b]);
            [
                al[a] * al[b],
                al[a] * y[0] + al[b] * x[0],
                al[a] * y[1] + al[b] * x[1],
                al[a] * y[2] + al[b] * x[2],
                x[0] * y[0],
                x[0] * y[1] + x[1] * y[0],
                x[0] * y[2] + x[2] * y[0],
                x[1] * y[1],
                x[1] * y[2] + x[2] * y[1],
                x[2] * y[2],
            ]
        };
        let cab: [[[f64; MONOMIALS]; 4]; 4] = std::array::from_fn(|a| std::array::from_fn(|b| coef(a, b)));
        let e = &mut out[t];
        let mut p = 0;
        for i in 0..ED {
            let (a, k) = (i / DOFS_PER_NODE, i % DOFS_PER_NODE);
            for j in i..ED {
                let (b, l) = (j / DOFS_PER_NODE, j % DOFS_PER_NODE);
                let sp = &s[pair_of(k.min(l), k.max(l))];
                e[p] = cab[a][b].iter().zip(sp).map(|(c, m)| c * m).sum();
                p += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::assemble::{cell_matrix_reference, EPACK};
    use crate::mesh::KUHN_TETS;
    use ndarray::Array3;

    /// The 40 × 40 matrix of a hexahedron's eight nodes from its tetrahedra's packed matrices.
    fn hex_matrix(terms: &HexTerms) -> Vec<f64> {
        const N: usize = 8 * DOFS_PER_NODE;
        let mut m = vec![0.0; N * N];
        for (t, e) in terms.iter().enumerate() {
            let dof = |i: usize| DOFS_PER_NODE * KUHN_TETS[t][i / DOFS_PER_NODE] + i % DOFS_PER_NODE;
            let mut p = 0;
            for i in 0..ED {
                for j in i..ED {
                    let (r, c) = (dof(i).min(dof(j)), dof(i).max(dof(j)));
                    m[r * N + c] += e[p];
                    p += 1;
                }
            }
        }
        m
    }

    #[test]
    fn pairs_are_numbered_row_by_row() {
        let mut p = 0;
        for k in 0..DOFS_PER_NODE {
            for l in k..DOFS_PER_NODE {
                assert_eq!(pair_of(k, l), p);
                p += 1;
            }
        }
        assert_eq!(p, PAIRS);
    }

    #[test]
    fn moments_give_the_voxel_by_voxel_sums() {
        let (nx, ny, nz) = (41, 30, 26);
        let tex = |x: f64, y: f64, z: f64| {
            90.0 + 30.0 * ((0.7 * x + 0.3 * y).sin() + (0.5 * y - 0.4 * z).cos() + (0.35 * z + 0.6 * x).sin())
        };
        let f = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64, j as f64, k as f64) as f32);
        let mask = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| ((i * 7 + j * 3 + k) % 11 != 0) as u8);
        // Hexahedra of 8 × 5 × 4 voxels; of 14 × 11 × 9 (more than FLUSH_ROWS rows); one of 40
        // voxels along x (five lane blocks per row); an origin off the voxel grid.
        for (with_mask, origin, spacing) in [
            (false, [0.0, 0.0, 0.0], [8.0, 5.0, 4.0]),
            (true, [0.0, 0.0, 0.0], [14.0, 11.0, 9.0]),
            (true, [0.3, 0.6, 0.2], [40.0, 9.5, 8.5]),
        ] {
            let images = DvcImages::new(f.view(), f.view(), with_mask.then(|| mask.clone())).unwrap();
            let end = [nx, ny, nz].map(|n| (n - 1) as f64);
            let mesh = StructuredTetMesh::over_box(origin, end, spacing).unwrap();
            let cells = VoxelCells::new(&mesh, images.shape());
            let set = crate::dvc::assemble::phase_mask(&images);
            let mut scratch = MatrixScratch::default();
            let mut worst_rel = 0.0f64;
            for kernel in [cell_matrix_portable as MatrixKernel, select()] {
                for h in 0..mesh.n_cells() {
                    let mut fast = [[0.0f64; EPACK]; 6];
                    kernel(&images, set, &mesh, &cells, h, &mut scratch, &mut fast);
                    let mut direct = [[0.0f64; EPACK]; 6];
                    cell_matrix_reference(&images, set, &mesh, &cells, h, &mut direct);
                    // Compared on the hexahedron's eight nodes: a voxel on a face shared by two
                    // tetrahedra (where their λ agree) may be counted in either.
                    let (hf, hd) = (hex_matrix(&fast), hex_matrix(&direct));
                    let scale = hd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    let worst = hf.iter().zip(&hd).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                    worst_rel = worst_rel.max(worst / scale);
                    assert!(scale > 0.0 && worst <= 2e-6 * scale, "hexahedron {h}: {worst:e} of {scale:e}");
                }
            }
            eprintln!("spacing {spacing:?}: largest difference {worst_rel:.1e} of the hexahedron's largest entry");
        }
    }
}
