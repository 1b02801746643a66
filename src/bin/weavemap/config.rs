//! `weavemap.toml`: every option of every stage of `weavemap run` in one file.
//!
//! ```toml
//! [run]        # preset (the embedded default without VOLUME), roi
//! [input]      # how VOLUME is read: raw layout, voxel size
//! [synth]      # one table per stage; its keys are the stage command's long options
//! [lattice]
//! [cell]
//! [register]
//! [segment]
//! [transport]
//! [export]
//! ```
//!
//! A key is the stage subcommand's option without its dashes (`element-size = "16,16,16"` is
//! `weavemap register --element-size 16,16,16`), so the file and `weavemap <stage> --help` say the
//! same thing. Values: a switch takes `true`/`false`, a list an array or a comma-separated string,
//! anything else a number or a string. Every key is checked by the stage's own option parser before
//! any work starts; an unknown key, a wrong type or an out-of-range value is an error naming the
//! file, the line, the table and the key. `weavemap config --print-default` writes the file with
//! every key, its help and its default.
//!
//! Precedence: the defaults, then the file, then the command line (`--preset`, `--roi`,
//! `--<stage>-args`); a later value of an option replaces an earlier one.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use clap::{ArgAction, Args as ClapArgs, CommandFactory, FromArgMatches, Parser};

use crate::input::VolumeArgs;
use crate::{cell, export, lattice, register, segment, synth, transport};

/// The stages of `weavemap run`, in their order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stage {
    Synth,
    Lattice,
    Cell,
    Register,
    Segment,
    Transport,
    Export,
}

impl Stage {
    pub const ALL: [Stage; 7] =
        [Stage::Synth, Stage::Lattice, Stage::Cell, Stage::Register, Stage::Segment, Stage::Transport, Stage::Export];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Synth => "synth",
            Stage::Lattice => "lattice",
            Stage::Cell => "cell",
            Stage::Register => "register",
            Stage::Segment => "segment",
            Stage::Transport => "transport",
            Stage::Export => "export",
        }
    }

    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The stage subcommand's option parser.
    fn command(self) -> clap::Command {
        match self {
            Stage::Synth => StageArgs::<synth::Args>::command(),
            Stage::Lattice => StageArgs::<lattice::Args>::command(),
            Stage::Cell => StageArgs::<cell::Args>::command(),
            Stage::Register => StageArgs::<register::Args>::command(),
            Stage::Segment => StageArgs::<segment::Args>::command(),
            Stage::Transport => StageArgs::<transport::Args>::command(),
            Stage::Export => StageArgs::<export::Args>::command(),
        }
    }

    /// Options `run` sets itself (the folders, the files handed from stage to stage, the preset
    /// and the ROI of `[run]`, the volume options of `[input]`): not keys of the stage's table.
    fn fixed(self) -> Vec<String> {
        let mut fixed: Vec<String> = ["out", "help", "version"].map(String::from).to_vec();
        match self {
            Stage::Synth => fixed.extend(["preset", "print_config"].map(String::from)),
            Stage::Lattice => fixed.push("json".into()),
            Stage::Cell => fixed.push("lattice".into()),
            _ => {}
        }
        if matches!(self, Stage::Lattice | Stage::Cell | Stage::Register) {
            fixed.extend(volume_option_ids());
        }
        fixed
    }

    /// Sample words for the stage's positional inputs, so one option can be checked alone.
    fn sample_positionals(self) -> Vec<String> {
        let n = self.command().get_positionals().count();
        let mut words: Vec<String> = (0..n).map(|i| format!("INPUT{i}")).collect();
        words.extend(["--out".to_string(), "OUT".to_string()]);
        if self == Stage::Cell {
            words.extend(["--lattice".to_string(), "LATTICE".to_string()]);
        }
        words
    }
}

/// A stage's options parsed from an argument list, as its subcommand would parse them. A later
/// occurrence of an option replaces an earlier one (the command line over the file).
#[derive(Debug, Parser)]
#[command(no_binary_name = true, args_override_self = true)]
pub struct StageArgs<T: ClapArgs> {
    #[command(flatten)]
    pub inner: T,
}

