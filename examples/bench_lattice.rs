//! Lattice benchmark: time and peak memory of the lattice search on 256³ and 512³ regions next to
//! a plain FFT of the same size, and the whole `weavemap lattice` command on a 360 x 120 x 360 u16
//! TIFF next to numpy's autocorrelation of that region zero-padded to twice its size.
//!
//! ```text
//! cargo build --release && cargo run --release --example bench_lattice
//! ```
//!
//! Each measurement runs in its own process (this example re-runs itself with `case ...`), so
//! that peak resident memory (`VmHWM`) belongs to that case alone. The regions are exactly
//! periodic patterns with the paper's lattice a1 = (61, 0, 26), a2 = (-1, 23, 1),
//! a3 = (-29, 2, 51) plus noise. numpy needs `python3 -m pip install numpy tifffile`.

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::peak_rss_mib;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use nalgebra::{Matrix3, Vector3};
use ndarray::Array3;
use weavemap::fft::RealFft3;
use weavemap::lattice::{find_lattice, LatticeOptions};
use weavemap::volume::io::write_volume;
use weavemap::volume::Volume;

const PAPER: [[f64; 3]; 3] = [[61.0, 0.0, 26.0], [-1.0, 23.0, 1.0], [-29.0, 2.0, 51.0]];

/// A periodic pattern with lattice `PAPER` (sharpened sum of cosines of reciprocal vectors) plus
/// uniform noise, scaled to `0..4000` grey levels.
fn pattern(shape: [usize; 3]) -> Array3<f32> {
    let t = Matrix3::from_rows(&PAPER.map(|r| Vector3::from(r).transpose()));
    let inv = t.try_inverse().expect("the paper's basis is regular");
    // Reciprocal vectors b_j: a_i · b_j = δ_ij, the columns of T⁻¹; plus two combinations.
    let b = [0, 1, 2].map(|j| inv.column(j).into_owned());
    let g = [b[0], b[1], b[2], b[0] + b[1], b[1] - b[2], b[0] + b[2]];
    let phase = [0.3, 1.1, 2.0, 0.7, 2.9, 1.6];
    let two_pi = std::f64::consts::TAU;
    Array3::from_shape_fn((shape[2], shape[1], shape[0]), |(z, y, x)| {
        let p = Vector3::new(x as f64, y as f64, z as f64);
        let s: f64 = g.iter().zip(phase).map(|(gi, ph)| (two_pi * gi.dot(&p) + ph).cos()).sum();
        let mut h = ((x as u64) << 40) ^ ((y as u64) << 20) ^ z as u64;
        h = h.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= h >> 31;
        let noise = (h % 1000) as f64 / 1000.0 - 0.5;
        (1000.0 + 80.0 * (s + 3.0).max(0.0).powi(2) / 4.0 + 200.0 * noise) as f32
    })
}

fn case(args: &[String]) {
    let what = args[0].as_str();
    match what {
        "fft" | "lattice" => {
            let n: usize = args[1].parse().expect("size");
            let f = pattern([n, n, n]);
            let base = peak_bytes();
            let t0 = Instant::now();
            let detail = if what == "fft" {
                let plan = RealFft3::new([n, n, n]).expect("plan");
                let spec = plan.forward(f.view()).expect("forward");
                let back = plan.inverse(spec).expect("inverse");
                format!("round-trip error {:.1e}", (back[[1, 2, 3]] - f[[1, 2, 3]]).abs())
            } else {
                let r = find_lattice(f.view(), &LatticeOptions::default()).expect("lattice");
                let v = r.fit.vectors;
                format!(
                    "a1 ({:.2}, {:.2}, {:.2}) a2 ({:.2}, {:.2}, {:.2}) a3 ({:.2}, {:.2}, {:.2}), estimate {:.2} GiB",
                    v[0][0],
                    v[0][1],
                    v[0][2],
                    v[1][0],
                    v[1][1],
                    v[1][2],
                    v[2][0],
                    v[2][1],
                    v[2][2],
                    r.fit.memory_bytes as f64 / (1u64 << 30) as f64
                )
            };
            let secs = t0.elapsed().as_secs_f64();
            let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
            println!(
                "| {what} {n}³ | {secs:.2} s | {:.2} GiB | {:.2} GiB | {detail} |",
                gib(peak_bytes()),
                gib(peak_bytes().saturating_sub(base))
            );
        }
        _ => panic!("unknown case {what}"),
    }
}

