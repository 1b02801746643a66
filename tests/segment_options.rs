//! Segmentation inputs and reports against the synthetic generator's truth: annotated yarns (cell
//! and region frames, wrapped pieces), automatic directions by the structure tensor, the
//! parameter report, the 3D figures and the model JSON round trip.

#[path = "common/demo_cell.rs"]
mod demo_cell;
use demo_cell::demo_cell_dir;
#[path = "common/yarn_match.rs"]
mod yarn_match;
use yarn_match::{match_nearest, rms_to_truth};

use std::path::Path;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use weavemap::cell::{build, CellGrid, CellIndex, CellOptions, CellResult};
use weavemap::lattice::Lattice;
use weavemap::segment::annotations::{read_annotations, AnnotationFrame};
use weavemap::segment::structure_tensor::dominant_directions;
use weavemap::segment::yarn_model::{CellModel, ParameterSource, YarnModel, YarnSource};
use weavemap::segment::{segment_cell, SegmentOptions, Segmentation};
use weavemap::synth::{CellYarn, Model, Preset, RenderOptions, SynthConfig};
use weavemap::yarns::{write_csv, Polyline, YarnKind};

struct Setup {
    model: Model,
    cell: CellResult,
}

fn setup(cfg: &SynthConfig) -> Setup {
    let model = Model::new(cfg).unwrap();
    let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
    let cell = build(vol.data.view(), &model.lattice, &CellOptions::default()).unwrap();
    Setup { model, cell }
}

fn segment(s: &Setup, options: &SegmentOptions) -> Segmentation {
    let c = &s.cell.cell;
    segment_cell(&c.grid, c.anchor, c.data.view(), options).unwrap()
}

/// Every truth yarn matched to one found yarn of its kind: right period (up to sign), centreline
/// within `rms_limit` voxels RMS, no extra yarn. Returns the matched model yarn of each truth yarn.
fn check_against_truth<'a>(s: &Setup, model: &'a CellModel, rms_limit: f64) -> Vec<&'a YarnModel> {
    let truth = &s.model.yarns.yarns;
    for y in &model.yarns {
        eprintln!(
            "found {} {} {:?} {:?} fit_rms {:.3} points {}",
            y.id, y.kind, y.source, y.period, y.fit_rms, y.points
        );
    }
    assert_eq!(model.yarns.len(), truth.len(), "found {} yarns, truth has {}", model.yarns.len(), truth.len());
    let matches =
        match_nearest(truth, &model.yarns, |tr, y| y.kind == tr.kind, |tr, y| rms_to_truth(&s.model.lattice, tr, y));
    let mut out = Vec::new();
    for (tr, &(j, rms)) in truth.iter().zip(&matches) {
        let y = &model.yarns[j];
        eprintln!(
            "truth {} {} {:?}: yarn {} {:?} {:?} rms {rms:.3} fit_rms {:.3}",
            tr.id, tr.kind, tr.period, y.id, y.source, y.period, y.fit_rms
        );
        assert!(y.period == tr.period || y.period == tr.period.map(|v| -v), "period {:?} vs {:?}", y.period, tr.period);
        assert!(rms < rms_limit, "{} {}: centreline rms {rms:.3} > {rms_limit}", tr.kind, tr.id);
        for t in [0.0, 0.41, 0.77] {
            assert!(((y.point(t + 1.0) - y.point(t)) - Vector3::from(y.period_vector)).norm() < 1e-9);
        }
        out.push(y);
    }
    out
}

/// A small deterministic generator of jitter in [−1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// Sparse annotation points of a truth yarn over one period: about every `spacing` voxels along
/// it, from an arbitrary start, each coordinate moved by up to ±`jitter` voxels.
fn annotate(lattice: &Lattice, y: &CellYarn, spacing: f64, jitter: f64, rng: &mut Lcg) -> Vec<Point3<f64>> {
    let n = (y.period_vector(lattice).norm() / spacing).ceil() as usize;
    let t0 = 0.5 * (rng.next() + 1.0);
    (0..n)
        .map(|k| {
            let p = y.point(lattice, t0 + k as f64 / n as f64);
            Point3::new(p.x + jitter * rng.next(), p.y + jitter * rng.next(), p.z + jitter * rng.next())
        })
        .collect()
}