/// The ids of the volume-reading options (`input::VolumeArgs`).
fn volume_option_ids() -> Vec<String> {
    VolumeArgs::augment_args(clap::Command::new("input")).get_arguments().map(|a| a.get_id().to_string()).collect()
}

/// The keys of `[input]`: the volume options except the ROI (a key of `[run]`).
fn input_arguments() -> Vec<clap::Arg> {
    VolumeArgs::augment_args(clap::Command::new("input"))
        .get_arguments()
        .filter(|a| a.get_id() != "roi")
        .cloned()
        .collect()
}

/// The options of `stage` a user sets in its table.
fn configurable(stage: Stage) -> Vec<clap::Arg> {
    let fixed = stage.fixed();
    stage
        .command()
        .get_arguments()
        .filter(|a| !a.is_positional() && a.get_long().is_some() && !fixed.iter().any(|f| f == a.get_id().as_str()))
        .cloned()
        .collect()
}

/// A stage parsed: the typed arguments, the words they came from and every option's value.
pub struct Parsed<T> {
    pub args: T,
    /// The options beyond the fixed ones, as command-line words (what the file and the command
    /// line set).
    pub words: Vec<String>,
    /// Every configurable option with the value in force (defaults included), for the record.
    pub options: BTreeMap<String, serde_json::Value>,
    /// Every argument of the stage (inputs, outputs, options) with its value in force, one word
    /// each: the same for the same stage however its options were spelled.
    pub key: Vec<String>,
}

/// Parses a stage's argument list (`fixed` then `words`) as its subcommand would.
pub fn parse_stage<T: ClapArgs + FromArgMatches>(
    stage: Stage,
    fixed: &[String],
    words: &[String],
) -> Result<Parsed<T>> {
    let argv: Vec<&String> = fixed.iter().chain(words).collect();
    let matches = stage
        .command()
        .try_get_matches_from(argv)
        .map_err(|e| anyhow!("bad options for the {} stage: {}", stage.name(), first_line(&e.render().to_string())))?;
    let args = T::from_arg_matches(&matches).map_err(|e| anyhow!("bad options for the {} stage: {e}", stage.name()))?;
    let mut options = BTreeMap::new();
    for arg in configurable(stage) {
        let id = arg.get_id().as_str();
        let value = match matches.get_raw(id) {
            Some(raw) => {
                let v: Vec<String> = raw.map(|s| s.to_string_lossy().into_owned()).collect();
                if is_switch(&arg) {
                    serde_json::Value::Bool(v.first().is_some_and(|s| s == "true"))
                } else if v.len() == 1 {
                    serde_json::Value::String(v[0].clone())
                } else {
                    serde_json::Value::from(v)
                }
            }
            None => serde_json::Value::Null,
        };
        options.insert(arg.get_long().unwrap_or(id).to_string(), value);
    }
    let key = stage
        .command()
        .get_arguments()
        .filter_map(|arg| {
            let id = arg.get_id().as_str();
            let raw: Vec<String> = matches.get_raw(id)?.map(|s| s.to_string_lossy().into_owned()).collect();
            Some(format!("{id}={}", raw.join(",")))
        })
        .collect();
    Ok(Parsed { args, words: words.to_vec(), options, key })
}

fn first_line(s: &str) -> String {
    s.lines().find(|l| !l.trim().is_empty()).unwrap_or("").trim_start_matches("error: ").to_string()
}

fn is_switch(arg: &clap::Arg) -> bool {
    matches!(arg.get_action(), ArgAction::SetTrue | ArgAction::SetFalse)
}

/// The contents of a configuration file, as command-line words per table.
#[derive(Debug, Default, Clone)]
pub struct Config {
    /// `[run] preset`.
    pub preset: Option<String>,
    /// `[run] roi`.
    pub roi: Option<String>,
    /// `[input]`, as volume options.
    pub input: Vec<String>,
    /// One entry per stage table.
    pub stages: BTreeMap<Stage, Vec<String>>,
}

