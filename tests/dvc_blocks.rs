//! The registration's passes by blocks of hexahedron layers agree with the whole-volume passes:
//! the halo prefilter, `M`, the right-hand side, the voxel counts, the stage voxel set, and whole
//! registrations, in memory and with `g` read from its file by plane ranges.

mod common;

use common::texture::{make_pair, Pair, Texture};
use weavemap::dvc::assemble::{assemble_rhs, RhsWorkspace, VoxelCells};
use weavemap::dvc::block::BlockPlan;
use weavemap::dvc::cubic_sampler::CubicCoefficients;
use weavemap::dvc::halo_prefilter::{halo_planes, read_range, slab_coefficients, HALO_TOLERANCE};
use weavemap::dvc::sparse_pattern::SparsePattern;
use weavemap::dvc::stage_voxels::stage_voxels;
use weavemap::dvc::voxel_set::VoxelBits;
use weavemap::dvc::{
    register, register_source, DvcImages, FileRealSource, InMemorySource, NodalFields, RegionImages, RegisterOptions,
};
use weavemap::mesh::StructuredTetMesh;

const SHAPE: [usize; 3] = [40, 32, 56];
const ELEMENT: [f64; 3] = [8.0, 8.0, 8.0];

/// A textured pair with a smooth displacement (up to ~2 voxels along z, so that blocks' g boxes
/// differ from their reference planes) and a grey-level offset.
fn pair() -> Pair {
    let tex = Texture::new(5, 50, 5.0, 14.0, 100.0, 25.0);
    let w = |x: [f64; 3]| {
        [
            0.8 + 0.6 * (x[2] / 18.0).sin(),
            -0.5 + 0.4 * (x[0] / 15.0).cos(),
            1.2 + 0.9 * (x[1] / 13.0).sin() * (x[2] / 20.0).cos(),
        ]
    };
    make_pair(SHAPE, &tex, &w, &|x| 2.0 + 0.05 * x[0], &|_| 0.0, 0.5, 3)
}

fn source(p: &Pair, mask: Option<ndarray::Array3<u8>>) -> Box<InMemorySource> {
    Box::new(InMemorySource::new(p.f.clone(), p.g.clone(), mask).unwrap())
}

fn field(mesh: &StructuredTetMesh) -> Vec<f64> {
    (0..mesh.n_nodes())
        .flat_map(|n| {
            let x = mesh.node_position(n);
            [0.7 + 0.01 * x[2], -0.4 + 0.008 * x[0], 1.3 - 0.03 * x[1], 0.5, 0.001 * x[0]]
        })
        .collect()
}

fn grey_range(v: &ndarray::Array3<f32>) -> f64 {
    let (lo, hi) = v.iter().fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    (hi - lo) as f64
}

#[test]
fn halo_prefiltered_slabs_match_the_whole_volume_coefficients() {
    let p = pair();
    let nz = SHAPE[2];
    let whole = CubicCoefficients::from_volume(p.g.view());
    let range = grey_range(&p.g);
    let worst = |halo: usize, z0: usize, z1: usize| {
        let (e0, e1) = read_range(z0, z1, nz, halo);
        let slab = p.g.slice(ndarray::s![e0..e1, .., ..]).to_owned();
        let ours = slab_coefficients(slab, e0, SHAPE, z0, z1).unwrap();
        assert_eq!(ours.z_box(), (z0, z1));
        let mut d = 0.0f64;
        // The box's planes and its padding planes inside the volume.
        for k in z0.saturating_sub(2)..(z1 + 2).min(nz) {
            for j in 0..SHAPE[1] {
                for i in 0..SHAPE[0] {
                    d = d.max((ours.coefficient(i, j, k) - whole.coefficient(i, j, k)).abs() as f64);
                }
            }
        }
        // And the interpolated values between the planes.
        for s in 0..400 {
            let q = [
                (s * 7 % 390) as f32 / 10.0,
                (s * 13 % 310) as f32 / 10.0,
                z0 as f32 + ((s * 29) % (10 * (z1 - z0 - 1)).max(1)) as f32 / 10.0,
            ];
            d = d.max((ours.value(q) - whole.value(q)).abs() as f64);
        }
        d / range
    };
    let h = halo_planes(HALO_TOLERANCE);
    for (z0, z1) in [(0, 9), (3, 17), (20, 31), (40, 56), (27, 28), (0, 56)] {
        let e = worst(h, z0, z1);
        assert!(e <= HALO_TOLERANCE, "planes {z0}..{z1}: {e:e} of the grey range");
    }
    // The test can fail: a two-plane halo is far from the whole volume's coefficients.
    assert!(worst(2, 20, 31) > 10.0 * HALO_TOLERANCE);
}

