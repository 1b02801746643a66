//! Registration tests against known displacements and grey-level fields.

#![allow(clippy::needless_range_loop)]

mod common;

use common::texture::{invert_warp, make_pair, Texture};
use weavemap::dvc::equilibrium_gap::{bulk_operator, surface_operator};
use weavemap::dvc::gauss_newton::POISSON_RATIO;
use weavemap::dvc::{register, DvcImages, NodalFields, RegisterOptions};
use weavemap::mesh::StructuredTetMesh;

/// RMS and max nodal error of `u` against `truth` over the nodes `keep` accepts.
fn nodal_error(
    mesh: &StructuredTetMesh,
    u: &[[f64; 3]],
    truth: &dyn Fn([f64; 3]) -> [f64; 3],
    keep: &dyn Fn(usize) -> bool,
) -> (f64, f64) {
    let (mut s, mut m, mut n) = (0.0, 0.0f64, 0);
    for a in 0..mesh.n_nodes() {
        if !keep(a) {
            continue;
        }
        let t = truth(mesh.node_position(a));
        let e2: f64 = (0..3).map(|d| (u[a][d] - t[d]).powi(2)).sum();
        s += e2;
        m = m.max(e2.sqrt());
        n += 1;
    }
    ((s / n as f64).sqrt(), m)
}

fn patch(w: &(dyn Fn([f64; 3]) -> [f64; 3] + Sync)) -> (f64, f64) {
    let shape = [48, 40, 44];
    let tex = Texture::new(7, 60, 5.0, 16.0, 100.0, 20.0);
    let pair = make_pair(shape, &tex, w, &|_| 0.0, &|_| 0.0, 0.0, 1);
    let images = DvcImages::new(pair.f.view(), pair.g.view(), None).unwrap();
    // Keep 5 voxels from the borders so that every sampling point x + u lies inside g.
    let mesh = StructuredTetMesh::over_box([5.0; 3], shape.map(|n| (n - 6) as f64), [10.0; 3]).unwrap();
    let opts = RegisterOptions { lengths: vec![40.0], tolerance: 1e-4, ..Default::default() };
    let reg = register(&images, &mesh, &NodalFields::translation(mesh.n_nodes(), [0.0; 3]), &opts).unwrap();
    assert!(reg.stopped.is_none(), "{:?}", reg.stopped);
    let e = nodal_error(&mesh, &reg.fields.u, &|x| invert_warp(w, x), &|_| true);
    eprintln!("patch: rms {:.5}, max {:.5}, {} iterations", e.0, e.1, reg.log.len());
    e
}

#[test]
fn patch_test_translation_is_recovered_within_a_hundredth_of_a_voxel() {
    let (rms, max) = patch(&|_| [1.3, -0.7, 0.4]);
    assert!(max < 0.01, "translation: rms {rms:.4}, max {max:.4}");
}

#[test]
fn patch_test_affine_field_is_recovered_within_a_hundredth_of_a_voxel() {
    let c = [24.0, 20.0, 22.0];
    let a = [[0.02, -0.01, 0.015], [0.01, -0.015, 0.0], [-0.01, 0.02, 0.01]];
    let w = move |y: [f64; 3]| {
        let d = [y[0] - c[0], y[1] - c[1], y[2] - c[2]];
        [0, 1, 2].map(|i| 0.6 + (a[i][0] * d[0] + a[i][1] * d[1] + a[i][2] * d[2]))
    };
    let (rms, max) = patch(&w);
    assert!(max < 0.01, "affine: rms {rms:.4}, max {max:.4}");
}

#[test]
fn equilibrium_gap_vanishes_on_rigid_and_affine_fields_and_not_on_a_bend() {
    let mesh = StructuredTetMesh::over_box([0.0; 3], [60.0, 40.0, 50.0], [10.0, 8.0, 12.5]).unwrap();
    let bulk = bulk_operator(&mesh, POISSON_RATIO);
    let surf = surface_operator(&mesh);
    let field =
        |f: &dyn Fn([f64; 3]) -> [f64; 3]| (0..mesh.n_nodes()).map(|n| f(mesh.node_position(n))).collect::<Vec<_>>();
    let max_force = |u: &[[f64; 3]], op: &weavemap::dvc::equilibrium_gap::NodalOperator| {
        op.apply(u).iter().map(|(_, f)| f.iter().map(|v| v.abs()).fold(0.0, f64::max)).fold(0.0, f64::max)
    };
    // Rigid: translation plus a small rotation (linearised); affine: a general gradient.
    let rigid = field(&|x| {
        [1.0 + 0.01 * x[1] - 0.02 * x[2], -2.0 - 0.01 * x[0] + 0.03 * x[2], 0.5 + 0.02 * x[0] - 0.03 * x[1]]
    });
    let affine =
        field(&|x| [0.01 * x[0] + 0.02 * x[1], 0.03 * x[2] - 0.01 * x[0], 0.02 * x[0] + 0.01 * x[1] - 0.02 * x[2]]);
    let bend = field(&|x| [0.0, 1e-3 * (x[0] - 30.0).powi(2), 0.0]);
    assert_eq!(bulk.rows.len(), 5 * 4 * 3, "one row per interior node");
    for (name, u) in [("rigid", &rigid), ("affine", &affine)] {
        assert!(max_force(u, &bulk) < 1e-12, "{name}: bulk {}", max_force(u, &bulk));
        assert!(max_force(u, &surf) < 1e-12, "{name}: surface {}", max_force(u, &surf));
    }
    assert!(max_force(&bend, &bulk) > 1e-4, "a bend is out of equilibrium: {}", max_force(&bend, &bulk));
    assert!(max_force(&bend, &surf) > 1e-6, "a bend has surface curvature: {}", max_force(&bend, &surf));
}