impl Config {
    /// The words of a stage's table (none when the file has no such table).
    pub fn words(&self, stage: Stage) -> Vec<String> {
        self.stages.get(&stage).cloned().unwrap_or_default()
    }

    /// Reads and checks `path`: every key is known and its value accepted by the stage's parser.
    pub fn read(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Config::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<Config> {
        let file = path.display();
        let spanned = toml::de::DeTable::parse(text).map_err(|e| anyhow!("{file}: not valid TOML: {e}"))?;
        let line_of = |offset: usize| text[..offset.min(text.len())].matches('\n').count() + 1;
        let mut config = Config::default();
        for (table_key, table_value) in spanned.get_ref().iter() {
            let table_name: &str = table_key.get_ref();
            let at = |span: std::ops::Range<usize>| format!("{file}:{}", line_of(span.start));
            let toml::de::DeValue::Table(table) = table_value.get_ref() else {
                bail!(
                    "{}: `{table_name}` is not a table; the file holds the tables [run], [input], {}",
                    at(table_key.span()),
                    Stage::ALL.map(|s| format!("[{}]", s.name())).join(", ")
                );
            };
            let (stage, arguments): (Option<Stage>, Vec<clap::Arg>) = match table_name {
                "run" => (None, Vec::new()),
                "input" => (None, input_arguments()),
                name => match Stage::from_name(name) {
                    Some(stage) => (Some(stage), configurable(stage)),
                    None => bail!(
                        "{}: unknown table [{name}]; the file holds the tables [run], [input], {}",
                        at(table_key.span()),
                        Stage::ALL.map(|s| format!("[{}]", s.name())).join(", ")
                    ),
                },
            };
            for (key, value) in table.iter() {
                let key_name: &str = key.get_ref();
                let here = at(key.span());
                if table_name == "run" {
                    let toml::de::DeValue::String(s) = value.get_ref() else {
                        bail!("{here}: [run] {key_name} must be a string");
                    };
                    match key_name {
                        "preset" => config.preset = Some(s.to_string()),
                        "roi" => config.roi = Some(s.to_string()),
                        _ => bail!("{here}: unknown key `{key_name}` in [run]; its keys are: preset, roi"),
                    }
                    continue;
                }
                let Some(arg) = arguments.iter().find(|a| a.get_long() == Some(key_name)) else {
                    let known: Vec<&str> = arguments.iter().filter_map(|a| a.get_long()).collect();
                    let hint = known
                        .iter()
                        .find(|k| k.replace('-', "_") == key_name.replace('-', "_"))
                        .map(|k| format!(" (did you mean `{k}`?)"))
                        .unwrap_or_default();
                    bail!(
                        "{here}: unknown key `{key_name}` in [{table_name}]{hint}; its keys are: {}",
                        known.join(", ")
                    );
                };
                let words = words_of(arg, value.get_ref())
                    .map_err(|why| anyhow!("{here}: [{table_name}] {key_name}: {why}"))?;
                // The stage's own parser judges the value (range, form), with the key's line.
                let check_stages: Vec<Stage> = match stage {
                    Some(s) => vec![s],
                    None => vec![Stage::Lattice],
                };
                for s in check_stages {
                    let fixed = s.sample_positionals();
                    if let Err(e) = s.command().try_get_matches_from(fixed.iter().chain(&words)) {
                        bail!("{here}: [{table_name}] {key_name}: {}", first_line(&e.render().to_string()));
                    }
                }
                match stage {
                    Some(s) => config.stages.entry(s).or_default().extend(words),
                    None => config.input.extend(words),
                }
            }
        }
        Ok(config)
    }
}

/// `earlier` then `later` option words, an option of `later` replacing every occurrence of the
/// same option in `earlier` (the command line over the file; for list options too, which clap
/// would otherwise append to).
pub fn merged(earlier: &[String], later: &[String]) -> Vec<String> {
    fn groups(words: &[String]) -> Vec<(String, Vec<String>)> {
        let mut out: Vec<(String, Vec<String>)> = Vec::new();
        for w in words {
            match w.strip_prefix("--") {
                Some(opt) => out.push((opt.split('=').next().unwrap_or(opt).to_string(), vec![w.clone()])),
                None => match out.last_mut() {
                    Some(last) => last.1.push(w.clone()),
                    None => out.push((String::new(), vec![w.clone()])),
                },
            }
        }
        out
    }
    let later_groups = groups(later);
    let later_keys: Vec<String> = later_groups.iter().map(|(k, _)| k.clone()).collect();
    groups(earlier)
        .into_iter()
        .filter(|(key, _)| key.is_empty() || !later_keys.contains(key))
        .chain(later_groups)
        .flat_map(|(_, w)| w)
        .collect()
}

/// The command-line words of one key's value.
fn words_of(arg: &clap::Arg, value: &toml::de::DeValue) -> Result<Vec<String>, String> {
    use toml::de::DeValue as V;
    let long = arg.get_long().unwrap_or_default();
    if is_switch(arg) {
        return match value {
            V::Boolean(true) => Ok(vec![format!("--{long}")]),
            V::Boolean(false) => Ok(Vec::new()),
            _ => Err("a switch: true or false".into()),
        };
    }
    let scalar = |v: &V| -> Result<String, String> {
        match v {
            V::String(s) => Ok(s.to_string()),
            V::Integer(i) => Ok(i.as_str().replace('_', "")),
            V::Float(f) => Ok(f.as_str().replace('_', "")),
            V::Boolean(b) => Ok(b.to_string()),
            _ => Err("expects a number, a string or an array of them".into()),
        }
    };
    let text = match value {
        V::Array(items) => items.iter().map(|i| scalar(i.get_ref())).collect::<Result<Vec<_>, _>>()?.join(","),
        V::Table(_) => return Err("expects a value, not a table".into()),
        v => scalar(v)?,
    };
    // `--key=value`, so a value that starts with a dash is not read as an option.
    Ok(vec![format!("--{long}={text}")])
}

/// `weavemap config --print-default`.
#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Print a commented configuration with every option of every stage and its default.
    #[arg(long)]
    pub print_default: bool,
    /// Check a configuration file (every key and value) and say what it sets.
    #[arg(long, value_name = "FILE", conflicts_with = "print_default")]
    pub check: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    if args.print_default {
        print!("{}", default_toml());
        return Ok(());
    }
    if let Some(path) = args.check {
        let config = Config::read(&path)?;
        println!("{}: valid", path.display());
        for (stage, words) in &config.stages {
            println!("[{}] {}", stage.name(), words.join(" "));
        }
        if !config.input.is_empty() {
            println!("[input] {}", config.input.join(" "));
        }
        return Ok(());
    }
    bail!("nothing to do: give --print-default or --check FILE")
}

