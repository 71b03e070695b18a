//! The library's entry point: a [`Case`] read from a file or a string, changed key by
//! key as `--set` does, checked and run, with a [`RunResult`] that holds the same
//! numbers as the files the run writes.
//!
//! ```no_run
//! # extern crate pdfem_core as pdfem;
//! let mut case = pdfem::Case::from_file("examples/dlsp.toml")?;
//! case.set("crack.0.angle_deg", 30.0)?;
//! let report = case.check()?;
//! println!("{} nodes, about {:.0} s", report.model.nodes, report.estimated_run_s);
//! let result = case.run("out/dlsp_30")?;
//! println!("{} bonds broke", result.summary.broken_bonds);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`Case`] keeps the case's TOML text beside its parsed form ([`CaseSpec`]): the text is
//! what the run saves as `case.toml` and hashes into its checkpoints, so that
//! `pdfem resume` (or [`resume`]) runs exactly the same case.

use crate::case::{self, CaseError, CaseSpec};
use crate::simulation::{self, CheckReport, RunError, RunOptions, RunResult};
use std::path::{Path, PathBuf};

/// A case ready to check and run: its TOML text and the parsed, schema-checked form.
///
/// A bar of 99 mm between its end nodes, coupled PD–FEM, stretched statically by
/// 10 µm: the coupling has no surface effect, so the field is the exact linear one.
///
/// ```
/// # extern crate pdfem_core as pdfem;
/// let text = r#"
/// name = "bar"
/// [model]
/// setting = "1d"
/// area = 1.0e-4
/// kernel = "constant"
/// [lattice]
/// spacing = 1.0e-3
/// horizon = 3.0
/// [material]
/// youngs_modulus = 2.0e11
/// density = 7850.0
/// [geometry]
/// body = { type = "box", min = [0.0], max = [0.1] }
/// [fem]
/// layer = 3.0
/// [sets]
/// left = { type = "box", min = [0.0], max = [0.001] }
/// right = { type = "box", min = [0.099], max = [0.1] }
/// [[bc]]
/// set = "left"
/// axis = "x"
/// kind = "displacement"
/// value = 0.0
/// [[bc]]
/// set = "right"
/// axis = "x"
/// kind = "displacement"
/// value = 1.0e-6
/// [solver]
/// type = "static"
/// "#;
/// let mut case = pdfem::Case::from_toml(text, "bar.toml")?;
/// case.set("bc.1.value", 1.0e-5)?; // as --set bc.1.value=1e-5
/// let out = std::env::temp_dir().join(format!("pdfem-doc-bar-{}", std::process::id()));
/// let r = case.run_with(pdfem::RunOptions { out: out.clone(), quiet: true, overwrite: true, ..Default::default() })?;
/// let nodes = &r.nodes;
/// for k in 0..nodes.len() {
///     let x = nodes.position[k];
///     let exact = 1.0e-5 * (x - 0.0005) / 0.099;
///     assert!((nodes.displacement[k] - exact).abs() <= 1e-9 * 1.0e-5);
/// }
/// # std::fs::remove_dir_all(&out)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct Case {
    spec: CaseSpec,
    text: String,
    label: String,
}

