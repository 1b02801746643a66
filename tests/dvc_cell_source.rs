//! A registration with no voxel-sized reference: f and ∇f of each block from the cell's spline,
//! g read from its file by plane ranges, against the same f and ∇f held whole.

use weavemap::cell::{build, CellOptions};
use weavemap::dvc::block_source::RealFile;
use weavemap::dvc::cell_source::CellSource;
use weavemap::dvc::periodic_reference::PeriodicReference;
use weavemap::dvc::{register, register_source, rigid_translation, NodalFields, RegisterOptions};
use weavemap::mesh::StructuredTetMesh;
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig};
use weavemap::volume::io::write_volume;
use weavemap::volume::Volume;

/// The `tiny` preset's real volume, in memory and as a TIFF file, and its cell.
struct Case {
    real: ndarray::Array3<f32>,
    res: weavemap::cell::CellResult,
    shape: [usize; 3],
    dir: tempfile::TempDir,
    path: std::path::PathBuf,
}

fn tiny_case() -> Case {
    let model = Model::new(&SynthConfig::preset(Preset::Tiny)).unwrap();
    let real = model.render(&RenderOptions::real()).unwrap().image.data;
    let res = build(real.view(), &model.lattice, &CellOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("real.tif");
    write_volume(&path, &Volume::new(real.clone())).unwrap();
    Case { real, res, shape: model.config.shape, dir, path }
}

#[test]
fn blocks_from_the_cell_and_the_file_register_as_the_whole_reference_does() {
    let Case { real, res, shape, dir, path } = tiny_case();
    let _ = &dir;

    let reference = PeriodicReference::new(&res.periodic, shape);
    let whole = reference.images(real.clone(), None).unwrap();
    let t = rigid_translation(res.ideal.view(), real.view(), None).unwrap();
    let mesh = StructuredTetMesh::over_volume(shape, [12.0; 3]).unwrap();
    let start = NodalFields::translation(mesh.n_nodes(), t);
    let base = RegisterOptions { lengths: vec![96.0, 48.0], max_iterations: 30, ..Default::default() };
    let a = register(&whole, &mesh, &start, &base).unwrap();
    let moved = a.fields.u.iter().flat_map(|p| p.iter().map(|v| v.abs())).fold(0.0, f64::max);
    assert!(a.log.len() > 2 && moved > 0.3, "the registration did not move ({moved} voxel)");
    for (layers, keep) in [(1usize, 0usize), (2, 0), (2, 1 << 30)] {
        let opts = RegisterOptions { block_layers: layers, block_keep_bytes: keep, ..base.clone() };
        let real_file = RealFile::open(&path, &Default::default()).unwrap();
        let source = CellSource::new(reference.clone(), real_file);
        let b = register_source(Box::new(source), &mesh, &start, &opts, &mut |_| {}).unwrap();
        let d = a
            .fields
            .u
            .iter()
            .zip(&b.fields.u)
            .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
            .fold(0.0, f64::max);
        eprintln!("{layers} layers per block, keep {keep} B: nodal u within {d:.2e} voxel of the whole reference's");
        assert!(d <= 1e-4, "{layers} layers: nodal u differs by {d:e} voxel");
        assert_eq!(a.log.len(), b.log.len());
        assert!((a.residual_rms - b.residual_rms).abs() <= 1e-6 * a.residual_rms.max(1e-12));
    }
}

#[test]
fn output_volumes_by_slabs_from_the_cell_equal_the_whole_ones() {
    use weavemap::dvc::outputs::{field_volume, field_volume_region, write_outputs_region, FieldVolume};
    use weavemap::dvc::RegionImages;
    let Case { real, res, shape, dir, path } = tiny_case();
    let reference = PeriodicReference::new(&res.periodic, shape);
    let whole = reference.images(real.clone(), None).unwrap();
    let mesh = StructuredTetMesh::over_volume(shape, [12.0; 3]).unwrap();
    let t = rigid_translation(res.ideal.view(), real.view(), None).unwrap();
    let start = NodalFields::translation(mesh.n_nodes(), t);
    let opts = RegisterOptions { lengths: vec![48.0], max_iterations: 5, ..Default::default() };
    let reg = register(&whole, &mesh, &start, &opts).unwrap();
    let source = CellSource::new(reference.clone(), RealFile::open(&path, &Default::default()).unwrap());
    let blocked = RegionImages::blocked(Box::new(source), 2, 0);
    for which in [FieldVolume::Residual, FieldVolume::InitialDifference, FieldVolume::Corrected] {
        let a = field_volume(&whole, &mesh, &reg.fields, which);
        let b = field_volume_region(&blocked, &mesh, &reg.fields, which).unwrap();
        assert_eq!(a.dim(), b.dim());
        let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let worst = a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(worst <= 1e-5 * scale.max(1.0), "{which:?}: slabs differ by {worst} (values up to {scale})");
    }
    // The streamed files are the slabs' volumes.
    let out = dir.path().join("out");
    write_outputs_region(&out, &blocked, &reg, &Default::default(), &FieldVolume::ALL).unwrap();
    let written = weavemap::volume::io::read_volume(&out.join("residual.tif"), &Default::default()).unwrap().into_f32();
    let expected = field_volume_region(&blocked, &mesh, &reg.fields, FieldVolume::Residual).unwrap();
    assert_eq!(written.data, expected);
}
