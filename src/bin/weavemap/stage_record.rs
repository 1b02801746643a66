//! `stage.json`: what a stage of `weavemap run` was run with, so an unchanged stage is not redone.
//!
//! A stage is up to date when its record exists and names the same tool version, the same argument
//! words (its options and the paths it reads and writes), the same inputs (every file its argument
//! words name, a folder by every file in it: size and modification time), and its outputs (every
//! file of its folder) are still there with the sizes and times it left them. A stage that runs
//! rewrites its outputs, so every later stage reading them is redone in turn; a stage whose inputs
//! did not change is reused, so changing the registration redoes registration, transport and
//! export, and leaves the lattice, the cell and the segmentation as they are.
//!
//! The record is removed before a stage runs and written (atomically) only when it has succeeded:
//! a stage that failed or was interrupted is redone.

use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// A file as a stage saw it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileStamp {
    pub path: PathBuf,
    pub bytes: u64,
    /// Modification time, nanoseconds since 1970.
    pub modified_ns: u128,
}

impl FileStamp {
    pub fn of(path: &Path) -> Option<FileStamp> {
        let meta = std::fs::metadata(path).ok()?;
        let modified_ns = meta.modified().ok()?.duration_since(UNIX_EPOCH).ok()?.as_nanos();
        Some(FileStamp { path: path.to_path_buf(), bytes: meta.len(), modified_ns })
    }

    fn unchanged(&self) -> bool {
        FileStamp::of(&self.path).as_ref() == Some(self)
    }
}

/// The record of one finished stage.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageRecord {
    pub stage: String,
    pub weavemap_version: String,
    pub argv: Vec<String>,
    pub inputs: Vec<FileStamp>,
    pub outputs: Vec<FileStamp>,
    pub seconds: f64,
    pub peak_memory_bytes: Option<u64>,
}

/// What one stage reads and writes.
pub struct StageFiles {
    /// Where the record lives.
    pub record: PathBuf,
    /// The stage's outputs: a folder (every file in it) or single files.
    pub outputs: Outputs,
}

pub enum Outputs {
    Folder(PathBuf),
    Files(Vec<PathBuf>),
}

impl StageFiles {
    /// A stage writing into `folder`, recorded in `folder/stage.json`.
    pub fn folder(folder: &Path) -> StageFiles {
        StageFiles { record: folder.join("stage.json"), outputs: Outputs::Folder(folder.to_path_buf()) }
    }

    fn output_stamps(&self) -> Vec<FileStamp> {
        let files = match &self.outputs {
            Outputs::Folder(dir) => files_under(dir),
            Outputs::Files(files) => files.clone(),
        };
        files.iter().filter(|p| **p != self.record).filter_map(|p| FileStamp::of(p)).collect()
    }

    /// Every file the argument words name (a word, or the value of `--key=value`), a folder by
    /// every file under it; the stage's own outputs are not inputs.
    fn input_stamps(&self, argv: &[String]) -> Vec<FileStamp> {
        let own = match &self.outputs {
            Outputs::Folder(dir) => Some(dir.clone()),
            Outputs::Files(_) => None,
        };
        let mut files = Vec::new();
        for word in argv {
            let candidate = word.split_once('=').map_or(word.as_str(), |(_, v)| v);
            let path = Path::new(candidate);
            if candidate.is_empty() || !path.exists() || own.as_deref().is_some_and(|o| path.starts_with(o)) {
                continue;
            }
            if path.is_dir() {
                files.extend(files_under(path));
            } else {
                files.push(path.to_path_buf());
            }
        }
        files.sort();
        files.dedup();
        files.iter().filter_map(|p| FileStamp::of(p)).collect()
    }

    /// The record, when the stage with these words is up to date.
    pub fn up_to_date(&self, argv: &[String]) -> Option<StageRecord> {
        let text = std::fs::read_to_string(&self.record).ok()?;
        let record: StageRecord = serde_json::from_str(&text).ok()?;
        let fresh = record.weavemap_version == env!("CARGO_PKG_VERSION")
            && record.argv == argv
            && record.inputs == self.input_stamps(argv)
            && !record.outputs.is_empty()
            && record.outputs.iter().all(FileStamp::unchanged);
        fresh.then_some(record)
    }

    /// Forgets the record before the stage runs.
    pub fn invalidate(&self) -> Result<()> {
        match std::fs::remove_file(&self.record) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("cannot remove {}", self.record.display()))
            }
            _ => Ok(()),
        }
    }

    /// Writes the record of a stage that has just succeeded.
    pub fn write(
        &self,
        stage: &str,
        argv: &[String],
        seconds: f64,
        peak_memory_bytes: Option<u64>,
    ) -> Result<StageRecord> {
        let record = StageRecord {
            stage: stage.to_string(),
            weavemap_version: env!("CARGO_PKG_VERSION").to_string(),
            argv: argv.to_vec(),
            inputs: self.input_stamps(argv),
            outputs: self.output_stamps(),
            seconds,
            peak_memory_bytes,
        };
        let json = serde_json::to_string_pretty(&record)?;
        weavemap::atomic::write_bytes_atomic(&self.record, json.as_bytes())
            .with_context(|| format!("cannot write {}", self.record.display()))?;
        Ok(record)
    }
}

/// Every file under `dir`, sorted (none when it does not exist).
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        for entry in entries.flatten() {
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push(p);
            }
        }
    }
    files.sort();
    files
}

/// The peak resident memory of this process since the last [`reset_peak_memory`] (Linux: `VmHWM`
/// of `/proc/self/status`); `None` where the system does not say.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: u64 =
        status.lines().find_map(|l| l.strip_prefix("VmHWM:"))?.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// Starts a new peak-memory measurement (Linux: writing 5 to `/proc/self/clear_refs` resets
/// `VmHWM` to the current resident size). Where that is not possible the peak stays the process's
/// peak so far, an upper bound.
pub fn reset_peak_memory() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_holds_until_an_input_an_output_or_a_word_changes() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.txt");
        std::fs::write(&input, "a").unwrap();
        let out = dir.path().join("stage");
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("result.txt"), "r").unwrap();
        let files = StageFiles::folder(&out);
        let argv = vec![input.display().to_string(), "--out".into(), out.display().to_string(), "--k=1".into()];
        assert!(files.up_to_date(&argv).is_none(), "no record yet");
        let rec = files.write("s", &argv, 1.0, Some(10)).unwrap();
        assert_eq!(rec.inputs.len(), 1, "the stage's own folder is not an input");
        assert_eq!(rec.outputs.len(), 1, "the record is not an output");
        assert!(files.up_to_date(&argv).is_some());
        let other = [&argv[..3], &["--k=2".to_string()]].concat();
        assert!(files.up_to_date(&other).is_none(), "an option changed");
        // An input rewritten (another size) → redo.
        std::fs::write(&input, "ab").unwrap();
        assert!(files.up_to_date(&argv).is_none(), "an input changed");
        files.write("s", &argv, 1.0, None).unwrap();
        assert!(files.up_to_date(&argv).is_some());
        std::fs::remove_file(out.join("result.txt")).unwrap();
        assert!(files.up_to_date(&argv).is_none(), "an output is gone");
        files.invalidate().unwrap();
        assert!(!files.record.exists());
    }

    #[test]
    fn peak_memory_grows_with_an_allocation() {
        let Some(before) = peak_memory_bytes() else { return };
        reset_peak_memory();
        let v = vec![1u8; 64 << 20];
        std::hint::black_box(&v);
        let after = peak_memory_bytes().unwrap();
        assert!(after >= (64 << 20), "{before} → {after}");
    }
}
