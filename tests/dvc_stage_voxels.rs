//! The Gauss–Newton matrix of a stage runs over the voxels its right-hand side counts: a start
//! field that pushes a band of sampling points out of `g` leaves that band out of both.

mod common;

use common::texture::{make_pair, Texture};
use weavemap::dvc::assemble::{assemble_matrix, assemble_matrix_over, assemble_rhs_over_into, RhsPass, RhsWorkspace};
use weavemap::dvc::gauss_newton::{run_stage, GnWorkspace, StageOptions, System};
use weavemap::dvc::rhs_kernel;
use weavemap::dvc::sparse_pattern::DOFS_PER_NODE;
use weavemap::dvc::stage_voxels::stage_voxels;
use weavemap::dvc::voxel_set::VoxelBits;
use weavemap::dvc::{DvcImages, NodalFields, RegionImages};
use weavemap::mesh::StructuredTetMesh;

const SHAPE: [usize; 3] = [48, 40, 44];
/// The true translation of g: `g(y) = T(y − t)`.
const SHIFT: [f64; 3] = [2.6, -1.8, 1.3];

/// The texture and its translated copy, and a mesh over the whole volume: at `u = SHIFT` the
/// voxels within 2.6, 1.8 and 1.3 voxels of three faces sample outside g.
fn setup() -> (DvcImages, StructuredTetMesh) {
    let tex = Texture::new(11, 60, 5.0, 16.0, 100.0, 20.0);
    let pair = make_pair(SHAPE, &tex, &|_| SHIFT, &|_| 0.0, &|_| 0.0, 0.0, 1);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_volume(SHAPE, [10.0; 3]).unwrap();
    (images, mesh)
}

/// One right-hand side pass at `p` over the voxels `set` keeps.
fn rhs_over(images: &DvcImages, set: &VoxelBits, mesh: &StructuredTetMesh, sys: &System, p: &[f64]) -> RhsPass {
    let mut pass = RhsPass::zeros(p.len(), mesh.n_cells());
    let kernel = rhs_kernel::select();
    assemble_rhs_over_into(
        images,
        Some(set.view()),
        mesh,
        &sys.cells,
        p,
        &mut RhsWorkspace::default(),
        kernel,
        &mut pass,
    );
    pass
}

/// `Σ_{i,j} M[b_i, b_j]`: with `Σₐ Nₐ = 1` at every voxel, the number of voxels `M` sums over.
fn voxels_in(sys: &System, m: &[f64]) -> f64 {
    let n = sys.pattern.n_dofs;
    let ones: Vec<f64> = (0..n).map(|i| if i % DOFS_PER_NODE == 3 { 1.0 } else { 0.0 }).collect();
    let mut y = vec![0.0; n];
    sys.pattern.sym_matvec(m, &ones, &mut y);
    ones.iter().zip(&y).map(|(a, b)| a * b).sum()
}

#[test]
fn the_stage_matrix_counts_exactly_the_voxels_of_the_right_hand_side() {
    let (images, mesh) = setup();
    let sys = System::new(&images, &mesh).unwrap();
    let p0 = NodalFields::translation(mesh.n_nodes(), SHIFT).to_unknowns();
    let mut set = VoxelBits::default();
    let v = stage_voxels(&images, &mesh, &sys.cells, &p0, &mut set);
    // Known truth: voxel i counts along an axis when 0 ≤ i + t ≤ n − 1.
    let along =
        |a: usize| (0..SHAPE[a]).filter(|&i| (0.0..=(SHAPE[a] - 1) as f64).contains(&(i as f64 + SHIFT[a]))).count();
    let inside = (along(0) * along(1) * along(2)) as u64;
    let all = SHAPE.iter().product::<usize>() as u64;
    assert_eq!(v.counted, inside);
    assert_eq!(v.counted + v.left_out, all);
    assert_eq!(set.count(), inside);
    let pass = rhs_over(&images, &set, &mesh, &sys, &p0);
    assert_eq!(pass.count, inside, "the right-hand side counts the stage's voxels");
    let m_stage = assemble_matrix_over(&images, Some(set.view()), &mesh, &sys.cells, &sys.pattern);
    let m_mesh = assemble_matrix(&images, &mesh, &sys.cells, &sys.pattern);
    let (in_stage, in_mesh) = (voxels_in(&sys, &m_stage), voxels_in(&sys, &m_mesh));
    eprintln!("voxels: right-hand side {}, stage M {in_stage:.3}, mesh M {in_mesh:.3}", pass.count);
    assert!((in_stage - inside as f64).abs() < 1e-6 * inside as f64, "{in_stage} vs {inside}");
    // The mesh's M (what every stage used before) holds the band the right-hand side leaves out.
    assert!((in_mesh - all as f64).abs() < 1e-6 * all as f64, "{in_mesh} vs {all}");

    // What a stage uses: the mesh's M less the terms of the voxels left out, summed by the pass
    // that finds the set, equals M assembled over the set.
    let region = RegionImages::whole(&images);
    let (mut set2, mut terms) = (VoxelBits::default(), Vec::new());
    let v2 = region.stage_voxels(&mesh, &sys.cells, &p0, &mut set2, Some((&sys.pattern, &mut terms))).unwrap();
    assert_eq!(v2, v);
    assert!(set2 == set);
    assert!((voxels_in(&sys, &terms) - v.left_out as f64).abs() < 1e-6 * all as f64);
    let scale = m_mesh.iter().map(|a| a.abs()).fold(0.0, f64::max);
    let mut worst = 0.0f64;
    for ((a, b), c) in m_mesh.iter().zip(&terms).zip(&m_stage) {
        worst = worst.max((a - b - c).abs());
    }
    eprintln!(
        "M − left-out terms against M over the set: largest difference {:.2e} of the largest entry",
        worst / scale
    );
    // M is summed by the moment kernel (single-precision lanes, about 5e-7 of a hexahedron's
    // largest entry, see dvc::matrix_kernel), the left-out terms voxel by voxel in double
    // precision. A node's diagonal sums λ² over about 6000 voxels of these 10-voxel elements
    // (about 600 when weighted), so one voxel counted wrongly moves entries by up to about 1e-3
    // of the largest: far above the tolerance.
    assert!(worst <= 1e-6 * scale, "{worst} of {scale}");
}