/// `points` wrapped into cell `anchor`, cut into pieces where they cross a face, in cell-grid
/// sample coordinates (`cell`) or region coordinates moved into the cell's parallelepiped.
fn wrap_pieces(
    grid: &CellGrid,
    anchor: CellIndex,
    points: &[Point3<f64>],
    frame: AnnotationFrame,
) -> Vec<Vec<Point3<f64>>> {
    let n = grid.shape.map(|v| v as f64);
    let mut pieces: Vec<Vec<Point3<f64>>> = Vec::new();
    let mut last = None;
    for p in points {
        let c = grid.grid_of_voxel(anchor, p.coords);
        let k = [0, 1, 2].map(|a| (c[a] / n[a]).floor());
        let w = [0, 1, 2].map(|a| c[a] - n[a] * k[a]);
        let q = match frame {
            AnnotationFrame::Cell => Point3::from(w),
            AnnotationFrame::Region => Point3::from(grid.voxel_of(anchor, w)),
        };
        if last != Some(k) {
            pieces.push(Vec::new());
        }
        pieces.last_mut().unwrap().push(q);
        last = Some(k);
    }
    pieces
}

#[test]
fn annotated_yarns_in_both_frames_match_the_truth() {
    let s = setup(&SynthConfig::preset(Preset::Demo));
    let (grid, anchor) = (&s.cell.cell.grid, s.cell.cell.anchor);
    let lattice = &s.model.lattice;
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Lcg(7);
    // Points every 3 voxels with ±0.4 voxel uniform jitter (0.23 RMS per coordinate): the fit of
    // about 35 points per period with 9 unknowns per coordinate averages it to about 0.12.
    for frame in [AnnotationFrame::Cell, AnnotationFrame::Region] {
        let mut rows = Vec::new();
        let mut expected_pieces = Vec::new();
        for y in &s.model.yarns.yarns {
            // In the region frame the weft 1 is left to the automatic search.
            if frame == AnnotationFrame::Region && y.kind == YarnKind::Weft && y.id == 1 {
                continue;
            }
            let pts = annotate(lattice, y, 3.0, 0.4, &mut rng);
            let mut pieces = wrap_pieces(grid, anchor, &pts, frame);
            assert!(pieces.len() >= 3, "yarn {} is cut into {} pieces only", y.id, pieces.len());
            expected_pieces.push(pieces.len());
            if frame == AnnotationFrame::Region {
                // Pieces in any order: the second piece given first.
                pieces.swap(0, 1);
            }
            rows.push(Polyline { yarn_id: 100 + y.id, kind: y.kind, points: pieces.concat() });
        }
        let path = dir.path().join(format!("annotations_{frame}.csv"));
        write_csv(&path, &rows).unwrap();
        let annotations = read_annotations(&path, frame, grid, anchor).unwrap();
        let seg = segment(&s, &SegmentOptions { annotations, ..SegmentOptions::default() });
        let matched = check_against_truth(&s, &seg.model, 0.3);
        // Sections measured along the annotated centrelines as along tracked ones: within 15 %.
        for (tr, y) in s.model.yarns.yarns.iter().zip(&matched) {
            for i in 0..2 {
                let e = y.semi_axes[i] / tr.semi_axes[i] - 1.0;
                assert!(e.abs() < 0.15, "yarn {}: semi-axes {:?} vs {:?}", y.id, y.semi_axes, tr.semi_axes);
            }
        }
        let annotated = seg.model.yarns.iter().filter(|y| y.source == YarnSource::Annotated).count();
        assert_eq!(annotated, rows.len());
        // The joined yarns: as many pieces as cut, and the jumps add up to the period.
        for j in &seg.annotated {
            let sum = j.jumps.iter().fold([0; 3], |a, m| [a[0] + m[0], a[1] + m[1], a[2] + m[2]]);
            assert_eq!(sum, j.period, "yarn {}: jumps {:?}", j.source_id, j.jumps);
        }
        let mut pieces: Vec<usize> = seg.annotated.iter().map(|j| j.pieces).collect();
        pieces.sort();
        expected_pieces.sort();
        assert!(pieces.iter().zip(&expected_pieces).all(|(a, b)| a <= b), "{pieces:?} vs {expected_pieces:?}");
        if frame == AnnotationFrame::Region {
            // The weft left out was found by tracking, once.
            let tracked: Vec<_> = matched.iter().filter(|y| y.source == YarnSource::Tracked).collect();
            assert_eq!(tracked.len(), 1);
            assert_eq!(tracked[0].kind, YarnKind::Weft);
        }
        let p = seg.model.parameters.as_ref().unwrap();
        assert_eq!(p.warp.annotated + p.weft.annotated, rows.len());
    }
}

