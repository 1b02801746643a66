//! `weavemap report DIR` on a `weavemap run --preset tiny` folder, checked in headless Chromium
//! (Debian's `chromium`, installed by scripts/test.sh): the page loads, every figure the report
//! promises is there as an image that decodes, the page refers to nothing outside itself, and
//! its screenshot is not blank.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_weavemap")
}

/// The figures the page shows for a complete run, by id (`data-figure`).
const FIGURES: [&str; 24] = [
    "autocorrelation_z0",
    "autocorrelation_y0",
    "autocorrelation_x0",
    "cell_normal_a3",
    "cell_normal_a2",
    "cell_normal_a1",
    "segment_normal_a3",
    "segment_normal_a2",
    "segment_normal_a1",
    "mesh",
    "convergence",
    "f",
    "g",
    "corrected",
    "initial_difference",
    "residual",
    "field_u_x",
    "field_u_y",
    "field_u_z",
    "field_b",
    "field_c",
    "yarns_normal_y",
    "yarns_normal_x",
    "yarns_normal_z",
];

/// Chromium in headless mode with its own profile folder, bounded by `timeout`.
fn chromium(profile: &Path, args: &[String]) -> std::process::Output {
    let out = Command::new("timeout")
        .arg("120")
        .arg("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .output()
        .expect("cannot start chromium (apt-get install chromium; scripts/test.sh does)");
    assert!(out.status.success(), "chromium failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

/// The value of attribute `name` on the `<body>` of a dumped DOM.
fn body_attribute(dom: &str, name: &str) -> Option<usize> {
    let body = &dom[dom.find("<body")?..];
    let body = &body[..body.find('>')?];
    let key = format!("{name}=\"");
    let at = body.find(&key)? + key.len();
    body[at..].split('"').next()?.parse().ok()
}

fn dump_dom(profile: &Path, page: &Path) -> String {
    let out = chromium(profile, &["--dump-dom".into(), format!("file://{}", page.display())]);
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn report_of_a_tiny_run_loads_in_chromium_with_every_figure() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report_html_tiny");
    let _ = std::fs::remove_dir_all(&dir);
    let run = Command::new(bin()).args(["-q", "run", "--preset", "tiny", "--out"]).arg(&dir).output().unwrap();
    assert!(run.status.success(), "run failed: {}", String::from_utf8_lossy(&run.stderr));
    let page = dir.join("report.html");
    let _ = std::fs::remove_file(&page);
    let rep = Command::new(bin()).arg("report").arg(&dir).output().unwrap();
    assert!(rep.status.success(), "report failed: {}", String::from_utf8_lossy(&rep.stderr));
    let html = std::fs::read_to_string(&page).unwrap();

    // Self-contained: no network references, every picture a data URI, no section left out.
    assert!(!html.contains("http://") && !html.contains("https://"), "the page refers to the network");
    let srcs: Vec<&str> = html.split("src=\"").skip(1).collect();
    assert!(srcs.iter().all(|s| s.starts_with("data:image/png;base64,")), "a picture is not embedded");
    assert!(!html.contains("Not shown:"), "a section could not be drawn");
    // Every promised figure, plus the segment stage's pictures that exist, and nothing else.
    let ids: Vec<String> =
        html.split("data-figure=\"").skip(1).map(|s| s.split('"').next().unwrap().to_string()).collect();
    for id in FIGURES {
        assert!(ids.iter().any(|i| i == id), "figure `{id}` missing; found {ids:?}");
    }
    let stage_pictures = ["warp_heatmap", "weft_heatmap", "warp_yarns_3d", "weft_yarns_3d"]
        .iter()
        .filter(|n| dir.join("segment").join(format!("{n}.png")).exists())
        .count();
    assert!(stage_pictures >= 3, "the segment stage wrote its pictures");
    let expected = FIGURES.len() + stage_pictures;
    assert_eq!(ids.len(), expected, "{ids:?}");
    assert_eq!(srcs.len(), expected);

    // In the browser: the load script counts the images and the ones that failed to decode.
    let profile = tempfile::tempdir().unwrap();
    let dom = dump_dom(profile.path(), &page);
    assert_eq!(body_attribute(&dom, "data-images"), Some(expected), "the page's script ran after load");
    assert_eq!(body_attribute(&dom, "data-broken-images"), Some(0));
    // The same check sees a picture that does not decode.
    let broken = dir.join("report_broken.html");
    std::fs::write(&broken, html.replacen("data:image/png;base64,iVBOR", "data:image/png;base64,AAAAA", 1)).unwrap();
    assert_eq!(body_attribute(&dump_dom(profile.path(), &broken), "data-broken-images"), Some(1));

    // The screenshot is not blank: its grey levels vary.
    let shot = dir.join("report.png");
    chromium(
        profile.path(),
        &[
            format!("--screenshot={}", shot.display()),
            "--window-size=1400,2000".into(),
            format!("file://{}", page.display()),
        ],
    );
    let img = image::open(&shot).unwrap().to_luma8();
    let n = img.pixels().len() as f64;
    let mean = img.pixels().map(|p| p.0[0] as f64).sum::<f64>() / n;
    let var = img.pixels().map(|p| (p.0[0] as f64 - mean).powi(2)).sum::<f64>() / n;
    assert!(var > 100.0, "screenshot looks blank (grey variance {var:.1})");
}

#[test]
fn report_of_a_missing_folder_fails_naming_it() {
    let out = Command::new(bin()).args(["report", "/nonexistent/weavemap-run"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/weavemap-run"));
}
