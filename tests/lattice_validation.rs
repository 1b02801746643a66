//! A bad lattice is refused by every command that reads one (`cell` from lattice.json, `segment`
//! from cell.json's `lattice` block, `transport` from cell_yarns.json's lattice), at once, with a
//! message naming the file and the problem, and without writing anything; the generator's lattice
//! of the `tiny` preset is accepted by all three.

#[path = "common/transport_truth.rs"]
mod transport_truth;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use ndarray::Array3;
use serde_json::{json, Value};
use weavemap::mesh::structured_tet_mesh::StructuredTetMesh;
use weavemap::mesh::vtu::{write_vtu, DataArray};
use weavemap::synth::{Model, Preset, RenderOptions, SynthConfig, Truth};
use weavemap::volume::io::write_volume;
use weavemap::volume::{Volume, VolumeMeta};

/// Generous bound on a refusal (the check itself is constant time).
const PROMPT: Duration = Duration::from_secs(5);

fn weavemap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_weavemap")).args(args).output().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// The `tiny` preset's undeformed volume, its true lattice, the cell built from them, the true
/// yarns as a yarn model and a registration folder with `u = 0` over the region: every input the
/// three commands read, all accepted.
struct Fixture {
    dir: PathBuf,
    lattice: [[f64; 3]; 3],
}

impl Fixture {
    fn volume(&self) -> PathBuf {
        self.dir.join("f.tif")
    }
    fn cell_dir(&self) -> PathBuf {
        self.dir.join("cell")
    }
    fn model(&self) -> PathBuf {
        self.dir.join("cell_yarns.json")
    }
    fn registration(&self) -> PathBuf {
        self.dir.join("register")
    }
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("lattice_validation");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let model = Model::new(&SynthConfig::preset(Preset::Tiny)).unwrap();
        let vol = model.render(&RenderOptions::undeformed()).unwrap().image;
        let shape = vol.shape_xyz();
        write_volume(&dir.join("f.tif"), &vol).unwrap();
        std::fs::write(dir.join("lattice.json"), serde_json::to_string(&model.lattice).unwrap()).unwrap();
        let truth = Truth::new(&model);
        transport_truth::cell_model_of(&truth).write_json(&dir.join("cell_yarns.json")).unwrap();
        let reg = dir.join("register");
        std::fs::create_dir_all(&reg).unwrap();
        let mesh = StructuredTetMesh::over_volume(shape, [8.0; 3]).unwrap();
        let u = vec![0.0; 3 * mesh.n_nodes()];
        write_vtu(&reg.join("mesh.vtu"), &mesh, &[DataArray { name: "u", components: 3, values: &u }], &[]).unwrap();
        let residual = Array3::<f32>::zeros((shape[2], shape[1], shape[0]));
        write_volume(&reg.join("residual.tif"), &Volume { data: residual, meta: VolumeMeta::default() }).unwrap();
        let f = Fixture { dir, lattice: model.lattice.vectors };
        // The good lattice is accepted by the cell stage, whose folder the segment cases copy.
        let out = weavemap(&[
            "-q",
            "cell",
            s(&f.volume()),
            "--lattice",
            s(&f.dir.join("lattice.json")),
            "--out",
            s(&f.cell_dir()),
        ]);
        assert!(out.status.success(), "cell refused the true lattice: {}", String::from_utf8_lossy(&out.stderr));
        f
    })
}

/// A lattice the commands must refuse, as the JSON text of its `vectors`, and words the refusal
/// must hold.
struct Bad {
    name: &'static str,
    vectors: String,
    expect: &'static [&'static str],
}

fn bad_lattices(good: [[f64; 3]; 3]) -> Vec<Bad> {
    let text = |v: [[f64; 3]; 3]| serde_json::to_string(&v).unwrap();
    let [a1, a2, a3] = good;
    let scaled = |k: f64| good.map(|v| v.map(|c| k * c));
    let mut sliver = good;
    sliver[2] = [0, 1, 2].map(|i| a1[i] + 0.01 * a3[i]);
    let mut left = good;
    left[1] = a2.map(|c| -c);
    // The JSON token of a3's x, replaced by `null` or `NaN`.
    let a3x = serde_json::to_string(&a3[0]).unwrap();
    vec![
        Bad {
            name: "near-dependent",
            vectors: text(sliver),
            expect: &["a1 and a3 are nearly parallel", "at least 0.05"],
        },
        Bad { name: "tiny", vectors: text(scaled(0.05)), expect: &["less than the 2 voxels"] },
        Bad { name: "larger than the region", vectors: text(scaled(3.0)), expect: &["does not fit in the region"] },
        Bad { name: "left-handed", vectors: text(left), expect: &["left-handed"] },
        // JSON has no NaN: a program writing one writes `null` (serde_json) or the bare word.
        Bad { name: "NaN as null", vectors: text(good).replacen(&a3x, "null", 1), expect: &["null"] },
        Bad { name: "NaN literal", vectors: text(good).replacen(&a3x, "NaN", 1), expect: &["line"] },
    ]
}

