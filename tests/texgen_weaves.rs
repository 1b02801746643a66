//! The cell stages on weaves made by TexGen (`tests/data/texgen/`, `scripts/texgen_weaves.py`),
//! scored against TexGen's own centrelines and sections: weaves the code was not tuned on.
//!
//! What holds today (the whole table, every case, is in BENCHMARKS.md, "Weaves made by TexGen",
//! from `cargo run --release --example texgen_weaves`): `weavemap lattice` finds TexGen's lattice
//! on the angle interlock and the layer-to-layer interlock, and a right smaller cell on the
//! orthogonal weave, the twill and the satin (the nested plain weave takes the glide's half cell,
//! BENCHMARKS.md, "The lattice on the TexGen weaves", "Partial-volume rendering"); on TexGen's lattice the default segmentation finds every yarn of the 5-harness
//! satin with its period, and every yarn of the nested 2/2 twill (the family masks, which the
//! default `--family-masks auto` takes there); `--family-masks on` brings the satin's centrelines
//! closer. The accuracy (0.5 voxel,
//! 15 %) is not reached on any of them yet; the bounds below are the measured state, so that it
//! cannot get worse unnoticed.

#[path = "common/texgen_case.rs"]
mod texgen_case;

use texgen_case::{run_cell_stages, score, LatticeSource};

fn scored(name: &str, lattice: LatticeSource) -> texgen_case::CaseScore {
    scored_with(name, lattice, &[])
}

fn scored_with(name: &str, lattice: LatticeSource, segment_args: &[&str]) -> texgen_case::CaseScore {
    let dir = tempfile::tempdir().unwrap();
    let found = run_cell_stages(name, dir.path(), lattice, segment_args).unwrap_or_else(|e| panic!("{name}: {e}"));
    let s = score(name, &found);
    eprintln!("{}", s.row());
    for y in &s.yarns {
        eprintln!("{}", y.line(name));
    }
    s
}

