//! Transported yarns against the generator's truth: the truth's cell yarns as a yarn model, the
//! distance from a truth centreline to a transported one, and the label Dice over matched yarns.

#![allow(dead_code)]

use std::collections::HashMap;

use nalgebra::{Point3, Vector3};
use ndarray::Array3;
use weavemap::segment::yarn_model::{CellModel, Harmonic, YarnModel, YarnSource, FRAME, MODEL_VERSION};
use weavemap::synth::Truth;
use weavemap::transport::WholeYarn;
use weavemap::yarns::Polyline;

/// The generator's cell yarns as the yarn model the segmentation would write.
pub fn cell_model_of(truth: &Truth) -> CellModel {
    let yarns = truth
        .cell_yarns
        .iter()
        .map(|y| YarnModel {
            id: y.id,
            kind: y.kind,
            period: y.period,
            period_vector: y.period_vector(&truth.lattice).into(),
            start: y.start,
            harmonics: y.harmonics.iter().map(|h| Harmonic { cos: h.cos, sin: h.sin }).collect(),
            semi_axes: y.semi_axes,
            fit_rms: 0.0,
            points: 0,
            source: YarnSource::Annotated,
        })
        .collect();
    CellModel {
        version: MODEL_VERSION,
        frame: FRAME.into(),
        lattice: truth.lattice.clone(),
        warp_direction: [0.0, 0.0, 1.0],
        weft_direction: [1.0, 0.0, 0.0],
        yarns,
        parameters: None,
        quality: None,
        region: None,
    }
}

/// Distance from `p` to the polyline `line`.
pub fn distance_to_polyline(p: &Point3<f64>, line: &[Point3<f64>]) -> f64 {
    let mut best = f64::INFINITY;
    for w in line.windows(2) {
        let d = w[1] - w[0];
        let l2 = d.norm_squared();
        let s = if l2 > 0.0 { ((p - w[0]).dot(&d) / l2).clamp(0.0, 1.0) } else { 0.0 };
        best = best.min((p - (w[0] + d * s)).norm());
    }
    best
}

/// All the points of a transported yarn's pieces as one list of polylines.
pub fn pieces_of(y: &WholeYarn) -> Vec<&[Point3<f64>]> {
    y.pieces.iter().map(|p| p.points.as_slice()).collect()
}

/// Per truth vertex, the distance to the nearest piece of `y`.
pub fn distances(truth: &Polyline, y: &WholeYarn) -> Vec<f64> {
    truth
        .points
        .iter()
        .map(|p| pieces_of(y).iter().map(|l| distance_to_polyline(p, l)).fold(f64::INFINITY, f64::min))
        .collect()
}

/// The length of a polyline.
pub fn polyline_length(points: &[Point3<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// Dice of the labels over matched yarns, `2 Σ |T_t ∩ O_m(t)| / (|T > 0| + |O > 0|)`, with
/// `matches` from truth id to transported id.
pub fn matched_dice(truth: &Array3<u16>, ours: &Array3<u16>, matches: &HashMap<u16, u16>) -> f64 {
    let (mut both, mut t_n, mut o_n) = (0u64, 0u64, 0u64);
    for (t, o) in truth.iter().zip(ours.iter()) {
        t_n += (*t > 0) as u64;
        o_n += (*o > 0) as u64;
        both += (*t > 0 && matches.get(t) == Some(o)) as u64;
    }
    2.0 * both as f64 / (t_n + o_n).max(1) as f64
}

/// True when the lattice offsets `a` and `b` differ by a whole number of periods `n`.
pub fn same_copy(a: [i32; 3], b: [i32; 3], n: [i32; 3]) -> bool {
    let d = Vector3::new((a[0] - b[0]) as f64, (a[1] - b[1]) as f64, (a[2] - b[2]) as f64);
    let nv = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
    let k = (d.dot(&nv) / nv.norm_squared()).round();
    (d - nv * k).norm() < 1e-9
}

/// The tube of whole yarn `id` of the `demo` preset carried by the generator's own displacement:
/// the surface of the reference mesh `meshes/demo_yarn_100.vtu`.
pub fn reference_tube(id: u32) -> weavemap::transport::TubeMesh {
    use weavemap::synth::{Model, Preset, SynthConfig};
    use weavemap::transport::{self, whole_yarns, Region, ShrinkProfile, DEFAULT_SECTION_POINTS};
    let cfg = SynthConfig::preset(Preset::Demo);
    let model = Model::new(&cfg).expect("demo");
    let truth = Truth::new(&model);
    let cell = cell_model_of(&truth);
    let weave = transport::weave_of(&cell).expect("weave");
    let field = |x: &Vector3<f64>| truth.u(x);
    let region = Region { shape: cfg.shape };
    let yarns = whole_yarns(&cell, &weave, &field, &region, model.reach);
    let y = yarns.iter().find(|y| y.id == id).expect("the yarn id exists");
    let profiles = vec![ShrinkProfile::none(); cell.yarns.len()];
    let tubes = transport::tubes(&cell, std::slice::from_ref(y), &field, &region, &profiles, DEFAULT_SECTION_POINTS);
    tubes.into_iter().next().expect("the yarn has a tube")
}