/// Values `run` uses where the stage command's default differs: (stage, key, value, why).
const RUN_DEFAULTS: [(Stage, &str, &str, &str); 2] = [
    (Stage::Register, "phase-mask", "\"dark\"", "run's default (the register command's is none)"),
    (
        Stage::Cell,
        "average",
        "",
        "when not set, run averages min(8, whole cells in the region) cells (the cell command's default is 1)",
    ),
];

/// The commented configuration with every key and its default.
pub fn default_toml() -> String {
    let mut out = String::new();
    let _ =
        writeln!(out, "# weavemap {} configuration: `weavemap run [VOLUME] --config FILE`.", env!("CARGO_PKG_VERSION"));
    let _ = writeln!(out, "# Every option of every stage with its default; a key is the stage command's option");
    let _ = writeln!(out, "# (`weavemap <stage> --help`). Commented keys have no default. Command-line options win.");
    let _ =
        writeln!(out, "\n[run]\n# Synthetic preset used without VOLUME: tiny, demo, paper, hard or near-symmetric.");
    let _ = writeln!(
        out,
        "preset = \"demo\"\n# Region of interest of VOLUME, half-open voxel ranges.\n# roi = \"x0:x1,y0:y1,z0:z1\""
    );
    let _ =
        writeln!(out, "\n[input]\n# How VOLUME is read (raw files, voxel size); used by every stage that reads it.");
    for arg in input_arguments() {
        write_key(&mut out, &arg, None);
    }
    for stage in Stage::ALL {
        let about = crate::stage_about(stage.name());
        let _ = writeln!(out, "\n[{}]\n# {about}", stage.name());
        for arg in configurable(stage) {
            let special = RUN_DEFAULTS.iter().find(|(s, k, _, _)| *s == stage && Some(*k) == arg.get_long());
            write_key(&mut out, &arg, special.map(|(_, _, v, why)| (*v, *why)));
        }
    }
    out
}

