//! The conjugate-gradient solver of the Gauss–Newton system against the direct Cholesky solve, its
//! preconditioners against plain conjugate gradient, and whole registrations by either solver.
//!
//! The systems are those of a small textured pair (the patch tests' texture under a smooth
//! displacement), so `M` has the image term's real structure and the regularisers their
//! stage weights.

mod common;

use common::texture::{make_pair, Texture};
use weavemap::dvc::conjugate_gradient::{
    self as cg, CgBuffers, CgOptions, Identity, Preconditioner, StageOperator, SymmetricRows,
};
use weavemap::dvc::earlier_stage_factor::EarlierStageFactor;
use weavemap::dvc::gauss_newton::System;
use weavemap::dvc::node_block_jacobi::NodeBlockJacobi;
use weavemap::dvc::sparse_pattern::DOFS_PER_NODE;
use weavemap::dvc::two_level::{CoarseSpace, TwoLevel};
use weavemap::dvc::{register, DvcImages, NodalFields, RegisterOptions, SolverChoice};
use weavemap::mesh::StructuredTetMesh;

fn images(shape: [usize; 3]) -> DvcImages {
    let tex = Texture::new(7, 60, 5.0, 16.0, 100.0, 20.0);
    let w = |x: [f64; 3]| {
        let s = (x[0] * 0.05).sin() * (x[2] * 0.04).cos();
        [1.1 + 0.6 * s, -0.5 + 0.4 * (x[1] * 0.06).sin(), 0.3 * s]
    };
    let pair = make_pair(shape, &tex, &w, &|x| 2.0 * (x[1] * 0.05).sin(), &|x| 0.05 * (x[0] * 0.04).cos(), 1.0, 3);
    DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap()
}

/// The pair, its system on `h`-voxel elements 5 voxels inside the borders, and the stage matrix at
/// the length `l` (lower triangle, the direct path's shift included).
fn system(shape: [usize; 3], h: f64) -> (DvcImages, System) {
    let images = images(shape);
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [h; 3]).unwrap();
    let sys = System::new(&images, &mesh).unwrap();
    (images, sys)
}

fn stage_matrix(sys: &System, l: f64) -> Vec<f32> {
    let reg = sys.regulariser(&sys.weights(l, l));
    let mut a = Vec::new();
    cg::stage_matrix_into(&sys.pattern, &sys.m, &reg, &mut a);
    a
}

/// A right-hand side of the Gauss–Newton kind: smooth in every unknown, with some noise.
fn rhs(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let node = (i / DOFS_PER_NODE) as f64;
            (node * 0.013).sin()
                + 0.3 * (node * 0.0021 + (i % DOFS_PER_NODE) as f64).cos()
                + 0.05 * ((i * 7919) % 13) as f64
        })
        .collect()
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn relative_residual(op: &StageOperator<'_>, x: &[f64], b: &[f64]) -> f64 {
    let mut ax = vec![0.0; b.len()];
    op.apply(x, &mut ax);
    let r: Vec<f64> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    norm(&r) / norm(b)
}

fn solve(op: &StageOperator<'_>, pre: &mut dyn Preconditioner, b: &[f64], opts: &CgOptions) -> (Vec<f64>, usize, bool) {
    let mut x = b.to_vec();
    let mut bufs = CgBuffers::default();
    let out = cg::solve_in_place(op, pre, &mut x, opts, &mut bufs);
    (x, out.iterations, out.converged)
}

#[test]
fn serial_and_parallel_products_agree() {
    let (_, sys) = system([40, 36, 44], 8.0);
    let a = stage_matrix(&sys, 40.0);
    let rows = SymmetricRows::new(&sys.pattern).unwrap();
    let x = rhs(sys.pattern.n_dofs);
    let (mut par, mut ser, mut reference) = (vec![0.0; x.len()], vec![0.0; x.len()], vec![0.0; x.len()]);
    rows.matvec(&sys.pattern, &a, &x, &mut par);
    rows.matvec_serial(&sys.pattern, &a, &x, &mut ser);
    // Each row is summed in the same order either way: the same bits.
    assert!(par.iter().zip(&ser).all(|(p, s)| p.to_bits() == s.to_bits()));
    // Against the column-wise product of the pattern (another summation order): to 1e-12.
    sys.pattern.sym_matvec(&a, &x, &mut reference);
    let scale = reference.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let diff = par.iter().zip(&reference).map(|(p, r)| (p - r).abs()).fold(0.0, f64::max);
    assert!(diff <= 1e-12 * scale, "row-wise and column-wise products differ by {diff:e} (scale {scale:e})");
}

