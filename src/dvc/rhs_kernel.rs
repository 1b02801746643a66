//! The fast right-hand-side kernel: one hexahedron's `Σ φ r`, eight voxels at a time.
//!
//! Along a row of voxels (x fastest) inside a hexahedron, the tetrahedron changes at most twice,
//! so the row splits into runs of one tetrahedron, on which the shape functions are affine in the
//! voxel offset `n`: `λₐ(n) = λₐ⁰ + n Δλₐ`, and so are the fields `u, b, c` (computed
//! incrementally along the run). Over a whole tetrahedron, `λₐ` is affine in the voxel offset
//! `o = (oₓ, o_y, o_z)` from the hexahedron's first voxel, `λₐ(o) = αₐ + βₐ · o`, so the kernel
//! accumulates per tetrahedron only the four moments `S_k = Σ q_k r` and `X_k, Y_k, Z_k = Σ o q_k r`
//! (with `q = (−∇f, 1, f)`), eight lanes wide (each lane a voxel of an eight-voxel block, lanes
//! outside the run masked), and folds them into the nodes once per hexahedron:
//! `Σ λₐ q_k r = αₐ S_k + βₐ · (X_k, Y_k, Z_k)`. No per-voxel or per-run reduction remains: the
//! single-precision lanes are added into double-precision lanes every 64 rows of the
//! hexahedron, and those summed at its end.
//!
//! The cubic B-spline of `g` is evaluated for eight consecutive voxels together: when their
//! sampling points `x + u(x)` share the integer offset `⌊x + u⌋ − x` along each axis (the rule
//! for a displacement that is smooth at the voxel scale), the four x-taps of the eight points
//! form one contiguous run of eleven coefficients in each of the sixteen (y, z) rows, so each
//! row costs four eight-wide multiply-adds. Blocks that do not qualify (offset changes, points
//! outside `g`, run tails) are evaluated point by point. On x86-64 the kernel is compiled a
//! second time for AVX2 + FMA and chosen at run time.

use super::assemble::{CellSums, VoxelCells, ED};
use super::cubic_sampler::{weights_lanes, LANES, PAD};
use super::functional::DvcImages;
use super::sparse_pattern::DOFS_PER_NODE;
use super::tet_runs::{lambda_affine, lambda_in, row_runs, Run};
use super::voxel_set::VoxelSet;
use crate::mesh::{StructuredTetMesh, KUHN_TETS};

/// Voxels evaluated together.
const W: usize = LANES;

/// Rows of voxels after which the single-precision moment lanes are added into the
/// double-precision ones (each lane then holds at most this many terms).
pub(crate) const FLUSH_ROWS: usize = 64;

/// The per-hexahedron kernel signature. The `Option<VoxelSet>` is the voxel set the sums run over
/// (indexed `[z][y][x]` like `f`; `None`: every voxel), besides the voxels whose sampling point
/// left `g`: the phase mask, or a stage's voxel set ([`super::stage_voxels`]).
pub type CellKernel = fn(
    &DvcImages,
    Option<VoxelSet<'_>>,
    &StructuredTetMesh,
    &VoxelCells,
    usize,
    &[[f32; DOFS_PER_NODE]; 8],
    &mut RowScratch,
    &mut CellSums,
);

/// The fastest kernel this processor runs.
pub fn select() -> CellKernel {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return cell_rhs_avx2;
        }
    }
    cell_rhs_portable
}

/// The kernel compiled for the baseline instruction set.
#[allow(clippy::too_many_arguments)]
pub fn cell_rhs_portable(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    loc: &[[f32; DOFS_PER_NODE]; 8],
    scratch: &mut RowScratch,
    s: &mut CellSums,
) {
    cell_rhs_impl(images, mask, mesh, cells, h, loc, scratch, s)
}

