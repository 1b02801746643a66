//! Unit-cell segmentation against the synthetic generator's cell yarns.

#[path = "common/demo_cell.rs"]
mod demo_cell;
use demo_cell::demo_cell_dir;
#[path = "common/yarn_match.rs"]
mod yarn_match;
use yarn_match::{match_nearest, rms_to_truth};

use nalgebra::Vector3;
use weavemap::cell::{build, CellOptions};
use weavemap::lattice::Lattice;
use weavemap::segment::yarn_model::CellModel;
use weavemap::segment::{segment_cell, SegmentOptions, Segmentation};
use weavemap::synth::{CellYarn, Model, Preset, RenderOptions, SynthConfig};

struct Case {
    truth: Vec<CellYarn>,
    lattice: Lattice,
    seg: Segmentation,
}

/// Segments the cell of the undeformed volume of `preset` built on the true lattice.
fn run(preset: Preset) -> Case {
    run_with(SynthConfig::preset(preset), &CellOptions::default(), &SegmentOptions::default())
}

fn run_with(cfg: SynthConfig, cell_options: &CellOptions, options: &SegmentOptions) -> Case {
    let preset = cfg.shape.iter().map(|n| n.to_string()).collect::<Vec<_>>().join("x");
    let model = Model::new(&cfg).unwrap();
    let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
    let cell = build(vol.data.view(), &model.lattice, cell_options).unwrap();
    let t0 = std::time::Instant::now();
    let seg = segment_cell(&cell.cell.grid, cell.cell.anchor, cell.cell.data.view(), options).unwrap();
    eprintln!("{preset}: segmented in {:.2} s; rejected {:?}", t0.elapsed().as_secs_f64(), seg.rejected);
    Case { truth: model.yarns.yarns.clone(), lattice: model.lattice.clone(), seg }
}

/// Matches every truth yarn to a found yarn of its kind; checks count, period, RMS and semi-axes.
fn check(case: &Case, rms_limit: f64) {
    check_within(case, rms_limit, 0.15);
}

fn check_within(case: &Case, rms_limit: f64, semi_limit: f64) {
    let found = &case.seg.model.yarns;
    assert_eq!(found.len(), case.truth.len(), "found {} yarns, truth has {}", found.len(), case.truth.len());
    let matches =
        match_nearest(&case.truth, found, |tr, y| y.kind == tr.kind, |tr, y| rms_to_truth(&case.lattice, tr, y));
    for (tr, &(j, rms)) in case.truth.iter().zip(&matches) {
        let y = &found[j];
        let neg = tr.period.map(|v| -v);
        let sa: Vec<f64> = (0..2).map(|i| y.semi_axes[i] / tr.semi_axes[i] - 1.0).collect();
        eprintln!(
            "truth {} {} period {:?}: found {} period {:?} rms {rms:.3} fit_rms {:.3} semi {:?} vs {:?} ({:+.1}%, {:+.1}%)",
            tr.id, tr.kind, tr.period, y.id, y.period, y.fit_rms, y.semi_axes, tr.semi_axes, sa[0] * 100.0, sa[1] * 100.0
        );
        assert!(y.period == tr.period || y.period == neg, "period {:?} vs {:?}", y.period, tr.period);
        assert!(rms < rms_limit, "{} {}: centreline rms {rms:.3} > {rms_limit}", tr.kind, tr.id);
        // Semi-axes within `semi_limit` (15 %, the target, unless said otherwise).
        assert!(sa[0].abs() < semi_limit, "width {:?} vs {:?}", y.semi_axes, tr.semi_axes);
        assert!(sa[1].abs() < semi_limit, "thickness {:?} vs {:?}", y.semi_axes, tr.semi_axes);
    }
}

fn exactly_periodic(model: &CellModel) {
    for y in &model.yarns {
        let p = Vector3::from(y.period_vector);
        for t in [0.0, 0.37, 0.9] {
            assert!(((y.point(t + 1.0) - y.point(t)) - p).norm() < 1e-9);
        }
    }
}