#[test]
fn conjugate_gradient_agrees_with_the_direct_solve() {
    let (_, sys) = system([40, 36, 44], 8.0);
    let a = stage_matrix(&sys, 40.0);
    let rows = SymmetricRows::new(&sys.pattern).unwrap();
    let op = StageOperator { pattern: &sys.pattern, rows: &rows, vals: &a, frozen_bc: false };
    let b = rhs(sys.pattern.n_dofs);
    // The direct solution of the same (single-precision-valued) matrix, in double precision.
    let double: Vec<f64> = a.iter().map(|&v| v as f64).collect();
    let factor = sys.analysis.factorise_double(&sys.pattern, &double).unwrap();
    let mut x_direct = b.clone();
    factor.solve_in_place(&mut x_direct, &mut sys.analysis.solve_buffers().unwrap());
    let direct_residual = relative_residual(&op, &x_direct, &b);
    assert!(direct_residual < 1e-9, "direct residual {direct_residual:e}");
    let space = CoarseSpace::new(&sys.mesh, &sys.pattern, 2).unwrap();
    let mut two_level = TwoLevel::new(op, &space).unwrap();
    for tol in [1e-4, 1e-8] {
        let opts = CgOptions { tolerance: tol, max_iterations: 1000 };
        let (x, its, converged) = solve(&op, &mut two_level, &b, &opts);
        assert!(converged, "not converged to {tol:e} in {its} iterations");
        // The recurrence's residual is the true one up to rounding.
        let rel = relative_residual(&op, &x, &b);
        assert!(rel <= 1.1 * tol, "relative residual {rel:e} for a tolerance {tol:e}");
        // The error e = x − x_direct solves A e = r, so ‖e‖ / ‖x‖ ≤ κ ‖r‖ / ‖b‖ ≤ κ tol. κ of this
        // system is not computed here; 10³ tol is a loose bound (the measured differences are
        // below 10⁻³ tol).
        let e: Vec<f64> = x.iter().zip(&x_direct).map(|(a, b)| a - b).collect();
        let rel_err = norm(&e) / norm(&x_direct);
        assert!(rel_err <= 1e3 * tol, "solution differs by {rel_err:e} at a tolerance {tol:e}");
        eprintln!("tolerance {tol:e}: {its} iterations, residual {rel:.2e}, solution difference {rel_err:.2e}");
    }
}

#[test]
fn every_preconditioner_lowers_the_iteration_count() {
    let (_, sys) = system([48, 40, 44], 6.0);
    let (l_prev, l) = (80.0, 40.0);
    let a = stage_matrix(&sys, l);
    let rows = SymmetricRows::new(&sys.pattern).unwrap();
    let op = StageOperator { pattern: &sys.pattern, rows: &rows, vals: &a, frozen_bc: false };
    let b = rhs(sys.pattern.n_dofs);
    let opts = CgOptions { tolerance: 1e-6, max_iterations: 20000 };
    let (_, plain, plain_converged) = solve(&op, &mut Identity, &b, &opts);
    let (_, jacobi, _) = solve(&op, &mut NodeBlockJacobi::new(&op), &b, &opts);
    let prev_reg = sys.regulariser(&sys.weights(l_prev, l_prev));
    let factor = sys.factorise(&prev_reg, false).unwrap();
    let mut bufs = sys.analysis.solve_buffers().unwrap();
    let (_, earlier, earlier_converged) =
        solve(&op, &mut EarlierStageFactor { factor: &factor, bufs: &mut bufs }, &b, &opts);
    let space = CoarseSpace::new(&sys.mesh, &sys.pattern, 2).unwrap();
    let (_, two_level, two_level_converged) = solve(&op, &mut TwoLevel::new(op, &space).unwrap(), &b, &opts);
    eprintln!(
        "{} unknowns, tolerance 1e-6: plain {plain}{}, node-block Jacobi {jacobi}, factor at l = {l_prev} {earlier}, \
         two-level {two_level}",
        sys.pattern.n_dofs,
        if plain_converged { "" } else { " (cap)" }
    );
    assert!(earlier_converged && two_level_converged);
    assert!(jacobi < plain, "node-block Jacobi {jacobi} vs plain {plain}");
    assert!(earlier < plain, "earlier factor {earlier} vs plain {plain}");
    assert!(two_level < plain, "two-level {two_level} vs plain {plain}");
    assert!(two_level < jacobi, "two-level {two_level} vs its smoother alone {jacobi}");
}