fn write_key(out: &mut String, arg: &clap::Arg, special: Option<(&str, &str)>) {
    let long = arg.get_long().unwrap_or_default();
    let help = arg.get_long_help().or(arg.get_help()).map(|h| h.to_string()).unwrap_or_default();
    for line in wrap(&help, 100) {
        let _ = writeln!(out, "# {line}");
    }
    if let Some((value, why)) = special {
        let _ = writeln!(out, "# ({why})");
        if value.is_empty() {
            let _ = writeln!(out, "# {long} = 8");
        } else {
            let _ = writeln!(out, "{long} = {value}");
        }
        return;
    }
    if is_switch(arg) {
        let _ = writeln!(out, "{long} = false");
        return;
    }
    let defaults: Vec<String> = arg.get_default_values().iter().map(|v| v.to_string_lossy().into_owned()).collect();
    let possible: Vec<String> = arg.get_possible_values().iter().map(|p| p.get_name().to_string()).collect();
    if !possible.is_empty() {
        let _ = writeln!(out, "# one of: {}", possible.join(", "));
    }
    let value_name = arg.get_value_names().map(|v| v.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(" "));
    match defaults.len() {
        0 => {
            let _ = writeln!(out, "# {long} = \"{}\"", value_name.unwrap_or_else(|| "VALUE".into()));
        }
        1 => {
            let _ = writeln!(out, "{long} = {}", toml_scalar(&defaults[0]));
        }
        _ => {
            let items: Vec<String> = defaults.iter().map(|d| toml_scalar(d)).collect();
            let _ = writeln!(out, "{long} = [{}]", items.join(", "));
        }
    }
}

/// A default as TOML: a number stays a number, anything else is a quoted string.
fn toml_scalar(s: &str) -> String {
    let numeric = s.parse::<f64>().is_ok_and(|v| v.is_finite()) && !s.contains(['_', 'x', 'X']) && !s.starts_with('+');
    if numeric && (s.contains(['.', 'e', 'E']) || s.parse::<i64>().is_ok()) {
        return s.to_string();
    }
    format!("{s:?}")
}

fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    for paragraph in text.lines() {
        let mut line = String::new();
        for word in paragraph.split_whitespace() {
            if !line.is_empty() && line.len() + 1 + word.len() > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.push_str(word);
        }
        lines.push(line);
    }
    while lines.last().is_some_and(String::is_empty) {
        lines.pop();
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config> {
        Config::parse(text, Path::new("w.toml"))
    }

    #[test]
    fn default_file_parses_to_the_defaults() {
        let text = default_toml();
        let config = parse(&text).expect("the default file is valid");
        // Every stage's defaults, as words, parse to the same values as no words at all.
        for stage in Stage::ALL {
            let fixed = stage.sample_positionals();
            let with = stage.command().try_get_matches_from(fixed.iter().chain(&config.words(stage))).unwrap();
            let without = stage.command().try_get_matches_from(&fixed).unwrap();
            for arg in configurable(stage) {
                let id = arg.get_id().as_str();
                let raw = |m: &clap::ArgMatches| {
                    m.get_raw(id).map(|r| r.map(|s| s.to_string_lossy().into_owned()).collect::<Vec<_>>())
                };
                if stage == Stage::Register && id == "phase_mask" {
                    assert_eq!(raw(&with), Some(vec!["dark".to_string()]));
                    continue;
                }
                assert_eq!(raw(&with), raw(&without), "[{}] {id}", stage.name());
            }
        }
        assert_eq!(config.preset.as_deref(), Some("demo"));
    }

    #[test]
    fn every_option_of_every_stage_is_in_the_default_file() {
        let text = default_toml();
        for stage in Stage::ALL {
            let table = text.split(&format!("\n[{}]\n", stage.name())).nth(1).expect("table present");
            let table = table.split("\n[").next().unwrap_or("");
            for arg in configurable(stage) {
                let key = arg.get_long().unwrap();
                assert!(
                    table.lines().any(|l| l.trim_start_matches("# ").starts_with(&format!("{key} = "))),
                    "[{}] {key} missing",
                    stage.name()
                );
            }
        }
    }

    #[test]
    fn unknown_keys_and_bad_values_name_the_line_and_key() {
        let e = parse("[register]\ntolerance = 0.02\nelement_size = 8\n").unwrap_err().to_string();
        assert!(e.contains("w.toml:3") && e.contains("element_size") && e.contains("element-size"), "{e}");
        let e = parse("[register]\n\npyramid = 3\n").unwrap_err().to_string();
        assert!(e.contains("w.toml:3") && e.contains("pyramid"), "{e}");
        let e = parse("[transport]\nsection-points = 2\n").unwrap_err().to_string();
        assert!(e.contains("w.toml:2") && e.contains("section-points"), "{e}");
        let e = parse("[registration]\nlengths = [50]\n").unwrap_err().to_string();
        assert!(e.contains("w.toml:1") && e.contains("[registration]"), "{e}");
        let e = parse("[transport]\ndisjoint = 1\n").unwrap_err().to_string();
        assert!(e.contains("disjoint") && e.contains("true or false"), "{e}");
        let e = parse("[register]\nout = \"x\"\n").unwrap_err().to_string();
        assert!(e.contains("unknown key `out`"), "{e}");
        let e = parse("[register\n").unwrap_err().to_string();
        assert!(e.contains("not valid TOML"), "{e}");
        let e = parse("[input]\nraw-offset = -4\n").unwrap_err().to_string();
        assert!(e.contains("w.toml:2") && e.contains("raw-offset"), "{e}");
    }

    #[test]
    fn values_become_the_stage_options() {
        let c = parse(
            "[run]\nroi = \"0:10,0:10,0:10\"\n[register]\nlengths = [200, 50]\nelement-size = \"8,8,12\"\n\
             no-grey-correction = true\ntranslation = \"-1,0,2\"\n[transport]\ndisjoint = false\n",
        )
        .unwrap();
        assert_eq!(c.roi.as_deref(), Some("0:10,0:10,0:10"));
        let fixed = Stage::Register.sample_positionals();
        let p: Parsed<register::Args> = parse_stage(Stage::Register, &fixed, &c.words(Stage::Register)).unwrap();
        assert_eq!(p.args.lengths, vec![200.0, 50.0]);
        assert_eq!(p.args.element_size, [8.0, 8.0, 12.0]);
        assert_eq!(p.args.translation, Some([-1.0, 0.0, 2.0]));
        assert!(p.args.no_grey_correction);
        assert!(c.words(Stage::Transport).is_empty());
        // The command line after the file wins.
        let words = merged(&c.words(Stage::Register), &["--lengths".into(), "100".into()]);
        let p: Parsed<register::Args> = parse_stage(Stage::Register, &fixed, &words).unwrap();
        assert_eq!(p.args.lengths, vec![100.0]);
        assert_eq!(p.options["lengths"], serde_json::json!("100"));
        assert_eq!(p.options["no-grey-correction"], serde_json::json!(true));
    }
}
