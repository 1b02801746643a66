//! The structured tetrahedral mesh: conformity, orientation, location, quality and VTU output.

use std::collections::HashMap;
use std::process::Command;

use weavemap::mesh::vtu::{write_vtu, DataArray};
use weavemap::mesh::{tet4, StructuredTetMesh};

fn mesh() -> StructuredTetMesh {
    StructuredTetMesh::over_box([1.0, -2.0, 0.5], [41.0, 22.0, 30.5], [10.0, 6.0, 7.5]).unwrap()
}

#[test]
fn element_sizes_fit_the_box_and_nodes_are_numbered_x_fastest() {
    let m = mesh();
    assert_eq!(m.cells, [4, 4, 4]);
    assert_eq!(m.spacing, [10.0, 6.0, 7.5]);
    let m2 = StructuredTetMesh::over_volume([101, 50, 9], [16.0, 16.0, 16.0]).unwrap();
    assert_eq!(m2.cells, [6, 3, 1]);
    assert!((m2.spacing[0] - 100.0 / 6.0).abs() < 1e-12);
    assert_eq!(m.node_position(1), [11.0, -2.0, 0.5]);
    assert_eq!(m.node_position(5), [1.0, 4.0, 0.5]);
    assert_eq!(m.node_position(25), [1.0, -2.0, 8.0]);
    assert!(StructuredTetMesh::over_box([0.0; 3], [0.0, 1.0, 1.0], [1.0; 3]).is_err());
    assert!(StructuredTetMesh::over_box([0.0; 3], [1.0; 3], [0.0, 1.0, 1.0]).is_err());
}

#[test]
fn every_tetrahedron_is_positive_and_they_tile_the_box() {
    let m = mesh();
    let q = m.quality();
    assert!(q.min_volume > 0.0, "negative tetrahedron: {}", q.min_volume);
    let box_volume = 40.0 * 24.0 * 30.0;
    assert!((q.total_volume - box_volume).abs() < 1e-9 * box_volume);
    // Every hexahedron is split into six tetrahedra of equal volume.
    assert!((q.max_volume - q.min_volume).abs() < 1e-9);
    assert!(q.min_radius_ratio > 0.3 && q.min_radius_ratio < 1.0, "radius ratio {}", q.min_radius_ratio);
    assert!(q.max_edge_ratio >= 1.0);
}

#[test]
fn the_mesh_is_conforming_every_interior_face_is_shared_by_exactly_two_tetrahedra() {
    let m = mesh();
    let mut faces: HashMap<[usize; 3], usize> = HashMap::new();
    for e in 0..m.n_elements() {
        let n = m.element_nodes(e);
        for skip in 0..4 {
            let mut f: Vec<usize> = (0..4).filter(|&i| i != skip).map(|i| n[i]).collect();
            f.sort();
            *faces.entry([f[0], f[1], f[2]]).or_default() += 1;
        }
    }
    let mut boundary = 0;
    for (f, count) in &faces {
        let on_boundary = (0..3)
            .any(|a| f.iter().all(|&n| m.node_ijk(n)[a] == 0) || f.iter().all(|&n| m.node_ijk(n)[a] == m.cells[a]));
        if on_boundary {
            assert_eq!(*count, 1, "boundary face {f:?}");
            boundary += 1;
        } else {
            assert_eq!(*count, 2, "interior face {f:?} shared by {count}");
        }
    }
    // Two triangles per boundary square.
    let c = m.cells;
    assert_eq!(boundary, 4 * (c[0] * c[1] + c[1] * c[2] + c[0] * c[2]));
}

#[test]
fn location_agrees_with_barycentric_coordinates_and_reproduces_linear_fields() {
    let m = mesh();
    let lin = |p: [f64; 3]| 3.0 + 0.5 * p[0] - 0.25 * p[1] + 0.125 * p[2];
    let values: Vec<f64> = (0..m.n_nodes()).map(|n| lin(m.node_position(n))).collect();
    let mut state = 12345u64;
    let mut rnd = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for _ in 0..2000 {
        let p = [1.0 + 40.0 * rnd(), -2.0 + 24.0 * rnd(), 0.5 + 30.0 * rnd()];
        let loc = m.locate(p).expect("inside");
        let x = m.element_vertices(loc.element);
        let l = tet4::barycentric(&x, p).unwrap();
        for a in 0..4 {
            assert!((l[a] - loc.lambda[a]).abs() < 1e-9, "λ {l:?} vs {:?}", loc.lambda);
            assert!(loc.lambda[a] >= -1e-12, "point outside its element: {:?}", loc.lambda);
        }
        assert!((m.interpolate(&values, p).unwrap() - lin(p)).abs() < 1e-9);
    }
    assert!(m.locate([0.5, 0.0, 1.0]).is_none());
    assert!(m.locate([41.0, 22.0, 30.5]).is_some(), "the far corner belongs to the mesh");
}

#[test]
fn shape_gradients_sum_to_zero_and_differentiate_linear_fields() {
    let x = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 3.0, 0.0], [2.0, 3.0, 4.0]];
    assert!((tet4::signed_volume(&x) - 4.0).abs() < 1e-12);
    let g = tet4::shape_gradients(&x).unwrap();
    let f = |p: [f64; 3]| 1.0 + 2.0 * p[0] - p[1] + 0.5 * p[2];
    for d in 0..3 {
        let s: f64 = (0..4).map(|a| g[a][d]).sum();
        assert!(s.abs() < 1e-12);
        let grad: f64 = (0..4).map(|a| g[a][d] * f(x[a])).sum();
        assert!((grad - [2.0, -1.0, 0.5][d]).abs() < 1e-12);
    }
}

#[test]
fn vtu_is_read_back_by_vtk_with_its_point_and_cell_data() {
    let m = mesh();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mesh.vtu");
    let u: Vec<f64> = (0..m.n_nodes())
        .flat_map(|n| {
            let p = m.node_position(n);
            [0.1 * p[0], -0.2, p[2] * 0.01]
        })
        .collect();
    let b: Vec<f64> = (0..m.n_nodes()).map(|n| n as f64).collect();
    let c = vec![0.25; m.n_nodes()];
    let r: Vec<f64> = (0..m.n_elements()).map(|e| e as f64 * 0.5).collect();
    write_vtu(
        &path,
        &m,
        &[
            DataArray { name: "u", components: 3, values: &u },
            DataArray { name: "b", components: 1, values: &b },
            DataArray { name: "c", components: 1, values: &c },
        ],
        &[DataArray { name: "residual", components: 1, values: &r }],
    )
    .unwrap();
    let out = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/check_vtu.py"))
        .arg(&path)
        .args([m.n_nodes().to_string(), m.n_elements().to_string()])
        .args(["u:3", "b:1", "c:1", "--cell", "residual:1"])
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "VTK check failed: {text} {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert!((v["volume"].as_f64().unwrap() - 40.0 * 24.0 * 30.0).abs() < 1e-6);
    assert!(v["min_volume"].as_f64().unwrap() > 0.0, "VTK sees a negative tetrahedron");
    assert_eq!(v["arrays"]["u"]["first"], serde_json::json!([0.1, -0.2, 0.005]));
    assert_eq!(v["arrays"]["residual"]["range"], serde_json::json!([0.0, 0.5 * (m.n_elements() - 1) as f64]));
    // A wrong array length is refused before anything is written.
    let bad = dir.path().join("bad.vtu");
    assert!(write_vtu(&bad, &m, &[DataArray { name: "b", components: 1, values: &b[1..] }], &[]).is_err());
    assert!(!bad.exists());
}