/// `weavemap lattice` with its defaults finds TexGen's own cell on the angle interlock and on the
/// layer-to-layer interlock (whose stacking vector, 28.0 voxels along y in a region 56 thick, lies
/// at the edge of the autocorrelation's lag window and is measured through a1 + a2).
#[test]
fn the_lattice_command_finds_texgens_lattice() {
    for name in ["angle_interlock_lenticular", "layer_to_layer"] {
        let dir = tempfile::tempdir().unwrap();
        let lattice = texgen_case::run_lattice(name, dir.path()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let truth = texgen_case::read_truth(name);
        let t = weavemap::lattice::Lattice::new(truth.lattice.vectors, truth.lattice.origin).unwrap();
        let integer = |basis: &weavemap::lattice::Lattice, v: nalgebra::Vector3<f64>| {
            (basis.cell_from_voxel() * v).iter().all(|c| (c - c.round()).abs() < 0.08)
        };
        for i in 0..3 {
            assert!(
                integer(&lattice, t.a(i)),
                "{name}: TexGen's a{} = {:?} is not on the found lattice {:?}",
                i + 1,
                t.a(i),
                lattice.vectors
            );
            assert!(
                integer(&t, lattice.a(i)),
                "{name}: found a{} = {:?} is not on TexGen's lattice",
                i + 1,
                lattice.a(i)
            );
        }
        assert!(texgen_case::lattice_right(name, &lattice), "{name}: {:?}", lattice.vectors);
    }
}

/// On the orthogonal weave, the nested twill and the satin `weavemap lattice` takes a cell smaller
/// than TexGen's (1/6, 1/4, 1/5 of it) that is right by the centreline test: every found vector
/// carries every TexGen yarn onto one of its kind. (On the volumes rendered at the voxel centres
/// it took wrong ones, whose vectors were whole voxels in y.)
#[test]
fn the_lattice_command_finds_a_right_smaller_cell() {
    for (name, ratio) in [("orthogonal", 1.0 / 6.0), ("twill_nested", 0.25), ("satin_5", 0.2)] {
        let dir = tempfile::tempdir().unwrap();
        let lattice = texgen_case::run_lattice(name, dir.path()).unwrap_or_else(|e| panic!("{name}: {e}"));
        let truth = texgen_case::read_truth(name);
        let t = weavemap::lattice::Lattice::new(truth.lattice.vectors, truth.lattice.origin).unwrap();
        let measured = lattice.cell_volume() / t.cell_volume();
        assert!((measured - ratio).abs() < 0.02, "{name}: cell volume ratio {measured:.3}, expected {ratio:.3}");
        assert!(texgen_case::lattice_right(name, &lattice), "{name}: {:?}", lattice.vectors);
    }
}

#[test]
fn satin_yarns_found_with_their_periods() {
    let s = scored("satin_5", LatticeSource::Truth);
    assert!(s.lattice_right);
    assert_eq!(s.warps, (5, 5), "warps found/true");
    assert_eq!(s.wefts, (5, 5), "wefts found/true");
    for y in &s.yarns {
        assert!(y.found.is_some() && y.period_ok, "truth {} {}: {:?}", y.truth, y.kind, y);
        // Measured 0.74–1.50 voxel (0.75–1.39 on the volume rendered at the voxel centres).
        assert!(y.rms < 1.6, "truth {} {}: centreline RMS {:.2}", y.truth, y.kind, y.rms);
    }
}

#[test]
fn twill_yarns_found_with_their_periods() {
    // With the defaults (`--family-masks auto`, which takes the masks here).
    let s = scored("twill_nested", LatticeSource::Truth);
    assert_eq!(s.warps, (4, 4), "warps found/true");
    assert_eq!(s.wefts, (4, 4), "wefts found/true");
    for y in &s.yarns {
        assert!(y.found.is_some() && y.period_ok, "truth {} {}: {:?}", y.truth, y.kind, y);
        // Measured 0.46–1.19 voxel (the warps 0.93–1.09 without the masks, one weft missed).
        assert!(y.rms < 1.3, "truth {} {}: centreline RMS {:.2}", y.truth, y.kind, y.rms);
    }
    let within = s.yarns.iter().filter(|y| y.rms <= 1.0).count();
    assert!(within >= 7, "{within} of 8 yarns within a voxel (measured 7; 2 without the masks)");
}

/// With the family masks (`segment --family-masks on`) every yarn of the nested twill is found
/// with its period (without them one weft is missed) and the satin's centrelines come closer.
#[test]
fn family_masks_on_find_every_twill_yarn() {
    let s = scored_with("twill_nested", LatticeSource::Truth, &["--family-masks", "on"]);
    assert_eq!(s.warps, (4, 4), "warps found/true");
    assert_eq!(s.wefts, (4, 4), "wefts found/true");
    for y in &s.yarns {
        assert!(y.found.is_some() && y.period_ok, "truth {} {}: {:?}", y.truth, y.kind, y);
        // Measured 0.46–1.19 voxel.
        assert!(y.rms < 1.3, "truth {} {}: centreline RMS {:.2}", y.truth, y.kind, y.rms);
    }
}

#[test]
fn family_masks_on_bring_the_satin_centrelines_closer() {
    let s = scored_with("satin_5", LatticeSource::Truth, &["--family-masks", "on"]);
    assert_eq!((s.warps, s.wefts), ((5, 5), (5, 5)), "warps, wefts found/true");
    let mean = s.yarns.iter().map(|y| y.rms).sum::<f64>() / s.yarns.len() as f64;
    // Measured 0.82 mean, 1.19 worst (0.93 and 1.39 without the masks).
    assert!(mean < 0.88, "mean centreline RMS {mean:.2}");
    assert!(s.worst_rms() < 1.3, "worst centreline RMS {:.2}", s.worst_rms());
}