/// Runs `args` (whose output folder is `out`), expecting a prompt refusal that names `file` and
/// holds `expect`, and no output folder.
fn refused(case: &Bad, stage: &str, args: &[&str], out: &Path, file: &Path) {
    let t0 = Instant::now();
    let o = weavemap(args);
    let elapsed = t0.elapsed();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stage} accepted the {} lattice", case.name);
    assert!(elapsed < PROMPT, "{stage} took {elapsed:?} to refuse the {} lattice", case.name);
    let name = file.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(name), "{stage}, {} lattice: the message does not name {name}: {err}", case.name);
    for e in case.expect {
        assert!(err.contains(e), "{stage}, {} lattice: no `{e}` in: {err}", case.name);
    }
    assert!(!out.exists(), "{stage} wrote {} for the {} lattice", out.display(), case.name);
    eprintln!("{stage:9} {:24} refused in {:5.0} ms: {}", case.name, elapsed.as_secs_f64() * 1e3, err.trim());
}

/// `json` with its `vectors` text replaced by `vectors` (the text, so that a `NaN` survives).
fn with_vectors(json: &Value, vectors: &str) -> String {
    let placeholder = "\"__VECTORS__\"";
    let mut v = json.clone();
    v["vectors"] = json!("__VECTORS__");
    serde_json::to_string_pretty(&v).unwrap().replace(placeholder, vectors)
}

#[test]
fn cell_refuses_each_bad_lattice_file_at_once() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let good = read_json(&f.dir.join("lattice.json"));
    for case in bad_lattices(f.lattice) {
        let lattice = tmp.path().join(format!("lattice_{}.json", case.name.replace(' ', "_")));
        std::fs::write(&lattice, with_vectors(&good, &case.vectors)).unwrap();
        let out = tmp.path().join("cell_out");
        refused(
            &case,
            "cell",
            &["-q", "cell", s(&f.volume()), "--lattice", s(&lattice), "--out", s(&out)],
            &out,
            &lattice,
        );
    }
}

#[test]
fn segment_refuses_each_bad_lattice_in_cell_json_at_once() {
    let f = fixture();
    let good = read_json(&f.cell_dir().join("cell.json"));
    for case in bad_lattices(f.lattice) {
        let tmp = tempfile::tempdir().unwrap();
        let cell_dir = tmp.path().join("cell");
        std::fs::create_dir_all(&cell_dir).unwrap();
        std::fs::copy(f.cell_dir().join("cell.tif"), cell_dir.join("cell.tif")).unwrap();
        let mut v = good.clone();
        v["lattice"] = json!("__LATTICE__");
        let lattice = with_vectors(&good["lattice"], &case.vectors);
        let text = serde_json::to_string_pretty(&v).unwrap().replace("\"__LATTICE__\"", &lattice);
        let cell_json = cell_dir.join("cell.json");
        std::fs::write(&cell_json, text).unwrap();
        let out = tmp.path().join("segment_out");
        refused(&case, "segment", &["-q", "segment", s(&cell_dir), "--out", s(&out)], &out, &cell_json);
    }
}

#[test]
fn transport_refuses_each_bad_lattice_of_the_yarn_model_at_once() {
    let f = fixture();
    let good = read_json(&f.model());
    for case in bad_lattices(f.lattice) {
        let tmp = tempfile::tempdir().unwrap();
        // The yarns' period vectors follow the lattice (Σ period_i a_i) wherever it is a lattice
        // of numbers, so that only the lattice is wrong.
        let mut v = good.clone();
        if let Ok(vectors) = serde_json::from_str::<[[f64; 3]; 3]>(&case.vectors) {
            for y in v["yarns"].as_array_mut().unwrap() {
                let p: [f64; 3] = serde_json::from_value(y["period"].clone()).unwrap();
                let pv = [0, 1, 2].map(|c| (0..3).map(|i| p[i] * vectors[i][c]).sum::<f64>());
                y["period_vector"] = json!(pv);
            }
        }
        v["lattice"] = json!("__LATTICE__");
        let lattice = with_vectors(&good["lattice"], &case.vectors);
        let text = serde_json::to_string_pretty(&v).unwrap().replace("\"__LATTICE__\"", &lattice);
        let model = tmp.path().join("cell_yarns.json");
        std::fs::write(&model, text).unwrap();
        let out = tmp.path().join("transport_out");
        refused(
            &case,
            "transport",
            &["-q", "transport", s(&model), s(&f.registration()), "--out", s(&out)],
            &out,
            &model,
        );
    }
}

#[test]
fn the_true_lattice_is_accepted_by_segment_and_transport() {
    let f = fixture();
    // The cell stage accepted it when the fixture was made; transport carries the true yarns
    // through u = 0.
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("transport");
    let o = weavemap(&["-q", "transport", s(&f.model()), s(&f.registration()), "--out", s(&out)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.join("transport.json").exists());
    // Segment gets past the lattice: its cell.json is the one `weavemap cell` wrote, and the
    // lattice there is the true one.
    let cell = read_json(&f.cell_dir().join("cell.json"));
    let l: weavemap::lattice::Lattice = serde_json::from_value(cell["lattice"].clone()).unwrap();
    assert_eq!(l.vectors, f.lattice);
    let shape: [usize; 3] = serde_json::from_value(cell["region_shape_xyz"].clone()).unwrap();
    l.validate(Some(shape)).unwrap();
}