#[test]
fn demo_cell_yarns_match_the_truth() {
    let case = run(Preset::Demo);
    exactly_periodic(&case.seg.model);
    check(&case, 0.3);
}

#[test]
fn tiny_cell_yarns_match_the_truth() {
    // The smallest preset: wefts 4 x 1.8 voxels packed in a 16-voxel-thick cell.
    let case = run(Preset::Tiny);
    exactly_periodic(&case.seg.model);
    check(&case, 0.3);
}

#[test]
fn hard_cell_yarns_match_the_truth() {
    // The hard preset (PSF σ 1.2, noise 0.08 on a 0.3 contrast, warps 1.9 thick in near contact
    // with the wefts, binder crossings of more than a voxel per slice, six harmonics) at its own
    // size (320 x 96 x 320 voxels: about 10 s in release, most of it rendering), the unit cell
    // averaged over the 4 whole cells nearest the centre against the noise (a cell-stage option).
    // Segmentation options are the defaults: modes, harmonics and counts estimated, warps first
    // and tracked again with the wefts erased. (On the smaller regions 192 x 64 x 192 and
    // 256 x 80 x 256, whose averaged cells come from other places of the scan, the same options
    // give 4/4 with the right periods but up to 0.72 voxel and 22 %: see BENCHMARKS.md.)
    let case = run_with(
        SynthConfig::preset(Preset::Hard),
        &CellOptions { average: 4, ..CellOptions::default() },
        &SegmentOptions::default(),
    );
    exactly_periodic(&case.seg.model);
    // The bounds: centreline within 0.6 voxel RMS, semi-axes within 15 %.
    check(&case, 0.6);
    // The harmonics were chosen per yarn and reported as estimated.
    let p = case.seg.model.parameters.as_ref().expect("parameters");
    assert_eq!(p.harmonics_source, weavemap::segment::yarn_model::ParameterSource::Estimated);
    let most = case.seg.model.yarns.iter().map(|y| y.harmonics.len()).max().unwrap();
    assert_eq!(p.harmonics, most);
}

#[test]
fn model_json_round_trips_and_cli_writes_the_outputs() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let (model, cell_dir) = demo_cell_dir(dir.path());
    let exe = env!("CARGO_BIN_EXE_weavemap");
    let out = dir.path().join("seg");
    // The default directions given explicitly, in the x,y,z form of the help.
    let st = Command::new(exe)
        .arg("segment")
        .arg(&cell_dir)
        .args(["--warp-direction", "0,0,1", "--weft-direction", "1,0,0", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    for f in [
        "cell_yarns.json",
        "cell_yarns.csv",
        "warp_paths.png",
        "weft_paths.png",
        "weft_heatmap.png",
        "warp_yarns_3d.png",
        "weft_yarns_3d.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // The JSON reads back to the same model, and the CSV holds one period of each yarn.
    let m = CellModel::read_json(&out.join("cell_yarns.json")).unwrap();
    let again = dir.path().join("again.json");
    m.write_json(&again).unwrap();
    assert_eq!(CellModel::read_json(&again).unwrap(), m);
    assert_eq!(m.yarns.len(), model.yarns.yarns.len());
    let csv = weavemap::yarns::read_csv(&out.join("cell_yarns.csv")).unwrap();
    assert_eq!(csv.len(), m.yarns.len());
    for (p, y) in csv.iter().zip(&m.yarns) {
        let span = p.points.last().unwrap() - p.points[0];
        assert!((span - Vector3::from(y.period_vector)).norm() < 1e-9);
    }
    exactly_periodic(&m);
    // A direction with two components is refused before any work.
    let st = Command::new(exe)
        .arg("segment")
        .arg(&cell_dir)
        .args(["--warp-direction", "0,1", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(
        String::from_utf8_lossy(&st.stderr).contains("3 finite numbers"),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    // A folder that is not a cell folder: an error naming the file.
    let st = Command::new(exe).arg("segment").arg(dir.path()).arg("--out").arg(&out).output().unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("cell.json"));
}