#[test]
fn the_coarse_system_is_the_galerkin_product() {
    // 8 × 6 × 4 fine cells, a coarse grid of 4 × 3 × 2: the Kuhn split of the fine grid refines
    // the coarse one, so every fine node is a coarse node or a coarse edge's midpoint.
    let (_, sys) = system([40, 36, 28], 4.0);
    assert_eq!(sys.mesh.cells, [7, 6, 4]);
    let a = stage_matrix(&sys, 30.0);
    let rows = SymmetricRows::new(&sys.pattern).unwrap();
    let op = StageOperator { pattern: &sys.pattern, rows: &rows, vals: &a, frozen_bc: false };
    let space = CoarseSpace::new(&sys.mesh, &sys.pattern, 2).unwrap();
    assert_eq!(space.coarse.cells, [4, 3, 2]);
    for n in 0..sys.mesh.n_nodes() {
        let w = space.weights(n);
        let used: Vec<f64> = w.iter().filter(|p| p.1 != 0.0).map(|p| p.1).collect();
        assert!((used.iter().sum::<f64>() - 1.0).abs() < 1e-12, "weights of node {n} sum to {used:?}");
        let ijk = sys.mesh.node_ijk(n);
        // Along x, 7 fine cells in 4 coarse ones: the last fine layer is inside a coarse cell.
        if ijk[0] < 7 {
            assert!(used.len() <= 2, "fine node {ijk:?} has {} coarse weights", used.len());
        }
    }
    let ac = space.galerkin(&op);
    let coarse = space.pattern();
    let nc = coarse.n_dofs;
    // uᵀ A_c v = (P u)ᵀ A (P v) for a few coarse vectors (A_c's diagonal shift is 10⁻¹⁰).
    for seed in 0..3 {
        let u: Vec<f64> = (0..nc).map(|i| ((i * 31 + seed * 7) as f64 * 0.37).sin()).collect();
        let v: Vec<f64> = (0..nc).map(|i| ((i * 17 + seed * 5) as f64 * 0.53).cos()).collect();
        let mut acv = vec![0.0; nc];
        coarse.sym_matvec(&ac, &v, &mut acv);
        let coarse_form: f64 = u.iter().zip(&acv).map(|(a, b)| a * b).sum();
        let (mut pu, mut pv, mut apv) =
            (vec![0.0; sys.pattern.n_dofs], vec![0.0; sys.pattern.n_dofs], vec![0.0; sys.pattern.n_dofs]);
        space.prolong_add(&u, &mut pu);
        space.prolong_add(&v, &mut pv);
        op.apply(&pv, &mut apv);
        let fine_form: f64 = pu.iter().zip(&apv).map(|(a, b)| a * b).sum();
        let scale = (coarse.quad_form(&ac, &u) * coarse.quad_form(&ac, &v)).sqrt();
        assert!(
            (coarse_form - fine_form).abs() <= 1e-9 * scale,
            "uᵀ A_c v = {coarse_form}, (Pu)ᵀ A (Pv) = {fine_form}"
        );
    }
}

