//! The choice among lattices that tie by tiling score, made by what each predicts of the region
//! (`weavemap::lattice::prediction_choice`).

use std::path::Path;

use nalgebra::Matrix3;
use weavemap::lattice::basis_reduction::unimodular_between;
use weavemap::lattice::{find_lattice, LatticeFit, LatticeOptions};
use weavemap::synth::{generate, Preset, SynthConfig};

fn basis(rows: [[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_rows(&rows.map(nalgebra::RowVector3::from))
}

/// Whether the found basis spans the true lattice: each true vector an integer combination of the
/// found ones and the other way round (coefficients within 0.05 of integers).
fn same_lattice(fit: &LatticeFit, truth: &Matrix3<f64>) -> bool {
    unimodular_between(truth, &basis(fit.vectors), 0.05).is_some()
}

/// A stack of plain-weave layers turned 20° about the thickness direction y, undeformed. Warps
/// advance along z' and wefts along x' (the turned axes), two of each per `2s x 2s` of the layer,
/// each undulating through y with one harmonic of amplitude `amp`, neighbours in opposite phase.
/// The primitive cell is `(s, 0, s)`, the layer step `(2, 10, 1)` (nested with an in-plane offset),
/// `(-s, 0, s)`, all turned: the translation by one yarn spacing `(s, 0, 0)` maps a layer onto its
/// mirror image in y, a glide near-symmetry, and the cell it adds is half the true one.
fn plain_weave_stack(noise: f64) -> SynthConfig {
    let (s, amp, thick, width) = (16.0f64, 2.0, 2.2, 6.4);
    let th = 20f64.to_radians();
    let turn = |v: [f64; 3]| [v[0] * th.cos() + v[2] * th.sin(), v[1], -v[0] * th.sin() + v[2] * th.cos()];
    let l = [turn([s, 0.0, s]), turn([2.0, 10.0, 1.0]), turn([-s, 0.0, s])];
    let text = format!(
        r#"seed = 7
shape = [128, 60, 128]
lattice = [{:?}, {:?}, {:?}]
[[weave.yarns]]
id = 0
kind = "warp"
period = [1, 0, 1]
start = [0.0, 5.0, 0.0]
semi_axes = [{width}, {thick}]
[[weave.yarns.harmonics]]
cos = [0.0, {amp}, 0.0]
sin = [0.0, 0.0, 0.0]
[[weave.yarns]]
id = 1
kind = "weft"
period = [1, 0, -1]
start = [0.0, 5.0, 0.0]
semi_axes = [{width}, {thick}]
[[weave.yarns.harmonics]]
cos = [0.0, {neg}, 0.0]
sin = [0.0, 0.0, 0.0]
[imaging]
background = 0.25
yarn = 1.0
texture_amplitude = 0.12
texture_length_along = 10.0
texture_length_across = 1.2
edge_width = 1.0
psf_sigma = 0.9
noise_sigma = {noise}
cupping = 0.0
brightness_gradient = [0.0, 0.0, 0.0]
[displacement]
translation = [0.0, 0.0, 0.0]
"#,
        l[0],
        l[1],
        l[2],
        neg = -amp
    );
    SynthConfig::from_toml_str(&text, Path::new("plain_weave_stack.toml")).unwrap()
}

#[test]
fn plain_weave_stack_gives_the_true_cell_not_its_mirror_half() {
    for noise in [0.05, 0.1] {
        let s = generate(&plain_weave_stack(noise)).unwrap();
        let truth = s.truth.lattice.t();
        let true_volume = truth.determinant().abs();

        // The trap: by the autocorrelation alone the half cell of the glide wins.
        let off = LatticeOptions { prediction_samples: 0, ..LatticeOptions::default() };
        let alone = find_lattice(s.real.data.view(), &off).unwrap().fit;
        assert!(alone.choice.is_none());
        assert!((alone.cell_volume - 0.5 * true_volume).abs() < 0.02 * true_volume, "noise {noise}: {alone:#?}");
        assert!(!same_lattice(&alone, &truth));

        let opts = LatticeOptions::default();
        let fit = find_lattice(s.real.data.view(), &opts).unwrap().fit;
        assert!(same_lattice(&fit, &truth), "noise {noise}: found {:?}, truth {truth}", fit.vectors);
        assert!((fit.cell_volume - true_volume).abs() < 0.02 * true_volume);
        let choice = fit.choice.as_ref().expect("the tied lattices are compared");
        assert!(choice.changed, "{choice:#?}");
        let half = &choice.compared[choice.by_tiling_score];
        let taken = &choice.compared[choice.chosen];
        assert!((half.cell_volume - 0.5 * true_volume).abs() < 0.02 * true_volume);
        // The tie was real: the tiling scores within the tolerance, the half cell's the smaller.
        assert!(half.tiling_score >= taken.tiling_score * (1.0 - opts.tie_tolerance));
        assert!(half.unexplained > taken.unexplained * (1.0 + opts.prediction_margin), "{choice:#?}");
        // The glide is reported as a near-symmetry of the true cell at half of a1 + a3 or so.
        assert!(fit.near_symmetries.iter().any(|n| n.relative_height > 0.9), "{:?}", fit.near_symmetries);
        eprintln!(
            "noise {noise}: half cell {:.0} (tiling {:.4}, unexplained {:.4}), true cell {:.0} (tiling {:.4}, \
             unexplained {:.4}); {} compared in {:.2} s",
            half.cell_volume,
            half.tiling_score,
            half.unexplained,
            taken.cell_volume,
            taken.tiling_score,
            taken.unexplained,
            choice.compared.len(),
            choice.seconds
        );
    }
}

#[test]
fn presets_keep_the_tiling_choice() {
    for preset in [Preset::Tiny, Preset::Demo] {
        let s = generate(&SynthConfig::preset(preset)).unwrap();
        let truth = s.truth.lattice.t();
        let off = LatticeOptions { prediction_samples: 0, ..LatticeOptions::default() };
        let alone = find_lattice(s.undeformed.data.view(), &off).unwrap().fit;
        let fit = find_lattice(s.undeformed.data.view(), &LatticeOptions::default()).unwrap().fit;
        assert!(same_lattice(&alone, &truth) && same_lattice(&fit, &truth), "{preset}: {:?}", fit.vectors);
        assert_eq!(alone.vectors, fit.vectors, "{preset}");
        if let Some(choice) = &fit.choice {
            assert!(!choice.changed, "{preset}: {choice:#?}");
            eprintln!("{preset}: {} compared in {:.2} s: {}", choice.compared.len(), choice.seconds, choice.reason);
        }
    }
}