fn run_self(args: &[&str]) {
    let exe = std::env::current_exe().expect("own path");
    let status = Command::new(exe).arg("case").args(args).status().expect("re-run");
    assert!(status.success(), "case {args:?} failed");
}

fn weavemap_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("own path");
    // target/release/examples/bench_lattice -> target/release/weavemap
    let bin = exe.parent().and_then(Path::parent).map(|d| d.join("weavemap")).expect("target folder");
    assert!(bin.exists(), "{} is missing: run `cargo build --release` first", bin.display());
    bin
}

fn target_comparison(runs: usize) {
    let dir = tempfile::tempdir().expect("temporary folder");
    let tif = dir.path().join("weave_360x120x360.tif");
    let f = pattern([360, 120, 360]);
    let v = Volume::new(f.mapv(|x| x.round().clamp(0.0, 65535.0) as u16));
    write_volume(&tif, &v).expect("write TIFF");
    let bin = weavemap_binary();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_lattice_numpy.py");
    println!("\n`weavemap lattice` on a 360 x 120 x 360 u16 TIFF vs numpy (same run, alternating):\n");
    println!("| run | weavemap lattice (read + all) | its peak RSS | numpy read | numpy FFT autocorrelation | numpy peak RSS |");
    println!("|---|---|---|---|---|---|");
    for run in 1..=runs {
        let t0 = Instant::now();
        let out = Command::new("/usr/bin/time")
            .args(["-f", "%M"])
            .arg(&bin)
            .args(["-q", "lattice", "--json"])
            .arg(&tif)
            .output()
            .expect("run weavemap");
        let ours = t0.elapsed().as_secs_f64();
        assert!(out.status.success(), "weavemap failed: {}", String::from_utf8_lossy(&out.stderr));
        let rss_kb: f64 =
            String::from_utf8_lossy(&out.stderr).lines().last().and_then(|l| l.trim().parse().ok()).unwrap_or(0.0);
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("weavemap JSON");
        if run == 1 {
            println!("(found vectors {})\n", json["vectors"]);
        }
        let np = Command::new("python3").arg(&script).arg("autocorr").arg(&tif).output().expect("run python3");
        assert!(np.status.success(), "numpy script failed: {}", String::from_utf8_lossy(&np.stderr));
        let npj: serde_json::Value = serde_json::from_slice(&np.stdout).expect("numpy JSON");
        println!(
            "| {run} | {ours:.2} s | {:.2} GiB | {:.2} s | {:.2} s | {:.2} GiB |",
            rss_kb / (1u64 << 20) as f64,
            npj["read_s"].as_f64().unwrap_or(f64::NAN),
            npj["fft_autocorrelation_s"].as_f64().unwrap_or(f64::NAN),
            npj["peak_rss_bytes"].as_f64().unwrap_or(f64::NAN) / (1u64 << 30) as f64
        );
    }
}

fn numpy_plain(n: usize) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench_lattice_numpy.py");
    match Command::new("python3").arg(&script).arg("fft").arg(n.to_string()).output() {
        Ok(o) if o.status.success() => {
            let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
            println!(
                "| numpy rfftn + irfftn {n}³ (float32 in) | {:.2} s | {:.2} GiB | | |",
                j["fft_s"].as_f64().unwrap_or(f64::NAN),
                j["peak_rss_bytes"].as_f64().unwrap_or(f64::NAN) / (1u64 << 30) as f64
            );
        }
        _ => println!("| numpy {n}³ | (python3 with numpy not available) | | | |"),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("case") {
        case(&args[1..]);
        return;
    }
    let only_target = args.first().map(String::as_str) == Some("target");
    println!("threads: {}", rayon::current_num_threads());
    if !only_target {
        println!("\n| case | time | peak RSS | above the input | notes |");
        println!("|---|---|---|---|---|");
        for n in [256, 512] {
            run_self(&["fft", &n.to_string()]);
            numpy_plain(n);
            run_self(&["lattice", &n.to_string()]);
        }
    }
    target_comparison(3);
}

/// Peak resident memory in bytes (0 where it cannot be read).
fn peak_bytes() -> u64 {
    (peak_rss_mib() * 1048576.0) as u64
}