/// A small registration by `solver`.
fn registration(images: &DvcImages, mesh: &StructuredTetMesh, solver: SolverChoice) -> NodalFields {
    registration_with(images, mesh, solver, true)
}

fn registration_with(images: &DvcImages, mesh: &StructuredTetMesh, solver: SolverChoice, grey: bool) -> NodalFields {
    let opts = RegisterOptions {
        grey_level_correction: grey,
        // 30 → 22 within the reuse bound (the reused factor's conjugate gradient runs), 15 maybe not.
        lengths: vec![30.0, 22.0, 15.0],
        tolerance: 1e-4,
        pyramid_max_factor: 1,
        solver,
        cg: CgOptions { tolerance: 1e-6, max_iterations: 500 },
        ..Default::default()
    };
    let initial = NodalFields::translation(mesh.n_nodes(), [1.0, -0.5, 0.0]);
    let reg = register(images, mesh, &initial, &opts).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    if !matches!(solver, SolverChoice::Direct) {
        assert!(reg.log.iter().any(|r| r.cg_iterations.is_some_and(|n| n > 0)));
    }
    reg.fields
}

/// The largest difference of any component of two nodal displacement fields, voxels.
fn largest_difference(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter().zip(b).map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)).fold(0.0, f64::max)
}

#[test]
fn registrations_by_conjugate_gradient_agree_with_the_direct_one() {
    let shape = [48, 40, 44];
    let images = images(shape);
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [8.0; 3]).unwrap();
    let direct = registration(&images, &mesh, SolverChoice::Direct);
    // Both iterations approach the same fixed point (Σ φ r + R p = 0, recomputed exactly at every
    // iterate) and stop when the update is below 10⁻⁴ voxel: with a contraction q ≤ 1/2 each ends
    // within 10⁻⁴ of it, so they agree to a few 10⁻⁴ voxel, two orders below 0.01.
    for solver in [SolverChoice::ConjugateGradient { max_coarse_factor_bytes: 1 << 30 }, SolverChoice::ReusedFactor] {
        let other = registration(&images, &mesh, solver);
        let diff = largest_difference(&direct.u, &other.u);
        eprintln!("{solver:?}: largest nodal displacement difference {diff:.2e} voxel");
        assert!(diff < 1e-3, "{solver:?}: nodal displacements differ by {diff} voxel");
    }
    // Displacement only: the grey-level unknowns held at zero (projected out of the iteration).
    let direct = registration_with(&images, &mesh, SolverChoice::Direct, false);
    let other =
        registration_with(&images, &mesh, SolverChoice::ConjugateGradient { max_coarse_factor_bytes: 1 << 30 }, false);
    assert!(other.b.iter().chain(&other.c).all(|&v| v == 0.0));
    let diff = largest_difference(&direct.u, &other.u);
    eprintln!("displacement only: largest nodal displacement difference {diff:.2e} voxel");
    assert!(diff < 1e-3, "displacement only: nodal displacements differ by {diff} voxel");
}