fn expect_error(path: &Path, text: &str, frame: AnnotationFrame, s: &Setup, what: &[&str]) {
    std::fs::write(path, text).unwrap();
    let (grid, anchor) = (&s.cell.cell.grid, s.cell.cell.anchor);
    let msg = match read_annotations(path, frame, grid, anchor) {
        Err(e) => e.to_string(),
        Ok(annotations) => {
            let c = &s.cell.cell;
            segment_cell(&c.grid, c.anchor, c.data.view(), &SegmentOptions { annotations, ..SegmentOptions::default() })
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        }
    };
    for w in what {
        assert!(msg.contains(w), "`{msg}` should contain `{w}`");
    }
}

#[test]
fn malformed_annotations_are_errors_naming_the_file_and_line() {
    let s = setup(&SynthConfig::preset(Preset::Tiny));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.csv");
    let name = path.to_str().unwrap();
    let h = "yarn_id,kind,x,y,z\n";
    expect_error(&path, &format!("{h}0,warp,1,2,3\n0,warp,1,2\n"), AnnotationFrame::Cell, &s, &[name, "line 3"]);
    expect_error(&path, &format!("{h}0,warp,1,2,3\n0,wrap,1,2,4\n"), AnnotationFrame::Cell, &s, &[name, "line 3"]);
    expect_error(&path, &format!("{h}0,warp,1,2,x\n"), AnnotationFrame::Cell, &s, &[name, "line 2", "coordinate"]);
    expect_error(&path, h, AnnotationFrame::Cell, &s, &[name, "no annotated yarn"]);
    expect_error(
        &path,
        &format!("{h}\n4,weft,1,2,3\n4,weft,2,2,3\n"),
        AnnotationFrame::Cell,
        &s,
        &[name, "line 3", "at least 3"],
    );
    expect_error(
        &path,
        &format!("{h}0,warp,1,2,3\n0,warp,1,2,4\n0,warp,1,2,500\n"),
        AnnotationFrame::Cell,
        &s,
        &[name, "line 4", "outside the cell"],
    );
    // A yarn that covers a third of its period cannot be closed periodically.
    let lattice = &s.model.lattice;
    let y = &s.model.yarns.yarns[0];
    let rows: String = (0..10)
        .map(|k| {
            let p = y.point(lattice, k as f64 / 30.0);
            format!("3,{},{},{},{}\n", y.kind, p.x, p.y, p.z)
        })
        .collect();
    expect_error(&path, &format!("{h}{rows}"), AnnotationFrame::Region, &s, &["yarn 3", "does not close periodically"]);
    // The same yarn annotated twice (the second time one lattice vector away).
    let a1 = lattice.a(0);
    let mut text = h.to_string();
    for (id, shift) in [(1, Vector3::zeros()), (2, a1)] {
        for k in 0..40 {
            let p = y.point(lattice, k as f64 / 40.0) + shift;
            text += &format!("{id},{},{},{},{}\n", y.kind, p.x, p.y, p.z);
        }
    }
    expect_error(&path, &text, AnnotationFrame::Region, &s, &["annotated yarns 1 and 2", "same cell yarn"]);
}

/// The principal axis of the orientation tensor `Σ t̂ t̂ᵀ` of the truth's unit tangents over the
/// yarns of `kind`, signed along `reference`.
fn truth_direction(s: &Setup, kind: YarnKind, reference: Vector3<f64>) -> Vector3<f64> {
    let lattice = &s.model.lattice;
    let mut m = Matrix3::zeros();
    for y in s.model.yarns.yarns.iter().filter(|y| y.kind == kind) {
        for k in 0..400 {
            let t = k as f64 / 400.0;
            let d = (y.point(lattice, t + 1e-4) - y.point(lattice, t - 1e-4)).normalize();
            m += d * d.transpose();
        }
    }
    let e = SymmetricEigen::new(m);
    let i = e.eigenvalues.imax();
    let v: Vector3<f64> = e.eigenvectors.column(i).into();
    if v.dot(&reference) < 0.0 {
        -v
    } else {
        v
    }
}

fn angle_deg(a: [f64; 3], b: Vector3<f64>) -> f64 {
    Vector3::from(a).normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Rotates the preset's lattice (and so its whole weave) by `deg` degrees about y.
fn rotated(preset: Preset, deg: f64) -> SynthConfig {
    let mut cfg = SynthConfig::preset(preset);
    let (s, c) = deg.to_radians().sin_cos();
    let r = Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c);
    for v in cfg.lattice.iter_mut() {
        *v = (r * Vector3::from(*v)).into();
    }
    cfg
}

