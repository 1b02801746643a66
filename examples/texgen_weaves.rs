//! The cell stages on the TexGen-made weaves of `tests/data/texgen/` (see
//! `scripts/texgen_weaves.py`): per case the lattice found, the yarns found against TexGen's, the
//! centreline RMS (mean / worst) and the worst semi-axis error, as the table in BENCHMARKS.md.
//!
//! ```text
//! cargo build --release && cargo run --release --example texgen_weaves [-- CASE ...] [-- --segment-args "..."]
//! ```
//! `WEAVEMAP_SEGMENT_ARGS="--directions given"` passes options to `weavemap segment`;
//! `WEAVEMAP_TRUE_LATTICE=1` gives `cell` TexGen's lattice instead of the one `weavemap lattice`
//! finds, to look at the segmentation alone.

#[path = "../tests/common/texgen_case.rs"]
mod texgen_case;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let names = if args.is_empty() { texgen_case::case_names() } else { args };
    let extra = std::env::var("WEAVEMAP_SEGMENT_ARGS").unwrap_or_default();
    let extra: Vec<&str> = extra.split_whitespace().collect();
    println!("| case | lattice (volume ratio) | warps found/true | wefts found/true | centreline RMS mean / worst (voxel) | worst semi-axis error |");
    println!("|---|---|---|---|---|---|");
    for name in names {
        let dir = std::env::temp_dir().join(format!("weavemap_texgen_{name}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("a temporary folder");
        let source = if std::env::var_os("WEAVEMAP_TRUE_LATTICE").is_some() {
            texgen_case::LatticeSource::Truth
        } else {
            texgen_case::LatticeSource::Found
        };
        match texgen_case::run_cell_stages(&name, &dir, source, &extra) {
            Ok(found) => {
                let s = texgen_case::score(&name, &found);
                println!("{}  <!-- {:.1} s -->", s.row(), found.seconds);
                if std::env::var_os("VERBOSE").is_some() {
                    for y in &s.yarns {
                        eprintln!("{}", y.line(&name));
                    }
                }
            }
            Err(e) => println!("| {name} | failed: {} |", e.lines().last().unwrap_or("").replace('|', "/")),
        }
    }
}