#[test]
fn bad_solver_options_are_errors() {
    assert!(SolverChoice::parse("fast", None).is_err());
    assert!(SolverChoice::parse("auto", Some(-1.0)).is_err());
    assert!(SolverChoice::parse("auto", Some(f64::NAN)).is_err());
    assert!(SolverChoice::parse("cg", Some(0.0)).is_err());
    assert!(SolverChoice::parse("direct", Some(2.0)).is_err(), "a budget means nothing to the direct solver");
    assert_eq!(SolverChoice::parse("auto", Some(1.0)).unwrap(), SolverChoice::Auto { max_factor_bytes: 1 << 30 });
    assert_eq!(SolverChoice::parse("direct", None).unwrap(), SolverChoice::Direct);
    // Auto takes the direct factor within the budget (reused across stages when it is large) and
    // conjugate gradient over it.
    use weavemap::dvc::gauss_newton::StageSolver;
    use weavemap::dvc::schedule::REUSE_FROM_FACTOR_BYTES;
    let auto = SolverChoice::Auto { max_factor_bytes: 1000 };
    assert!(matches!(auto.stage_solver(1000).unwrap().0, StageSolver::Direct));
    assert!(matches!(auto.stage_solver(1001).unwrap().0, StageSolver::TwoLevel { .. }));
    let auto = SolverChoice::Auto { max_factor_bytes: 4 * REUSE_FROM_FACTOR_BYTES };
    assert!(matches!(auto.stage_solver(REUSE_FROM_FACTOR_BYTES).unwrap().0, StageSolver::Direct));
    assert!(matches!(auto.stage_solver(REUSE_FROM_FACTOR_BYTES + 1).unwrap().0, StageSolver::EarlierFactor));
    assert!(matches!(auto.stage_solver(4 * REUSE_FROM_FACTOR_BYTES + 1).unwrap().0, StageSolver::TwoLevel { .. }));
    assert!(SolverChoice::Auto { max_factor_bytes: 0 }.stage_solver(10).is_err());
    for cg in [
        CgOptions { tolerance: 0.0, max_iterations: 10 },
        CgOptions { tolerance: 1.5, max_iterations: 10 },
        CgOptions { tolerance: f64::NAN, max_iterations: 10 },
        CgOptions { tolerance: 1e-4, max_iterations: 0 },
    ] {
        assert!(cg.validate().is_err(), "{cg:?}");
        let shape = [24, 24, 24];
        let images = images(shape);
        let mesh = StructuredTetMesh::over_volume(shape, [8.0; 3]).unwrap();
        let opts = RegisterOptions { lengths: vec![20.0], cg, ..Default::default() };
        let initial = NodalFields::translation(mesh.n_nodes(), [0.0; 3]);
        assert!(register(&images, &mesh, &initial, &opts).is_err(), "{cg:?} accepted");
    }
}

/// A reused factor serves the later stages of its level while the bound `κ ≤ ρ_max / ρ_min` of
/// their weights against its stage's stays within `REUSE_CONDITION_BOUND`; the first stage beyond
/// it factorises its own matrix, which the next stages then measure against.
#[test]
fn a_reused_factor_is_renewed_where_the_condition_bound_exceeds_its_limit() {
    use weavemap::dvc::earlier_stage_factor::condition_bound;
    use weavemap::dvc::gauss_newton::REUSE_CONDITION_BOUND;
    let shape = [48, 40, 44];
    let images = images(shape);
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [6.0; 3]).unwrap();
    let sys = System::new(&images, &mesh).unwrap();
    let lengths = vec![40.0, 36.0, 31.0, 26.0, 20.0, 18.0];
    // The rule, from the stages' weights: the factorisations it makes.
    let w = |l: f64| {
        let s = sys.weights(l, l);
        [s.bulk, s.faces, s.b, s.c]
    };
    let (mut kept, mut expected) = (w(lengths[0]), 1);
    for &l in &lengths[1..] {
        if condition_bound(&kept, &w(l)) > REUSE_CONDITION_BOUND {
            expected += 1;
            kept = w(l);
        }
    }
    assert!(expected > 1 && expected < lengths.len(), "the lengths exercise reuse and renewal: {expected}");
    let opts = |solver| RegisterOptions {
        lengths: lengths.clone(),
        tolerance: 1e-3,
        max_iterations: 6,
        pyramid_max_factor: 1,
        solver,
        cg: CgOptions { tolerance: 1e-6, max_iterations: 500 },
        ..Default::default()
    };
    let initial = NodalFields::translation(mesh.n_nodes(), [1.0, -0.5, 0.0]);
    let reused = register(&images, &mesh, &initial, &opts(SolverChoice::ReusedFactor)).unwrap();
    let direct = register(&images, &mesh, &initial, &opts(SolverChoice::Direct)).unwrap();
    eprintln!("factorisations: reused {} (rule: {expected}), direct {}", reused.factorisations, direct.factorisations);
    assert_eq!(reused.factorisations, expected);
    assert_eq!(direct.factorisations, lengths.len());
    let diff = largest_difference(&direct.fields.u, &reused.fields.u);
    eprintln!("largest nodal displacement difference {diff:.2e} voxel");
    assert!(diff < 1e-3, "{diff}");
}