#[test]
fn structure_tensor_directions_follow_the_generator_tangents() {
    for (cfg, label) in [(SynthConfig::preset(Preset::Demo), "demo"), (rotated(Preset::Demo, 12.0), "demo rotated 12°")]
    {
        let s = setup(&cfg);
        let c = &s.cell.cell;
        let d = dominant_directions(&c.grid, c.data.view(), 2, (Vector3::z(), Vector3::x())).unwrap();
        let (tw, tt) =
            (truth_direction(&s, YarnKind::Warp, Vector3::z()), truth_direction(&s, YarnKind::Weft, Vector3::x()));
        let (ew, et) = (angle_deg(d.warp, tw), angle_deg(d.weft, tt));
        eprintln!(
            "{label}: warp {:?} vs truth {:?}: {ew:.2}°; weft {:?} vs {:?}: {et:.2}°; share {:?} spread {:?}",
            d.warp, tw, d.weft, tt, d.share, d.spread_deg
        );
        // The local orientations spread by about 20° (warps, binder crimp) and 7° (wefts) about
        // their mean; the estimate weights them by the local contrast, the truth's average
        // uniformly along the yarn, and the binders' up and down runs differ in length and
        // contrast: measured 2.0° to 2.4° apart on these cells, 3° allowed.
        assert!(ew < 3.0 && et < 3.0, "{label}: warp {ew:.2}°, weft {et:.2}°");
    }
}

#[test]
fn auto_directions_segment_a_rotated_weave() {
    // The weave turned 12° about y: the default directions (x, z) are 12° off, the automatic ones
    // follow the weave. Every truth yarn is found, each a distinct truth yarn of its kind with the
    // right period. Bound 0.35 voxel: the second warp, which the first warp tracking loses at a
    // binder crossing on this cell, is found when the warps are tracked again with the wefts
    // erased, at 0.31 voxel from the truth (measured; the other three 0.24 or less).
    let s = setup(&rotated(Preset::Demo, 12.0));
    let seg = segment(&s, &SegmentOptions { auto_directions: true, ..SegmentOptions::default() });
    let truth = &s.model.yarns.yarns;
    let matches =
        match_nearest(&seg.model.yarns, truth, |y, t| t.kind == y.kind, |y, t| rms_to_truth(&s.model.lattice, t, y));
    for (y, &(i, rms)) in seg.model.yarns.iter().zip(&matches) {
        let tr = &truth[i];
        eprintln!(
            "yarn {} {} {:?}: truth {} {:?} rms {rms:.3}, {} harmonics, semi {:?} vs {:?}",
            y.id,
            y.kind,
            y.period,
            tr.id,
            tr.period,
            y.harmonics.len(),
            y.semi_axes,
            tr.semi_axes
        );
        assert!(y.period == tr.period || y.period == tr.period.map(|v| -v), "period {:?} vs {:?}", y.period, tr.period);
        assert!(rms < 0.35, "yarn {}: rms {rms:.3}", y.id);
    }
    assert_eq!(seg.model.yarns.len(), truth.len(), "every truth yarn found, none spurious");
    let p = seg.model.parameters.as_ref().unwrap();
    assert_eq!(p.warp.direction_source, ParameterSource::Estimated);
    assert_eq!(p.weft.direction_source, ParameterSource::Estimated);
    assert_eq!(p.warp.count_source, ParameterSource::Estimated);
    assert_eq!(p.warp.mode_semi_axes_source, ParameterSource::Estimated);
    assert_eq!(seg.model.warp_direction, p.warp.direction);
    assert!(seg.directions.is_some());
    // The directions used are the yarns' mean period directions, 12° from the defaults.
    for kind in [YarnKind::Warp, YarnKind::Weft] {
        let (used, default) = if kind == YarnKind::Warp {
            (seg.model.warp_direction, Vector3::z())
        } else {
            (seg.model.weft_direction, Vector3::x())
        };
        let truth: Vector3<f64> =
            truth.iter().filter(|y| y.kind == kind).map(|y| y.period_vector(&s.model.lattice).normalize()).sum();
        let a = angle_deg(used, truth);
        assert!(a < 0.01, "{kind}: used direction {used:?} is {a:.3}° from the truth's mean period direction");
        assert!(angle_deg(used, default) > 10.0);
    }
}

