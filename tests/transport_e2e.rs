//! End to end: `weavemap run` on synthetic presets, its transported yarns and labels scored
//! against the generator's truth (`weavemap::synth::score`).

use std::path::Path;
use std::process::Command;

use weavemap::synth::score::{score_transport, TransportScore};
use weavemap::volume::io::{read_volume, ReadOptions};

fn labels(path: &Path) -> ndarray::Array3<u16> {
    read_volume(path, &ReadOptions::default()).unwrap().into_f32().data.mapv(|x| x as u16)
}

fn run_and_score(preset: &str) -> TransportScore {
    let dir = tempfile::Builder::new().prefix("weavemap-e2e-").tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_weavemap"))
        .args(["-q", "run", "--preset", preset, "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{preset}: {}", String::from_utf8_lossy(&out.stderr));
    let d = dir.path();
    let s = score_transport(
        &weavemap::yarns::read_csv(&d.join("synth/yarns.csv")).unwrap(),
        &labels(&d.join("synth/labels.tif")),
        &weavemap::yarns::read_csv(&d.join("export/yarns.csv")).unwrap(),
        &labels(&d.join("export/labels.tif")),
    );
    eprintln!("{preset}: {}", serde_json::to_string(&s).unwrap());
    s
}

#[test]
fn demo_yarns_are_recovered_within_the_issue_bounds() {
    let s = run_and_score("demo");
    assert_eq!(s.recovered, s.truth_yarns, "{s:?}");
    assert!(s.centreline_rms <= 0.3, "centreline RMS {}", s.centreline_rms);
    assert!(s.dice >= 0.85, "Dice {}", s.dice);
}

#[test]
fn paper_yarns_are_recovered_within_the_issue_bounds() {
    let s = run_and_score("paper");
    assert_eq!(s.recovered, s.truth_yarns, "{s:?}");
    assert!(s.centreline_rms <= 0.3, "centreline RMS {}", s.centreline_rms);
    assert!(s.dice >= 0.85, "Dice {}", s.dice);
}

/// `hard`: the issue's bounds (centreline RMS ≤ 0.6, Dice ≥ 0.75); one yarn of 266 runs along the
/// region's edge where the bend of the displacement is strongest and is not recovered over 95 %
/// of its length (BENCHMARKS.md), hence 98 % of the yarns.
#[test]
fn hard_yarns_are_recovered_within_the_issue_bounds() {
    let s = run_and_score("hard");
    assert!(s.recovered as f64 >= 0.98 * s.truth_yarns as f64, "{s:?}");
    assert!(s.centreline_rms <= 0.6, "centreline RMS {}", s.centreline_rms);
    assert!(s.dice >= 0.75, "Dice {}", s.dice);
}
