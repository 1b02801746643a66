//! Benchmark of volume reading: a small ROI of a large file against a full read.
//!
//! ```text
//! cargo run --release --example bench_io -- [DIR] [N]
//! ```
//!
//! Writes an `N`³ u16 volume (default N = 1024: 2 GiB) to DIR (default: a temporary folder) as
//! headerless raw, uncompressed TIFF and Deflate TIFF, then reads each in a fresh child process
//! (so that the peak resident memory, `VmHWM` from /proc/self/status, belongs to that read
//! alone): whole, a 64³ ROI at the centre, and a 64-slice slab. The grey levels are a smooth
//! pattern plus 6 bits of noise, so that Deflate compresses them about as much as CT data. The files are in the page cache
//! after writing, so the times are warm-cache times. The files are removed at the end unless DIR
//! was given.

#[path = "common/proc_stats.rs"]
mod proc_stats;
use proc_stats::peak_rss_mib;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use ndarray::Array3;
use rayon::prelude::*;
use weavemap::volume::io::{
    read_volume, write_volume, write_volume_with, Compression, RawSpec, ReadOptions, WriteOptions,
};
use weavemap::volume::{DType, Roi, Volume};

/// Child: reads `path` (ROI `roi` or all) and prints seconds, voxels, peak RSS.
fn child(path: &Path, n: usize, roi: &str) {
    let opts = ReadOptions {
        roi: if roi == "all" { None } else { Some(roi.parse().expect("ROI")) },
        raw: Some(RawSpec { shape: [n, n, n], dtype: DType::U16, offset: 0, big_endian: false }),
        voxel_size: None,
    };
    let t = Instant::now();
    let v = read_volume(path, &opts).expect("read");
    let secs = t.elapsed().as_secs_f64();
    let [x, y, z] = v.shape_xyz();
    let mean = v.stats().mean;
    println!("{secs:.3} {} {:.1} {mean:.3}", x * y * z, peak_rss_mib());
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() == 5 && args[1] == "--child" {
        child(Path::new(&args[2]), args[3].parse().expect("N"), &args[4]);
        return;
    }
    let tmp;
    let dir: PathBuf = match args.get(1) {
        Some(d) => PathBuf::from(d),
        None => {
            tmp = tempfile::tempdir().expect("temporary folder");
            tmp.path().to_path_buf()
        }
    };
    let n: usize = args.get(2).map_or(1024, |s| s.parse().expect("N"));
    std::fs::create_dir_all(&dir).expect("output folder");
    let gib = (n * n * n * 2) as f64 / (1u64 << 30) as f64;
    println!("volume {n}^3 u16 = {gib:.2} GiB in {}", dir.display());

    let t = Instant::now();
    // CT-like grey levels: a smooth pattern plus 6 bits of hashed noise (so Deflate has work).
    let table = |period: f64, f: fn(f64) -> f64| (0..n).map(|i| f(i as f64 / period)).collect::<Vec<f64>>();
    let (sx, cy, sz) = (table(40.0, f64::sin), table(55.0, f64::cos), table(70.0, f64::sin));
    let voxels: Vec<u16> = (0..n * n * n)
        .into_par_iter()
        .map(|i| {
            let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
            let smooth = 20_000.0 + 8_000.0 * (sx[x] * cy[y] + sz[z]);
            let h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 58;
            (smooth as u64 + h) as u16
        })
        .collect();
    let vol = Volume::new(Array3::from_shape_vec((n, n, n), voxels).expect("shape"));
    println!("generate           {:7.2} s", t.elapsed().as_secs_f64());
    let raw = dir.join("bench.raw");
    let tif = dir.join("bench.tif");
    let tif_z = dir.join("bench_deflate.tif");
    let t = Instant::now();
    write_volume(&raw, &vol).expect("raw");
    println!("write raw          {:7.2} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    write_volume(&tif, &vol).expect("tiff");
    println!("write tiff         {:7.2} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    write_volume_with(&tif_z, &vol, &WriteOptions { compression: Compression::Deflate, ..Default::default() })
        .expect("deflate tiff");
    println!("write deflate tiff {:7.2} s", t.elapsed().as_secs_f64());
    drop(vol);

    let c = n / 2;
    let cube = Roi { x: c - 32..c + 32, y: c - 32..c + 32, z: c - 32..c + 32 }.to_string();
    let slab = Roi { x: 0..n, y: 0..n, z: c - 32..c + 32 }.to_string();
    let exe = std::env::current_exe().expect("own path");
    println!("{:<22} {:<28} {:>8} {:>13} {:>14}", "file", "ROI", "time s", "voxels", "peak RSS MiB");
    for (file, label) in [(&raw, "raw"), (&tif, "tiff"), (&tif_z, "tiff deflate")] {
        for roi in ["all", cube.as_str(), slab.as_str()] {
            let out = Command::new(&exe).args(["--child", &file.to_string_lossy(), &n.to_string(), roi]).output();
            let out = out.expect("child");
            let text = String::from_utf8_lossy(&out.stdout);
            let f: Vec<&str> = text.split_whitespace().collect();
            if !out.status.success() || f.len() < 3 {
                println!("{label:<22} {roi:<28} failed: {}", String::from_utf8_lossy(&out.stderr));
                continue;
            }
            println!("{label:<22} {roi:<28} {:>8} {:>13} {:>14}", f[0], f[1], f[2]);
        }
    }
    if args.get(1).is_none() {
        for f in [&raw, &tif, &tif_z] {
            let _ = std::fs::remove_file(f);
        }
    }
}
