//! Progress reporting for long work. Bars are drawn on standard error only when it is a terminal
//! and the caller has not asked for quiet, so logs and CI output stay clean. A pipeline that runs
//! stage after stage shows one line per stage ([`stage_spinner`]) with the stage's own bars under
//! it: every bar joins one [`MultiProgress`], so they do not draw over each other.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

static QUIET: AtomicBool = AtomicBool::new(false);
static BARS: OnceLock<MultiProgress> = OnceLock::new();

/// Turns all progress bars off (`true`) or on.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

fn shown() -> bool {
    !QUIET.load(Ordering::Relaxed) && std::io::IsTerminal::is_terminal(&std::io::stderr())
}

fn add(pb: ProgressBar) -> ProgressBar {
    BARS.get_or_init(MultiProgress::new).add(pb)
}

/// A progress bar of `len` steps labelled `what`; hidden when quiet or not on a terminal.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if !shown() {
        return ProgressBar::hidden();
    }
    let pb = add(ProgressBar::new(len));
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// The line of one pipeline stage: `prefix` (e.g. `[4/7] register`), a spinner, the elapsed
/// time and a message; hidden when quiet or not on a terminal.
pub fn stage_spinner(prefix: &str) -> ProgressBar {
    if !shown() {
        return ProgressBar::hidden();
    }
    let pb = add(ProgressBar::new_spinner());
    pb.set_style(
        ProgressStyle::with_template("{prefix:.bold} {spinner} {elapsed:>4} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    pb.set_prefix(prefix.to_string());
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

/// Prints a line above the bars (or plainly when none is drawn).
pub fn println(line: &str) {
    match BARS.get() {
        Some(bars) if shown() => {
            let _ = bars.println(line);
        }
        _ => eprintln!("{line}"),
    }
}