#[test]
fn cli_segments_with_annotations_and_auto_directions_and_the_model_round_trips() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let (model, cell_dir) = demo_cell_dir(dir.path());
    let exe = env!("CARGO_BIN_EXE_weavemap");
    // The cell's grid and anchor as the cell command wrote them: annotate warp 2 in the cell frame.
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cell_dir.join("cell.json")).unwrap()).unwrap();
    let lattice: Lattice = serde_json::from_value(v["lattice"].clone()).unwrap();
    let shape: [usize; 3] = serde_json::from_value(v["cell_shape"].clone()).unwrap();
    let anchor: CellIndex = serde_json::from_value(v["anchor"].clone()).unwrap();
    let grid = CellGrid::with_shape(&lattice, shape).unwrap();
    let warp = model.yarns.yarns.iter().find(|y| y.kind == YarnKind::Warp).unwrap().clone();
    let pts = annotate(&model.lattice, &warp, 4.0, 0.3, &mut Lcg(3));
    let pieces = wrap_pieces(&grid, anchor, &pts, AnnotationFrame::Cell);
    let ann = dir.path().join("ann.csv");
    write_csv(&ann, &[Polyline { yarn_id: 42, kind: YarnKind::Warp, points: pieces.concat() }]).unwrap();
    let out = dir.path().join("seg");
    let st = Command::new(exe)
        .arg("segment")
        .arg(&cell_dir)
        .arg("--out")
        .arg(&out)
        .arg("--annotations")
        .arg(&ann)
        .args(["--directions", "auto"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    eprintln!("{stdout}");
    assert!(stdout.contains("directions  in-plane fibre orientations: warp"), "{stdout}");
    // The estimated directions sit on the truth's period vectors (up to sign).
    for kind in [YarnKind::Warp, YarnKind::Weft] {
        let p = model.yarns.yarns.iter().find(|y| y.kind == kind).unwrap().period;
        let named = |q: [i32; 3]| stdout.contains(&format!("on the lattice vector {q:?}"));
        assert!(named(p) || named(p.map(|c| -c)), "{kind}: period {p:?} not named in {stdout}");
    }
    assert!(stdout.contains("annotation  yarn 42 (warp)"), "{stdout}");
    for f in ["cell_yarns.json", "cell_yarns.csv", "warp_paths.png", "weft_paths.png"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    for f in ["warp_yarns_3d.png", "weft_yarns_3d.png"] {
        let img = image::open(out.join(f)).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (1400, 680), "{f}");
        // Drawn in the yarns' colours, not only axes.
        let coloured = img.pixels().filter(|p| p.0.iter().max().unwrap() - p.0.iter().min().unwrap() > 60).count();
        assert!(coloured > 2000, "{f}: {coloured} coloured pixels");
    }
    // The model: every yarn found, one annotated with the right period; the report says what
    // was estimated; the JSON reads back to the same model, also without its report.
    let m = CellModel::read_json(&out.join("cell_yarns.json")).unwrap();
    let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
    let s = Setup { model, cell: build(vol.data.view(), &lattice, &CellOptions::default()).unwrap() };
    check_against_truth(&s, &m, 0.3);
    let a: Vec<&YarnModel> = m.yarns.iter().filter(|y| y.source == YarnSource::Annotated).collect();
    assert_eq!(a.len(), 1);
    assert!(a[0].period == warp.period || a[0].period == warp.period.map(|v| -v));
    let p = m.parameters.clone().expect("parameters reported");
    assert_eq!(p.warp.direction_source, ParameterSource::Estimated);
    assert_eq!((p.warp.annotated, p.weft.annotated), (1, 0));
    assert_eq!(p.warp.count, m.yarns.iter().filter(|y| y.kind == YarnKind::Warp).count());
    let again = dir.path().join("again.json");
    m.write_json(&again).unwrap();
    assert_eq!(CellModel::read_json(&again).unwrap(), m);
    let bare = CellModel { parameters: None, ..m.clone() };
    bare.write_json(&again).unwrap();
    assert!(!std::fs::read_to_string(&again).unwrap().contains("parameters"));
    assert_eq!(CellModel::read_json(&again).unwrap(), bare);
    // Unknown keys and other versions are errors naming the file.
    let text = std::fs::read_to_string(out.join("cell_yarns.json")).unwrap();
    std::fs::write(&again, text.replacen("\"version\": 1", "\"version\": 2", 1)).unwrap();
    assert!(CellModel::read_json(&again).unwrap_err().to_string().contains("again.json"));
    std::fs::write(&again, text.replacen("\"frame\"", "\"colour\": 1, \"frame\"", 1)).unwrap();
    assert!(CellModel::read_json(&again).unwrap_err().to_string().contains("colour"));
    // A bad annotation file: the command fails naming the file and line.
    std::fs::write(&ann, "yarn_id,kind,x,y,z\n0,warp,1,2,3\n0,warp,1,two,3\n").unwrap();
    let st = Command::new(exe)
        .arg("segment")
        .arg(&cell_dir)
        .arg("--out")
        .arg(dir.path().join("seg2"))
        .arg("--annotations")
        .arg(&ann)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success());
    assert!(stderr.contains("ann.csv") && stderr.contains("line 3"), "{stderr}");
}
