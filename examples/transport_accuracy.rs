//! The accuracy of a `weavemap run` on a synthetic preset against the generator's truth:
//! yarns recovered, centreline RMS and label Dice (`weavemap::synth::score`).
//!
//! ```text
//! cargo run --release --example transport_accuracy -- RUN_DIR [RUN_DIR ...]
//! ```

use std::path::Path;

use weavemap::synth::score::score_transport;
use weavemap::volume::io::{read_volume, ReadOptions};

fn labels(path: &Path) -> ndarray::Array3<u16> {
    let v = read_volume(path, &ReadOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    v.into_f32().data.mapv(|x| x as u16)
}

fn main() {
    for dir in std::env::args().skip(1) {
        let dir = Path::new(&dir);
        let truth = weavemap::yarns::read_csv(&dir.join("synth/yarns.csv")).unwrap_or_else(|e| panic!("{e}"));
        let ours = weavemap::yarns::read_csv(&dir.join("transport/yarns.csv")).unwrap_or_else(|e| panic!("{e}"));
        let s = score_transport(
            &truth,
            &labels(&dir.join("synth/labels.tif")),
            &ours,
            &labels(&dir.join("transport/labels.tif")),
        );
        println!("{}: {}", dir.display(), serde_json::to_string(&s).unwrap_or_default());
        if std::env::var_os("VERBOSE").is_some() {
            for (t, m, d) in &s.per_yarn {
                let rms = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
                let line = &truth.iter().find(|l| l.yarn_id == *t).expect("truth").points;
                let (a, b) = (line[0], line[line.len() - 1]);
                let third = d.len() / 3;
                let part = |r: &[f64]| (r.iter().map(|v| v * v).sum::<f64>() / r.len().max(1) as f64).sqrt();
                println!(
                    "truth {t:4} -> {m:4}  rms {rms:.3}  thirds {:.3} {:.3} {:.3}  from ({:.0},{:.0},{:.0}) to ({:.0},{:.0},{:.0})",
                    part(&d[..third]), part(&d[third..2 * third]), part(&d[2 * third..]), a.x, a.y, a.z, b.x, b.y, b.z
                );
            }
        }
    }
}