#[test]
fn block_voxel_boxes_partition_the_mesh_voxels() {
    let mesh = StructuredTetMesh::over_volume(SHAPE, ELEMENT).unwrap();
    let cells = VoxelCells::new(&mesh, SHAPE);
    for layers in [1, 2, 3, 5, 100] {
        let plan = BlockPlan::new(&mesh, &cells, layers);
        // Hexahedra: every one in exactly one block; planes: disjoint, ascending, covering.
        let mut seen = vec![0u8; mesh.n_cells()];
        let mut next_plane = 0;
        for b in &plan.blocks {
            for h in b.hexahedra(&mesh) {
                seen[h] += 1;
            }
            assert_eq!(b.planes.0, next_plane, "{layers} layers: {:?}", plan.blocks);
            next_plane = b.planes.1;
            for cz in b.layers.0..b.layers.1 {
                let (k0, k1) = cells.of([0, 0, cz])[2];
                assert!(k0 >= b.planes.0 && k1 <= b.planes.1);
            }
        }
        assert_eq!(next_plane, SHAPE[2]);
        assert!(seen.iter().all(|&n| n == 1));
    }
}

#[test]
fn blockwise_passes_equal_the_whole_ones() {
    let p = pair();
    let mask = ndarray::Array3::from_shape_fn((SHAPE[2], SHAPE[1], SHAPE[0]), |(k, j, i)| {
        ((i + 3 * j + 7 * k) % 5 != 0) as u8
    });
    for with_mask in [false, true] {
        let m = with_mask.then(|| mask.clone());
        let whole = DvcImages::new(p.f.view(), p.g.view(), m.clone()).unwrap();
        let mesh = StructuredTetMesh::over_volume(SHAPE, ELEMENT).unwrap();
        let cells = VoxelCells::new(&mesh, SHAPE);
        let pattern = SparsePattern::new(&mesh).unwrap();
        let u = field(&mesh);
        let region = RegionImages::whole(&whole);
        let m_whole = region.matrix(region.phase_mask(), &mesh, &cells, &pattern).unwrap();
        let r_whole = assemble_rhs(&whole, &mesh, &cells, &u, &mut RhsWorkspace::default());
        let (mut set_whole, mut terms_whole) = (VoxelBits::default(), Vec::new());
        let s_whole =
            region.stage_voxels(&mesh, &cells, &u, &mut set_whole, Some((&pattern, &mut terms_whole))).unwrap();
        assert_eq!(s_whole, stage_voxels(&whole, &mesh, &cells, &u, &mut VoxelBits::default()));
        assert!(s_whole.left_out > 0, "the field pushes some sampling points out of g");
        let scale = r_whole.rhs.iter().map(|v| v.abs()).fold(0.0, f64::max);
        for layers in [1, 2, 3, 0] {
            for keep in [0, 1 << 30] {
                let blocked = RegionImages::blocked(source(&p, m.clone()), layers, keep);
                // M only sees f and ∇f, the same in every block: bit for bit.
                let m_blocks = blocked.matrix(None, &mesh, &cells, &pattern).unwrap();
                assert_eq!(m_whole, m_blocks, "{layers} layers");
                for _ in 0..2 {
                    let r = blocked.rhs(&mesh, &cells, &u).unwrap();
                    // Voxels neither lost nor counted twice, per element as well.
                    assert_eq!(r.count, r_whole.count, "{layers} layers");
                    assert_eq!(r.element_count, r_whole.element_count);
                    assert!((r.r2 - r_whole.r2).abs() <= 1e-6 * r_whole.r2, "{} vs {}", r.r2, r_whole.r2);
                    for (a, b) in r.rhs.iter().zip(&r_whole.rhs) {
                        assert!((a - b).abs() <= 1e-6 * scale, "{a} vs {b}");
                    }
                    assert_eq!(r.outside, r_whole.outside);
                }
                let (mut set, mut terms) = (VoxelBits::default(), Vec::new());
                let s = blocked.stage_voxels(&mesh, &cells, &u, &mut set, Some((&pattern, &mut terms))).unwrap();
                assert_eq!(s, s_whole);
                assert!(set == set_whole);
                // The terms of the voxels left out, summed in the same order: bit for bit.
                assert!(terms == terms_whole, "{layers} layers");
                // The fused passes (one visit of each block for two sums) give each pass's sums
                // bit for bit: the set-up's M with the start field's residual, and a stage's voxel
                // set with its first right-hand side (over the set: the same voxels as the mask
                // less those left out).
                let (m_fused, r_fused) = blocked.matrix_and_rhs(&mesh, &cells, &pattern, &u).unwrap();
                assert_eq!(m_fused, m_blocks, "{layers} layers");
                assert_eq!(r_fused, blocked.rhs(&mesh, &cells, &u).unwrap(), "{layers} layers");
                let (mut set2, mut terms2) = (VoxelBits::default(), Vec::new());
                let kernel = weavemap::dvc::rhs_kernel::select();
                let mut fused = weavemap::dvc::assemble::RhsPass::zeros(u.len(), mesh.n_cells());
                let mut ws = RhsWorkspace::default();
                let s2 = blocked
                    .stage_voxels_and_rhs(
                        &mesh,
                        &cells,
                        &u,
                        &mut set2,
                        Some((&pattern, &mut terms2)),
                        &mut ws,
                        kernel,
                        &mut fused,
                    )
                    .unwrap();
                assert_eq!(s2, s_whole);
                assert!(set2 == set_whole && terms2 == terms_whole);
                let mut apart = weavemap::dvc::assemble::RhsPass::zeros(u.len(), mesh.n_cells());
                blocked
                    .rhs_into(Some(set.view()), &mesh, &cells, &u, &mut RhsWorkspace::default(), kernel, &mut apart)
                    .unwrap();
                assert_eq!(fused, apart, "{layers} layers");
                // Over the set, the voxels the mask counts less those whose point is outside g.
                let r = blocked.rhs(&mesh, &cells, &u).unwrap();
                assert_eq!(fused.count, r.count, "{layers} layers");
                assert_eq!(fused.element_count, r.element_count);
                assert!((fused.r2 - r.r2).abs() <= 1e-9 * r.r2, "{} vs {}", fused.r2, r.r2);
            }
        }
    }
}