#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn cell_rhs_avx2(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    loc: &[[f32; DOFS_PER_NODE]; 8],
    scratch: &mut RowScratch,
    s: &mut CellSums,
) {
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn inner(
        images: &DvcImages,
        mask: Option<VoxelSet<'_>>,
        mesh: &StructuredTetMesh,
        cells: &VoxelCells,
        h: usize,
        loc: &[[f32; DOFS_PER_NODE]; 8],
        scratch: &mut RowScratch,
        s: &mut CellSums,
    ) {
        cell_rhs_impl(images, mask, mesh, cells, h, loc, scratch, s)
    }
    // SAFETY: `select` returns this kernel only when the processor has AVX2 and FMA.
    unsafe { inner(images, mask, mesh, cells, h, loc, scratch, s) }
}

/// Hints the processor to load `data[start..start + len]` (no effect past the end).
#[inline(always)]
fn prefetch<T>(data: &[T], start: usize, len: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let end = (start + len).min(data.len());
        let line = (64 / std::mem::size_of::<T>().max(1)).max(1);
        let mut v = start;
        while v < end {
            // SAFETY: the pointer is inside `data`; prefetching never faults or writes.
            unsafe {
                std::arch::x86_64::_mm_prefetch(data.as_ptr().add(v) as *const i8, std::arch::x86_64::_MM_HINT_T0)
            };
            v += line;
        }
        if end > start {
            // The last element's line, when the range ends inside a line the loop did not reach.
            // SAFETY: as above.
            unsafe {
                std::arch::x86_64::_mm_prefetch(data.as_ptr().add(end - 1) as *const i8, std::arch::x86_64::_MM_HINT_T0)
            };
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (data, start, len);
}

/// Per-thread row buffers of the kernel, structure of arrays.
#[derive(Debug, Clone, Default)]
pub struct RowScratch {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    w: Vec<f32>,
    g: Vec<f32>,
    r: Vec<f32>,
    q: [Vec<f32>; DOFS_PER_NODE],
}

impl RowScratch {
    /// `(address, capacity)` of every buffer, to check that passes reuse them.
    pub fn buffers(&self) -> Vec<(usize, usize)> {
        [&self.x, &self.y, &self.z, &self.b, &self.c, &self.w, &self.g, &self.r]
            .into_iter()
            .chain(self.q.iter())
            .map(|v| (v.as_ptr() as usize, v.capacity()))
            .collect()
    }

    fn resize(&mut self, n: usize) {
        for v in
            [&mut self.x, &mut self.y, &mut self.z, &mut self.b, &mut self.c, &mut self.w, &mut self.g, &mut self.r]
        {
            v.resize(n, 0.0);
        }
        for v in self.q.iter_mut() {
            v.resize(n, 0.0);
        }
    }
}

/// `a · b`, lane by lane.
#[inline(always)]
fn mul_lanes(a: &[f32; W], b: &[f32; W]) -> [f32; W] {
    std::array::from_fn(|l| a[l] * b[l])
}

/// `acc += a`, lane by lane.
#[inline(always)]
fn add_lanes(acc: &mut [f32; W], a: &[f32; W]) {
    for l in 0..W {
        acc[l] += a[l];
    }
}

/// `acc += a · b`, lane by lane.
#[inline(always)]
fn fma_lanes(acc: &mut [f32; W], a: &[f32; W], b: &[f32; W]) {
    for l in 0..W {
        acc[l] += a[l] * b[l];
    }
}

/// `acc += lanes` in double precision, then `lanes = 0`.
#[inline(always)]
pub(crate) fn flush_lanes(acc: &mut [f64; W], lanes: &mut [f32; W]) {
    for l in 0..W {
        acc[l] += lanes[l] as f64;
        lanes[l] = 0.0;
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn cell_rhs_impl(
    images: &DvcImages,
    mask: Option<VoxelSet<'_>>,
    mesh: &StructuredTetMesh,
    cells: &VoxelCells,
    h: usize,
    loc: &[[f32; DOFS_PER_NODE]; 8],
    scratch: &mut RowScratch,
    out: &mut CellSums,
) {
    *out = CellSums::default();
    let rbox = images.reference_box();
    let reference = images.reference.as_slice().expect("reference volume is contiguous");
    let (coef, sy, sz) = images.g.padded();
    let gmax = images.g.shape().map(|n| (n - 1) as f32);
    // The planes of g's coefficients held (the whole volume's, or a block's g box).
    let (gz0, gz1) = images.g.z_box();
    let (zlo, zhi) = (gz0 as f32, (gz1 - 1) as f32);
    let mut box_miss = 0.0f32;
    let c = mesh.cell_ijk(h);
    let [rx, ry, rz] = cells.of(c);
    let len = rx.1 - rx.0;
    if len == 0 {
        return;
    }
    scratch.resize(len.div_ceil(W) * W);
    let inv = mesh.spacing.map(|s| 1.0 / s);
    let xi_of = |a: usize, i: usize| ((i as f64 - mesh.origin[a]) * inv[a] - c[a] as f64) as f32;
    let dxi = inv[0] as f32;
    let clamp = |v: f32| v.clamp(0.0, 1.0);
    let mut outside = 0.0f32;
    let mut runs = [Run::default(); 3];
    // Per tetrahedron, unknown and lane: the moments Σ q r, Σ oₓ q r, Σ o_y q r, Σ o_z q r of
    // the voxel offsets o from the hexahedron's first voxel, and Σ r², Σ w.
    let mut mom = [[[[0.0f32; W]; 4]; DOFS_PER_NODE]; 6];
    let mut sums = [[[0.0f32; W]; 2]; 6];
    // The same in double precision, where the single-precision lanes are flushed every
    // [`FLUSH_ROWS`] rows (so that no f32 lane sums more than that many terms, whatever the
    // element size); `touched` marks the tetrahedra met since the last flush.
    let mut mom64 = [[[[0.0f64; W]; 4]; DOFS_PER_NODE]; 6];
    let mut sums64 = [[[0.0f64; W]; 2]; 6];
    let mut touched = [false; 6];
    let mut rows = 0;
    let padded_len = len.div_ceil(W) * W;
    let lane_offsets: [f32; W] = std::array::from_fn(|l| l as f32);
    for k in rz.0..rz.1 {
        let xz = xi_of(2, k);
        for j in ry.0..ry.1 {
            let xy = xi_of(1, j);
            let row = rbox.index(rx.0, j, k);
            // The reference rows of a hexahedron are far apart in memory: ask for the next one now.
            let (sx0, sx1) = (rbox.shape[0], rbox.shape[1]);
            let next = if j + 1 < ry.1 { row + sx0 } else { row + sx0 * (sx1 - (ry.1 - ry.0 - 1)) };
            prefetch(reference, next, len);
            prefetch(images.gradient.raw(), next, len);
            // (a) Runs of one tetrahedron, and the sampling points and grey-level fields.
            let xr0 = xi_of(0, rx.0);
            let (cy, cz) = (clamp(xy), clamp(xz));
            let n_runs = row_runs(xr0, dxi, cy, cz, len, &mut runs);
            for run in &runs[..n_runs] {
                let (i, e, t) = (run.start, run.end, run.t);
                let xi0 = xr0 + i as f32 * dxi;
                let l0 = lambda_in(t, [xi0, xy, xz]);
                let l1 = lambda_in(t, [xi0 + dxi, xy, xz]);
                let dl: [f32; 4] = std::array::from_fn(|a| l1[a] - l0[a]);
                let cs = &KUHN_TETS[t];
                let mut f0 = [0.0f32; DOFS_PER_NODE];
                let mut df = [0.0f32; DOFS_PER_NODE];
                for a in 0..4 {
                    let nv = &loc[cs[a]];
                    for q in 0..DOFS_PER_NODE {
                        f0[q] += l0[a] * nv[q];
                        df[q] += dl[a] * nv[q];
                    }
                }
                f0[0] += (rx.0 + i) as f32;
                df[0] += 1.0;
                f0[1] += j as f32;
                f0[2] += k as f32;
                for (d, buf) in [&mut scratch.x, &mut scratch.y, &mut scratch.z, &mut scratch.b, &mut scratch.c]
                    .into_iter()
                    .enumerate()
                {
                    for (n, v) in buf[i..e].iter_mut().enumerate() {
                        *v = f0[d] + n as f32 * df[d];
                    }
                }
            }
            // Padding lanes repeat the last voxel's point one voxel further on, with zero weight.
            for v in len..padded_len {
                scratch.x[v] = scratch.x[len - 1] + (v - len + 1) as f32;
                scratch.y[v] = scratch.y[len - 1];
                scratch.z[v] = scratch.z[len - 1];
                scratch.b[v] = 0.0;
                scratch.c[v] = 0.0;
            }
            // Voxels that count: in the row, in the mask, sampling point inside g.
            {
                let (xs, ys, zs) = (&scratch.x[..len], &scratch.y[..len], &scratch.z[..len]);
                let ws = &mut scratch.w[..len];
                let excursion =
                    |x: f32, y: f32, z: f32| (-x).max(x - gmax[0]).max(-y).max(y - gmax[1]).max(-z).max(z - gmax[2]);
                match mask {
                    None => {
                        for (((w, &x), &y), &z) in ws.iter_mut().zip(xs).zip(ys).zip(zs) {
                            let o = excursion(x, y, z);
                            outside = outside.max(o);
                            *w = if o <= 0.0 { 1.0 } else { 0.0 };
                        }
                    }
                    Some(m) => {
                        for (t, (((w, &x), &y), &z)) in ws.iter_mut().zip(xs).zip(ys).zip(zs).enumerate() {
                            let o = if m.contains(row + t) { excursion(x, y, z) } else { f32::INFINITY };
                            if o.is_finite() {
                                outside = outside.max(o);
                            }
                            *w = if o <= 0.0 { 1.0 } else { 0.0 };
                        }
                    }
                }
                scratch.w[len..padded_len].fill(0.0);
            }
            // (b) g at the sampling points, eight at a time.
            for b0 in (0..len).step_by(W) {
                let bx: &[f32; W] = scratch.x[b0..b0 + W].try_into().expect("block");
                let by: &[f32; W] = scratch.y[b0..b0 + W].try_into().expect("block");
                let bz: &[f32; W] = scratch.z[b0..b0 + W].try_into().expect("block");
                let mut fl = [[0.0f32; W]; 3];
                let mut inside = true;
                for l in 0..W {
                    fl[0][l] = bx[l].floor();
                    fl[1][l] = by[l].floor();
                    fl[2][l] = bz[l].floor();
                    inside &= bx[l] >= 0.0
                        && bx[l] <= gmax[0]
                        && by[l] >= 0.0
                        && by[l] <= gmax[1]
                        && bz[l] >= zlo
                        && bz[l] <= zhi;
                }
                let same = inside
                    && (1..W).all(|l| fl[0][l] - l as f32 == fl[0][0] && fl[1][l] == fl[1][0] && fl[2][l] == fl[2][0]);
                let gv: &mut [f32; W] = (&mut scratch.g[b0..b0 + W]).try_into().expect("block");
                if same {
                    let frac = |p: &[f32; W], f: &[f32; W]| -> [f32; W] { std::array::from_fn(|l| p[l] - f[l]) };
                    let wx = weights_lanes(&frac(bx, &fl[0]));
                    let wy = weights_lanes(&frac(by, &fl[1]));
                    let wz = weights_lanes(&frac(bz, &fl[2]));
                    // Padded index of tap 0 of lane 0.
                    let base = (fl[0][0] as usize + PAD - 1)
                        + sy * (fl[1][0] as usize + PAD - 1)
                        + sz * (fl[2][0] as usize + PAD - 1 - gz0);
                    if b0 == 0 {
                        // The next row of voxels needs one coefficient row further along y in
                        // each of its four z planes: ask for them now.
                        for kz in 0..4 {
                            prefetch(coef, base + kz * sz + 4 * sy, len + 3);
                        }
                    }
                    *gv = images.g.lanes_at(base, &wx, &wy, &wz);
                } else {
                    for l in 0..W {
                        gv[l] = if scratch.w[b0 + l] != 0.0 {
                            // A point inside g but outside the planes held: the block's g box must
                            // grow (the caller redoes the block).
                            box_miss = box_miss.max((zlo - bz[l]).max(bz[l] - zhi));
                            images.g.value([bx[l], by[l], bz[l]])
                        } else {
                            0.0
                        };
                    }
                }
            }
            // (c) Residuals and q r = (−∇f, 1, f) r.
            {
                let [q0, q1, q2, q3, q4] = &mut scratch.q;
                images.gradient.row(row, len, q0, q1, q2);
                let refs = &reference[row..row + len];
                let (ws, bs, cs, gs) = (&scratch.w[..len], &scratch.b[..len], &scratch.c[..len], &scratch.g[..len]);
                let rs = &mut scratch.r[..len];
                let (q0, q1, q2, q3, q4) =
                    (&mut q0[..len], &mut q1[..len], &mut q2[..len], &mut q3[..len], &mut q4[..len]);
                for v in 0..len {
                    let fv = refs[v];
                    let r = ws[v] * (fv * (1.0 + cs[v]) + bs[v] - gs[v]);
                    rs[v] = r;
                    q0[v] *= -r;
                    q1[v] *= -r;
                    q2[v] *= -r;
                    q3[v] = r;
                    q4[v] = fv * r;
                }
            }
            // Padding lanes hold zeros (the masks below multiply them by 0).
            for v in len..padded_len {
                scratch.r[v] = 0.0;
                for q in scratch.q.iter_mut() {
                    q[v] = 0.0;
                }
            }
            // (d) The moments of each run's tetrahedron, eight lanes at a time (lanes outside the
            // run masked off).
            let (oy, oz) = ((j - ry.0) as f32, (k - rz.0) as f32);
            for run in &runs[..n_runs] {
                let (a0, a1) = (run.start, run.end);
                touched[run.t] = true;
                let (m, rs) = (&mut mom[run.t], &mut sums[run.t]);
                for b0 in (a0 / W * W..a1).step_by(W) {
                    let lane: [u32; W] = std::array::from_fn(|l| (b0 + l) as u32);
                    let mask: [f32; W] =
                        std::array::from_fn(|l| ((lane[l] >= a0 as u32) & (lane[l] < a1 as u32)) as u32 as f32);
                    let ox: [f32; W] = std::array::from_fn(|l| b0 as f32 + lane_offsets[l]);
                    for d in 0..DOFS_PER_NODE {
                        let q: &[f32; W] = scratch.q[d][b0..b0 + W].try_into().expect("block");
                        let mq = mul_lanes(&mask, q);
                        let md = &mut m[d];
                        add_lanes(&mut md[0], &mq);
                        fma_lanes(&mut md[1], &ox, &mq);
                        fma_lanes(&mut md[2], &[oy; W], &mq);
                        fma_lanes(&mut md[3], &[oz; W], &mq);
                    }
                    let r: &[f32; W] = scratch.r[b0..b0 + W].try_into().expect("block");
                    let w: &[f32; W] = scratch.w[b0..b0 + W].try_into().expect("block");
                    let mr = mul_lanes(&mask, r);
                    fma_lanes(&mut rs[0], &mr, r);
                    fma_lanes(&mut rs[1], &mask, w);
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
                for (acc, lanes) in sums64[t].iter_mut().zip(sums[t].iter_mut()) {
                    flush_lanes(acc, lanes);
                }
            }
        }
    }
    // Σ λₐ q r = αₐ Σ q r + βₐ · Σ o q r per tetrahedron, with λ affine in the offsets.
    let step = inv;
    let xi0 = [0, 1, 2].map(|a| ([rx.0, ry.0, rz.0][a] as f64 - mesh.origin[a]) * inv[a] - c[a] as f64);
    let lanes = |v: &[f64; W]| v.iter().sum::<f64>();
    for t in 0..6 {
        let count = lanes(&sums64[t][1]);
        if count == 0.0 {
            // No voxel counts (w = 0 makes r and q r exactly 0): the sums stay 0.
            continue;
        }
        let (alpha, beta) = lambda_affine(t, xi0, step);
        let e = &mut out.rhs[t];
        for d in 0..DOFS_PER_NODE {
            let m = [0, 1, 2, 3].map(|i| lanes(&mom64[t][d][i]));
            for a in 0..4 {
                e[DOFS_PER_NODE * a + d] = alpha[a] * m[0] + beta[a][0] * m[1] + beta[a][1] * m[2] + beta[a][2] * m[3];
            }
        }
        out.r2[t] = lanes(&sums64[t][0]);
        out.count[t] = count.round() as u32;
    }
    out.outside = outside;
    out.g_box_miss = box_miss;
    debug_assert_eq!(ED, 4 * DOFS_PER_NODE);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dvc::assemble::{cell_rhs_reference, gather};
    use ndarray::Array3;

    #[test]
    fn fast_kernel_matches_the_voxel_by_voxel_sums() {
        let (nx, ny, nz) = (37, 29, 23);
        let tex = |x: f64, y: f64, z: f64| {
            100.0 + 20.0 * ((0.7 * x + 0.3 * y).sin() + (0.5 * y - 0.4 * z).cos() + (0.35 * z + 0.6 * x).sin())
        };
        let f = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64, j as f64, k as f64) as f32);
        let g =
            Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| tex(i as f64 - 0.7, j as f64 + 0.4, k as f64 - 0.2) as f32);
        let mask = Array3::from_shape_fn((nz, ny, nx), |(k, j, i)| ((i * 7 + j * 3 + k) % 11 != 0) as u8);
        // Hexahedra of 63 rows, and of 154 (more than FLUSH_ROWS: several flushes per hexahedron).
        for (with_mask, spacing) in [(false, [18.0, 9.0, 7.0]), (true, [18.0, 9.0, 7.0]), (true, [12.0, 14.0, 11.0])] {
            let images = DvcImages::new(f.view(), g.view(), with_mask.then(|| mask.clone())).unwrap();
            let mesh = StructuredTetMesh::over_box([0.0; 3], [36.0, 28.0, 22.0], spacing).unwrap();
            let cells = VoxelCells::new(&mesh, images.shape());
            // A smooth field that pushes some sampling points out of g at the borders.
            let p: Vec<f64> = (0..mesh.n_nodes())
                .flat_map(|n| {
                    let x = mesh.node_position(n);
                    [0.7 + 0.0213 * x[1], -0.4 + 0.0307 * x[2], 0.2 - 0.0113 * x[0], 1.0 + 0.1 * x[0], 0.01 * x[1]]
                })
                .collect();
            let mut scratch = RowScratch::default();
            for kernel in [cell_rhs_portable as CellKernel, select()] {
                for h in 0..mesh.n_cells() {
                    let loc = gather(&mesh, h, &p);
                    let (mut a, mut b) = (CellSums::default(), CellSums::default());
                    let m = images.mask.as_ref().map(|m| VoxelSet::Bytes(m.as_slice().unwrap()));
                    cell_rhs_reference(&images, m, &mesh, &cells, h, &loc, &mut scratch, &mut a);
                    kernel(&images, m, &mesh, &cells, h, &loc, &mut scratch, &mut b);
                    // Voxels on a face between two tetrahedra may go to either (same fields there):
                    // compare per hexahedron and per hexahedron corner.
                    let count = |s: &CellSums| s.count.iter().sum::<u32>();
                    assert_eq!(count(&a), count(&b), "cell {h}");
                    assert!((a.outside - b.outside).abs() < 1e-4);
                    let (ra, rb) = (a.r2.iter().sum::<f64>(), b.r2.iter().sum::<f64>());
                    assert!((ra - rb).abs() <= 1e-4 * (1.0 + ra), "r2 {ra} vs {rb}");
                    let corners = |s: &CellSums| {
                        let mut c = [[0.0f64; DOFS_PER_NODE]; 8];
                        for t in 0..6 {
                            for n in 0..4 {
                                for d in 0..DOFS_PER_NODE {
                                    c[KUHN_TETS[t][n]][d] += s.rhs[t][DOFS_PER_NODE * n + d];
                                }
                            }
                        }
                        c
                    };
                    let (ca, cb) = (corners(&a), corners(&b));
                    let scale = 1.0 + ca.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
                    for n in 0..8 {
                        for d in 0..DOFS_PER_NODE {
                            assert!((ca[n][d] - cb[n][d]).abs() <= 1e-4 * scale, "cell {h} corner {n} dof {d}");
                        }
                    }
                }
            }
        }
    }
}