/// RMS over the nodes of `u − SHIFT`.
fn error(p: &[f64]) -> f64 {
    let e2: f64 = p.chunks(DOFS_PER_NODE).map(|d| (0..3).map(|a| (d[a] - SHIFT[a]).powi(2)).sum::<f64>()).sum();
    (e2 / (p.len() / DOFS_PER_NODE) as f64).sqrt()
}

#[test]
fn a_step_on_the_counted_voxels_lands_nearer_the_known_translation() {
    let (images, mesh) = setup();
    let sys = System::new(&images, &mesh).unwrap();
    let start = [SHIFT[0] + 0.4, SHIFT[1] - 0.3, SHIFT[2] + 0.25];
    let p0 = NodalFields::translation(mesh.n_nodes(), start).to_unknowns();
    let w = sys.weights(40.0, 40.0);
    let reg = sys.regulariser(&w);
    let mut set = VoxelBits::default();
    stage_voxels(&images, &mesh, &sys.cells, &p0, &mut set);
    let pass = rhs_over(&images, &set, &mesh, &sys, &p0);
    let mut rp = vec![0.0; p0.len()];
    sys.pattern.sym_matvec(&reg, &p0, &mut rp);
    // One modified Gauss–Newton step, δp = −(M + R)⁻¹ (Σ φ r + R p), with M over the stage's
    // voxels and with the mesh's M over every voxel.
    let step = |m: &[f32]| {
        let llt = sys.factorise_with(m, &reg, true).unwrap();
        let mut d: Vec<f64> = pass
            .rhs
            .iter()
            .zip(&rp)
            .enumerate()
            .map(|(i, (a, b))| if i % DOFS_PER_NODE >= 3 { 0.0 } else { -(a + b) })
            .collect();
        llt.solve_in_place(&mut d, &mut sys.analysis.solve_buffers().unwrap());
        let p: Vec<f64> = p0.iter().zip(&d).map(|(a, b)| a + b).collect();
        error(&p)
    };
    let m_stage: Vec<f32> = assemble_matrix_over(&images, Some(set.view()), &mesh, &sys.cells, &sys.pattern)
        .iter()
        .map(|&v| v as f32)
        .collect();
    let (before, on_counted, on_all) = (error(&p0), step(&m_stage), step(&sys.m));
    eprintln!("RMS error: start {before:.4}, one step with M on the counted voxels {on_counted:.4}, with M on all {on_all:.4}");
    assert!(on_counted < 0.5 * on_all, "{on_counted} vs {on_all}");
    assert!(on_counted < 0.1 * before, "{on_counted} from {before}");

    // The stage itself (full steps) reaches the translation and reports its voxel set.
    let opts = StageOptions { max_iterations: 30, tolerance: 1e-4, displacement_only: true, ..Default::default() };
    let mut ws = GnWorkspace::new(&sys).unwrap();
    let mut log = Vec::new();
    let r = run_stage(&images, &sys, &w, &p0, 0, 40.0, &opts, &mut ws, &mut log, &mut |_| {}).unwrap();
    let iterations = log.iter().filter(|r| r.update_norm.is_some()).count();
    eprintln!("stage: {iterations} iterations, RMS error {:.5}, {:?}", error(&r.best), r.voxels);
    // (Not 0: the spline of g is less exact within two voxels of its faces, where the band lies.)
    assert!(r.converged && error(&r.best) < 0.02, "error {} after {iterations} iterations", error(&r.best));
    assert!(r.voxels.left_out > 0 && r.voxels.counted == set.count());
}