impl Case {
    /// Reads a case file. Errors carry the file, line, column and key.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, CaseError> {
        let path = path.as_ref();
        let (spec, text) = CaseSpec::read(path)?;
        Ok(Self {
            spec,
            text,
            label: path.display().to_string(),
        })
    }

    /// Parses a case from TOML text; `label` names it in error messages (a file name,
    /// or something like `"<string>"`).
    pub fn from_toml(text: &str, label: &str) -> Result<Self, CaseError> {
        Ok(Self {
            spec: CaseSpec::from_toml(text, label)?,
            text: text.to_string(),
            label: label.to_string(),
        })
    }

    /// Sets one key, as `--set key=value` does: `key` is a dotted path
    /// (`solver.safety`, `crack.0.angle_deg`, list entries by index). The case is
    /// re-read, so a key the schema does not know, or a value of the wrong type, is
    /// refused here with its name; a refused change leaves the case as it was.
    pub fn set(
        &mut self,
        key: &str,
        value: impl Into<toml::Value>,
    ) -> Result<&mut Self, CaseError> {
        let mut root: toml::Value = toml::from_str(&self.text).map_err(|e| CaseError {
            file: self.label.clone(),
            position: None,
            key: String::new(),
            message: e.message().to_string(),
            hint: String::new(),
        })?;
        case::set_value(&mut root, key, value.into(), &self.label)?;
        let (mut spec, text) = case::merge(&root, &self.label)?;
        spec.base_dir = self.spec.base_dir.take();
        self.spec = spec;
        self.text = text;
        Ok(self)
    }

    /// [`Case::set`] with the value written as on the command line: read as TOML
    /// (`2.5e-3`, `"constant"`, `[0, 1]`), or as a string if it is not TOML.
    pub fn set_str(&mut self, key: &str, raw: &str) -> Result<&mut Self, CaseError> {
        self.set(key, case::override_value(raw))
    }

    /// Sets every `key=value` of a list at once, as the command's `--set` flags do
    /// (values read as by [`Case::set_str`]); the first bad one is refused with its
    /// name and the case is left as it was.
    pub fn set_all(&mut self, sets: &[impl AsRef<str>]) -> Result<&mut Self, CaseError> {
        if sets.is_empty() {
            return Ok(self);
        }
        let sets: Vec<String> = sets.iter().map(|s| s.as_ref().to_string()).collect();
        let (mut spec, text) = case::apply_overrides_text(&self.text, &self.label, &sets)?;
        spec.base_dir = self.spec.base_dir.take();
        self.spec = spec;
        self.text = text;
        Ok(self)
    }

    /// The parsed case.
    pub fn spec(&self) -> &CaseSpec {
        &self.spec
    }

    /// The case's TOML text (with any changes merged in).
    pub fn text(&self) -> &str {
        &self.text
    }

    /// Where the case came from, as error messages name it.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// What `pdfem check` prints: the model's size, time step and estimated cost; the
    /// physics checks (a horizon below the spacing, a Poisson ratio bond-based PD cannot
    /// represent, …) run here, before any work.
    pub fn check(&self) -> Result<CheckReport, crate::InputError> {
        simulation::check(&self.spec)
    }

    /// Runs the case quietly (no progress bar) into the folder `out`, which must not
    /// hold an earlier run's outputs. See [`Case::run_with`] for the other options.
    pub fn run(&self, out: impl Into<PathBuf>) -> Result<RunResult, RunError> {
        self.run_with(RunOptions {
            out: out.into(),
            quiet: true,
            ..Default::default()
        })
    }

    /// Runs the case with `opts` (its `case_text` is set to this case's text). Ctrl-C,
    /// SIGTERM, SIGHUP, SIGQUIT and SIGUSR1 stop the run at the end of its step with a
    /// checkpoint, as in the command ([`RunError::Interrupted`]); the process's own
    /// handlers come back after. The output folder is locked for the run
    /// (`DIR/.pdfem.lock`): a second run into it, from another thread or process, is
    /// refused.
    pub fn run_with(&self, mut opts: RunOptions) -> Result<RunResult, RunError> {
        opts.case_text = self.text.clone();
        let _handlers = crate::signal::ScopedHandlers::install();
        simulation::run(&self.spec, &opts)
    }
}

/// Continues an interrupted run from `dir` (its `case.toml` and `checkpoint.bin`), as
/// `pdfem resume DIR` does; `opts.out` and `opts.resume` are set here.
pub fn resume(dir: impl Into<PathBuf>, mut opts: RunOptions) -> Result<RunResult, RunError> {
    let dir = dir.into();
    let mut case = Case::from_file(dir.join("case.toml"))
        .map_err(|e| RunError::Checkpoint(format!("{}: {e}", dir.display())))?;
    if let Ok(from) = std::fs::read_to_string(dir.join(crate::simulation::CASE_DIR_FILE)) {
        case.spec.base_dir = Some(PathBuf::from(from));
    }
    opts.out = dir;
    opts.resume = true;
    case.run_with(opts)
}

/// Runs `case` with `opts`: the same as [`Case::run_with`].
pub fn run(case: &Case, opts: RunOptions) -> Result<RunResult, RunError> {
    case.run_with(opts)
}
