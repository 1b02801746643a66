//! The registration's right-hand-side pass whole and by blocks of hexahedron layers, on one pair.
//!
//! `cargo run --release --example bench_blocks -- [NX NY NZ [H]]` (default 256 128 256, H = 16).
//! Prints the pass time whole, by blocks with the blocks' images kept between passes, and by
//! blocks rebuilt at every pass (read, halo prefilter, pass, drop).

use std::time::Instant;

use ndarray::Array3;
use weavemap::dvc::assemble::{RhsPass, RhsWorkspace, VoxelCells};
use weavemap::dvc::rhs_kernel;
use weavemap::dvc::{DvcImages, InMemorySource, NodalFields, RegionImages};
use weavemap::mesh::StructuredTetMesh;

/// A smooth texture of a few plane waves, and the same texture moved by a smooth field.
fn pair(shape: [usize; 3]) -> (Array3<f32>, Array3<f32>) {
    let tex = |x: f64, y: f64, z: f64| {
        100.0
            + 20.0 * ((0.61 * x + 0.23 * y).sin() + (0.47 * y - 0.38 * z).cos() + (0.33 * z + 0.52 * x).sin())
            + 8.0 * (1.3 * x - 0.9 * z + 0.7 * y).sin()
    };
    let d = |x: f64, y: f64, z: f64| {
        let (a, b, c) = (x / shape[0] as f64, y / shape[1] as f64, z / shape[2] as f64);
        [2.0 * (3.0 * c).sin(), 1.8 * (2.0 * a).cos(), 1.5 * (2.5 * b).sin()]
    };
    let f = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(k, j, i)| tex(i as f64, j as f64, k as f64) as f32);
    let g = Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(k, j, i)| {
        let (x, y, z) = (i as f64, j as f64, k as f64);
        let w = d(x, y, z);
        tex(x - w[0], y - w[1], z - w[2]) as f32
    });
    (f, g)
}

fn time_pass(label: &str, images: &RegionImages, mesh: &StructuredTetMesh, cells: &VoxelCells, p: &[f64], mvox: f64) {
    let kernel = rhs_kernel::select();
    let mut ws = RhsWorkspace::default();
    let mut pass = RhsPass::zeros(p.len(), mesh.n_cells());
    images.rhs_into(images.phase_mask(), mesh, cells, p, &mut ws, kernel, &mut pass).expect("pass");
    let reps = 5;
    let t = Instant::now();
    for _ in 0..reps {
        images.rhs_into(images.phase_mask(), mesh, cells, p, &mut ws, kernel, &mut pass).expect("pass");
    }
    let s = t.elapsed().as_secs_f64() / reps as f64;
    println!("{label}: {s:.4} s per pass ({:.4} s/Mvox), residual RMS {:.6}", s / mvox, pass.rms());
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: Vec<usize> = args.iter().take(3).map(|a| a.parse().expect("NX NY NZ")).collect();
    let shape = if n.len() == 3 { [n[0], n[1], n[2]] } else { [256, 128, 256] };
    let h = args.get(3).map_or(16.0, |a| a.parse().expect("element size"));
    let mvox = shape.iter().product::<usize>() as f64 / 1e6;
    let (f, g) = pair(shape);
    let mesh = StructuredTetMesh::over_volume(shape, [h; 3]).expect("mesh");
    let cells = VoxelCells::new(&mesh, shape);
    let p = NodalFields::translation(mesh.n_nodes(), [0.5, -0.3, 0.2]).to_unknowns();
    println!("{}x{}x{} ({mvox:.2} Mvox), h = {h}, {} hexahedron layers", shape[0], shape[1], shape[2], mesh.cells[2]);
    {
        let whole = DvcImages::new(f.view(), g.view(), None).expect("images");
        time_pass("whole", &RegionImages::whole(&whole), &mesh, &cells, &p, mvox);
    }
    for layers in [1, 2, 4] {
        for (keep, what) in [(1usize << 34, "kept"), (0, "rebuilt every pass")] {
            let source = InMemorySource::new(f.clone(), g.clone(), None).expect("source");
            let images = RegionImages::blocked(Box::new(source), layers, keep);
            time_pass(&format!("blocks of {layers} layers, {what}"), &images, &mesh, &cells, &p, mvox);
        }
    }
}