#[test]
fn thread_count_does_not_change_the_blockwise_pass() {
    let p = pair();
    let mesh = StructuredTetMesh::over_volume(SHAPE, ELEMENT).unwrap();
    let cells = VoxelCells::new(&mesh, SHAPE);
    let u = field(&mesh);
    let blocked = RegionImages::blocked(source(&p, None), 2, 0);
    let many = blocked.rhs(&mesh, &cells, &u).unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let one = pool.install(|| blocked.rhs(&mesh, &cells, &u).unwrap());
    let pool3 = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
    let three = pool3.install(|| blocked.rhs(&mesh, &cells, &u).unwrap());
    assert_eq!(many, one);
    assert_eq!(many, three);
}

fn opts(layers: usize) -> RegisterOptions {
    RegisterOptions { lengths: vec![64.0, 32.0], block_layers: layers, max_iterations: 30, ..Default::default() }
}

fn max_u_difference(a: &NodalFields, b: &NodalFields) -> f64 {
    a.u.iter().zip(&b.u).flat_map(|(x, y)| (0..3).map(move |k| (x[k] - y[k]).abs())).fold(0.0, f64::max)
}

#[test]
fn blockwise_registrations_agree_with_the_whole_one() {
    let p = pair();
    let mesh = StructuredTetMesh::over_volume(SHAPE, ELEMENT).unwrap();
    let initial = NodalFields::translation(mesh.n_nodes(), [0.8, -0.5, 1.2]);
    let whole_images = DvcImages::new(p.f.view(), p.g.view(), None).unwrap();
    for pyramid in [1, 2] {
        let o = RegisterOptions { pyramid_max_factor: pyramid, ..opts(0) };
        let whole = register(&whole_images, &mesh, &initial, &o).unwrap();
        assert!(whole.residual_rms < 0.5 * whole.initial_residual_rms);
        for layers in [1, 3, 0] {
            let o = RegisterOptions { block_layers: layers, ..o.clone() };
            let r = register_source(source(&p, None), &mesh, &initial, &o, &mut |_| {}).unwrap();
            let d = max_u_difference(&whole.fields, &r.fields);
            assert!(d <= 1e-4, "pyramid {pyramid}, {layers} layers: nodal u differs by {d:e} voxel");
            assert_eq!(r.log.len(), whole.log.len());
        }
    }
}

#[test]
fn the_real_volume_read_by_plane_ranges_from_its_file_registers_the_same() {
    let p = pair();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.tif");
    let vol = weavemap::volume::Volume { data: p.g.clone(), meta: Default::default() };
    weavemap::volume::io::write_volume(&path, &vol).unwrap();
    let mesh = StructuredTetMesh::over_volume(SHAPE, ELEMENT).unwrap();
    let initial = NodalFields::translation(mesh.n_nodes(), [0.8, -0.5, 1.2]);
    let o = RegisterOptions { pyramid_max_factor: 2, ..opts(2) };
    let memory = register_source(source(&p, None), &mesh, &initial, &o, &mut |_| {}).unwrap();
    let reference = weavemap::dvc::block_source::WholeReference::new(p.f.clone(), None).unwrap();
    let file = FileRealSource::new(reference, &path, &Default::default()).unwrap();
    let from_file = register_source(Box::new(file), &mesh, &initial, &o, &mut |_| {}).unwrap();
    // The same grey levels through the same blocks: the same registration, bit for bit.
    assert_eq!(memory.fields, from_file.fields);
    assert_eq!(memory.residual_rms, from_file.residual_rms);
}
