//! The lattice search on the TexGen-made weaves of `tests/data/texgen/`: per case the lattice
//! `find_lattice` takes with its defaults against TexGen's (each in the other's cell
//! coordinates), the share of the region's variance each leaves unexplained out of sample
//! (`lattice::periodic_prediction`, bins of 1 and of 0.5 voxel), and every candidate the choice by
//! prediction compared, in TexGen's cell coordinates, with whether it is right (the test of
//! `tests/common/texgen_case.rs`). The 25 strongest autocorrelation maxima follow each case.
//!
//! ```text
//! cargo run --release --example lattice_texgen [-- CASE ...]
//! RUST_LOG=weavemap::lattice=debug cargo run --release --example lattice_texgen   # every candidate
//! DUMP=/some/folder cargo run --release --example lattice_texgen   # also writes CASE.f32, [z][y][x]
//! ```

#[path = "../tests/common/texgen_case.rs"]
mod texgen_case;

use weavemap::lattice::periodic_prediction::{periodic_prediction, RegionSample, MAX_SAMPLES};
use weavemap::lattice::{find_lattice, Lattice, LatticeOptions};

fn main() {
    env_logger::Builder::from_default_env().format_timestamp(None).init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = if args.is_empty() { texgen_case::case_names() } else { args };
    for name in names {
        let truth = texgen_case::read_truth(&name);
        let grey = texgen_case::render_case(&name);
        let t = Lattice::new(truth.lattice.vectors, [0.0; 3]).unwrap();
        if let Some(dir) = std::env::var_os("DUMP") {
            let bytes: Vec<u8> = grey.iter().flat_map(|v| v.to_le_bytes()).collect();
            std::fs::write(std::path::Path::new(&dir).join(format!("{name}.f32")), bytes).unwrap();
        }
        println!("== {name}: truth {:?} volume {:.0}", truth.lattice.vectors, t.cell_volume());
        let fit = find_lattice(grey.view(), &LatticeOptions::default()).unwrap().fit;
        let found = fit.lattice().unwrap();
        println!(
            "found {:?} volume {:.0} ratio {:.2} tiling {:.3} heights {:.3?}",
            fit.vectors.map(|r| r.map(|v| (v * 10.0).round() / 10.0)),
            fit.cell_volume,
            fit.cell_volume / t.cell_volume(),
            fit.tiling_score,
            fit.heights
        );
        for i in 0..3 {
            let s = found.cell_from_voxel() * t.a(i);
            println!("  truth a{} in found cell coordinates {:.2?}", i + 1, s.as_slice());
        }
        for i in 0..3 {
            let s = t.cell_from_voxel() * found.a(i);
            println!("  found a{} in truth cell coordinates {:.2?}", i + 1, s.as_slice());
        }
        let sample = RegionSample::draw(grey.view(), MAX_SAMPLES).unwrap();
        let pt = periodic_prediction(&sample, &t.t(), 1.0).unwrap();
        let pf = periodic_prediction(&sample, &found.t(), 1.0).unwrap();
        let pt5 = periodic_prediction(&sample, &t.t(), 0.5).unwrap();
        let pf5 = periodic_prediction(&sample, &found.t(), 0.5).unwrap();
        println!(
            "  unexplained: truth {:.4}, found {:.4}; at bins of 0.5: truth {:.4}, found {:.4}; found right: {}",
            1.0 - pt.explained_variance,
            1.0 - pf.explained_variance,
            1.0 - pt5.explained_variance,
            1.0 - pf5.explained_variance,
            texgen_case::lattice_right(&name, &found)
        );
        if let Some(c) = &fit.choice {
            println!("  choice: {}", c.reason);
            for k in &c.compared {
                let l = Lattice::new(k.vectors, [0.0; 3]).unwrap();
                let half = periodic_prediction(&sample, &l.t(), 0.5).unwrap();
                let in_truth: Vec<[f64; 3]> = (0..3)
                    .map(|i| {
                        let s = t.cell_from_voxel() * l.a(i);
                        [s.x, s.y, s.z].map(|v| (v * 100.0).round() / 100.0)
                    })
                    .collect();
                println!(
                    "    {:?} vol {:.0} tiling {:.3} minh {:.3} u {:.4} u(0.5) {:.4} right {} {}",
                    in_truth,
                    k.cell_volume,
                    k.tiling_score,
                    k.min_basis_height,
                    k.unexplained,
                    1.0 - half.explained_variance,
                    texgen_case::lattice_right(&name, &l),
                    k.origin
                );
            }
        }
        for p in fit.peaks.iter().take(25) {
            println!(
                "    peak {:?} h {:.3} rel {:.2} s {:.2?} on {}",
                p.lag.map(|v| (v * 10.0).round() / 10.0),
                p.height,
                p.relative_height,
                p.cell_coordinates,
                p.on_lattice
            );
        }
    }
}
