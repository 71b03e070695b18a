//! `pdfem._pdfem`: the compiled half of the Python package. It wraps the library's
//! [`pdfem::Case`] and hands results over as numpy arrays that own the run's own
//! buffers (no copy for the node fields). The Python half (`pdfem/__init__.py`) turns
//! the JSON texts into dicts and adds the friendly classes.

use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

pyo3::create_exception!(
    _pdfem,
    CaseError,
    PyValueError,
    "A case that cannot run: a key the schema does not know, a value of the wrong type, or \
     physics the model cannot represent. The message names the file, line, key and fix."
);
pyo3::create_exception!(
    _pdfem,
    RunFailed,
    PyRuntimeError,
    "A run that started and stopped early; the outputs so far are in the output folder."
);
pyo3::create_exception!(
    _pdfem,
    UnstableError,
    RunFailed,
    "A run that went unstable (energy balance, non-finite state); the message names the step and node."
);
pyo3::create_exception!(
    _pdfem,
    NotConvergedError,
    RunFailed,
    "A relaxation that hit its iteration cap; summary.json says \"converged\": false."
);
pyo3::create_exception!(
    _pdfem,
    CheckpointError,
    RunFailed,
    "A checkpoint that cannot be resumed from (another case, a damaged file)."
);

fn case_error(e: impl std::fmt::Display) -> PyErr {
    CaseError::new_err(e.to_string())
}

fn run_error(e: pdfem::RunError) -> PyErr {
    use pdfem::RunError as E;
    let m = e.to_string();
    match e {
        E::Input(_) => CaseError::new_err(m),
        E::Interrupted(..) | E::Stopped(_) | E::StoppedKept(..) => PyKeyboardInterrupt::new_err(m),
        E::Unstable(_) => UnstableError::new_err(m),
        E::NotConverged(..) => NotConvergedError::new_err(m),
        E::Checkpoint(_) => CheckpointError::new_err(m),
        E::Io(..) => PyOSError::new_err(m),
    }
}

/// How deep a case's values may nest. A case file's deepest value sits four levels
/// down (`[[crack]]` → a point list → a point → a coordinate); a dict or list that
/// contains itself would otherwise recurse until the interpreter's stack overflows.
const MAX_DEPTH: usize = 32;

/// A Python value as a TOML value: bool, int, float, str, list/tuple and dict, nested.
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    to_toml_at(v, key, 0)
}

fn to_toml_at(v: &Bound<'_, PyAny>, key: &str, depth: usize) -> PyResult<toml::Value> {
    if depth > MAX_DEPTH {
        let at = if key.is_empty() { "the case" } else { key };
        return Err(CaseError::new_err(format!(
            "{at}: values nested more than {MAX_DEPTH} deep (a dict or list that contains itself?); a case nests at most a few levels"
        )));
    }
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract()?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.cast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err(format!("{key}: table keys must be str")))?;
            let sub = if key.is_empty() {
                k.clone()
            } else {
                format!("{key}.{k}")
            };
            t.insert(k, to_toml_at(&x, &sub, depth + 1)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() || v.hasattr("tolist")? {
        // numpy arrays and scalars go through tolist(): plain ints and floats.
        let items = if v.hasattr("tolist")? {
            v.call_method0("tolist")?
        } else {
            v.clone()
        };
        if !(items.is_instance_of::<PyList>() || items.is_instance_of::<PyTuple>()) {
            return to_toml_at(&items, key, depth + 1);
        }
        let mut a = Vec::new();
        for (n, x) in items.try_iter()?.enumerate() {
            a.push(to_toml_at(&x?, &format!("{key}.{n}"), depth + 1)?);
        }
        return Ok(toml::Value::Array(a));
    }
    Err(PyTypeError::new_err(format!(
        "{key}: a {} cannot be written in a case file (use bool, int, float, str, list or dict)",
        v.get_type().name()?
    )))
}

/// A case: its TOML text and parsed form. See `pdfem.Case` for the documented class.
#[pyclass(name = "Case", module = "pdfem._pdfem")]
#[derive(Clone)]
struct PyCase {
    inner: pdfem::Case,
}

#[pymethods]
impl PyCase {
    #[staticmethod]
    fn from_file(path: PathBuf) -> PyResult<Self> {
        pdfem::Case::from_file(&path)
            .map(|inner| Self { inner })
            .map_err(case_error)
    }

    #[staticmethod]
    #[pyo3(signature = (text, label = "<string>"))]
    fn from_toml(text: &str, label: &str) -> PyResult<Self> {
        pdfem::Case::from_toml(text, label)
            .map(|inner| Self { inner })
            .map_err(case_error)
    }

    #[staticmethod]
    #[pyo3(signature = (d, label = "<dict>"))]
    fn from_dict(d: &Bound<'_, PyDict>, label: &str) -> PyResult<Self> {
        let root = to_toml(d.as_any(), "")?;
        let text = toml::to_string(&root).map_err(case_error)?;
        Self::from_toml(&text, label)
    }

    fn set(&mut self, key: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let v = to_toml(value, key)?;
        self.inner.set(key, v).map(|_| ()).map_err(case_error)
    }

    #[getter]
    fn text(&self) -> String {
        self.inner.text().to_string()
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.spec().name.clone()
    }

    #[getter]
    fn label(&self) -> String {
        self.inner.label().to_string()
    }

    /// The check report as JSON text.
    fn check_json(&self, py: Python<'_>) -> PyResult<String> {
        let case = self.inner.clone();
        py.detach(move || case.check())
            .map(|r| r.to_json_text())
            .map_err(case_error)
    }

    /// Runs into `out` (a temporary folder, removed after, when None) and returns a
    /// dict of the raw result.
    #[pyo3(signature = (out = None, threads = None, progress = true, overwrite = false, checkpoint_every = None))]
    fn run<'py>(
        &self,
        py: Python<'py>,
        out: Option<PathBuf>,
        threads: Option<usize>,
        progress: bool,
        overwrite: bool,
        checkpoint_every: Option<u64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (dir, temporary) = match out {
            Some(d) => (d, false),
            None => (scratch_dir()?, true),
        };
        let opts = pdfem::RunOptions {
            out: dir.clone(),
            quiet: !progress,
            overwrite,
            threads,
            checkpoint: checkpoint_every.map(pdfem::simulation::Checkpointing::Steps),
            ..Default::default()
        };
        let case = self.inner.clone();
        let outcome = run_watching_signals(py, move || case.run_with(opts))?;
        finish(py, outcome, dir, temporary)
    }
}

/// Runs `work` (a run or a resume) on a thread of its own with the GIL released, and
/// meanwhile, every 50 ms, lets Python run its signal handlers. A handler that raises
/// (a `KeyboardInterrupt`, or a `TimeoutError` from a SIGALRM handler, say) asks the
/// run to stop as SIGINT does (at the end of its step, with a checkpoint), and its
/// exception is what the call raises once the run has stopped, with the run's own
/// message as its cause. A panic in the run becomes `RunFailed`, never a crash.
fn run_watching_signals<T: Send>(
    py: Python<'_>,
    work: impl FnOnce() -> Result<T, pdfem::RunError> + Send,
) -> PyResult<Result<T, pdfem::RunError>> {
    let (outcome, raised) = std::thread::scope(|scope| {
        let worker = scope.spawn(work);
        let mut raised: Option<PyErr> = None;
        loop {
            let finished = py.detach(|| {
                let until = std::time::Instant::now() + std::time::Duration::from_millis(50);
                while !worker.is_finished() && std::time::Instant::now() < until {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
                worker.is_finished()
            });
            if finished {
                break;
            }
            if raised.is_none() {
                raised = py.check_signals().err();
            }
            if raised.is_some() {
                // Again each round: a run that had not yet installed its handlers
                // clears requests left from before it.
                pdfem::signal::request();
            }
        }
        (worker.join(), raised)
    });
    let outcome = outcome.map_err(|panic| {
        let what = panic
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| panic.downcast_ref::<&str>().copied())
            .unwrap_or("(no message)");
        RunFailed::new_err(format!(
            "internal error (a panic in pdfem: {what}); the outputs so far are in the output folder; please report it"
        ))
    });
    match (raised, outcome) {
        // A Ctrl-C that Python's handler took: the run's own KeyboardInterrupt, which
        // says where its checkpoint is.
        (Some(e), Ok(Err(run))) if e.is_instance_of::<PyKeyboardInterrupt>(py) => {
            Err(run_error(run))
        }
        (Some(e), Ok(Err(run))) => {
            e.set_cause(py, Some(run_error(run)));
            Err(e)
        }
        (Some(e), _) => Err(e),
        (None, outcome) => outcome,
    }
}

/// A fresh folder under the system's temporary directory for a run without `out`.
fn scratch_dir() -> PyResult<PathBuf> {
    static N: AtomicU64 = AtomicU64::new(0);
    let d = std::env::temp_dir().join(format!(
        "pdfem-py-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).map_err(|e| PyOSError::new_err(format!("{}: {e}", d.display())))?;
    Ok(d)
}

fn finish<'py>(
    py: Python<'py>,
    outcome: Result<pdfem::RunResult, pdfem::RunError>,
    dir: PathBuf,
    temporary: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let r = match outcome {
        Ok(r) => r,
        Err(e) => {
            // An interrupted or failed run in a scratch folder keeps it: the checkpoint
            // and the outputs so far are what the message points at.
            let keep = matches!(
                e,
                pdfem::RunError::Interrupted(..)
                    | pdfem::RunError::Unstable(_)
                    | pdfem::RunError::NotConverged(..)
            );
            if temporary && !keep {
                let _ = std::fs::remove_dir_all(&dir);
            }
            return Err(run_error(e));
        }
    };
    if temporary {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let d = PyDict::new(py);
    d.set_item("summary_json", r.summary.to_json_text())?;
    let history = PyDict::new(py);
    for (c, name) in r.history.columns.iter().enumerate() {
        let col: Vec<f64> = r.history.rows.iter().map(|row| row[c]).collect();
        history.set_item(name, col.into_pyarray(py))?;
    }
    d.set_item("history", history)?;
    let units = PyDict::new(py);
    for name in &r.history.columns {
        units.set_item(name, pdfem::io::column_unit(name))?;
    }
    d.set_item("units", units)?;
    let f = r.nodes;
    let n = f.len();
    let dim = f.dim;
    let matrix = |v: Vec<f64>| {
        Array2::from_shape_vec((n, dim), v)
            .map_err(|e| PyRuntimeError::new_err(format!("node field shape: {e}")))
    };
    let nodes = PyDict::new(py);
    nodes.set_item("position", matrix(f.position)?.into_pyarray(py))?;
    nodes.set_item("kind", f.kind.into_pyarray(py))?;
    nodes.set_item("displacement", matrix(f.displacement)?.into_pyarray(py))?;
    nodes.set_item("max_stretch", f.max_stretch.into_pyarray(py))?;
    nodes.set_item("damage", f.damage.into_pyarray(py))?;
    d.set_item("nodes", nodes)?;
    d.set_item("out", (!temporary).then(|| dir.display().to_string()))?;
    Ok(d)
}

/// Continues an interrupted run in `dir`; returns the raw result dict.
#[pyfunction]
#[pyo3(signature = (dir, threads = None, progress = true, checkpoint_every = None))]
fn resume<'py>(
    py: Python<'py>,
    dir: PathBuf,
    threads: Option<usize>,
    progress: bool,
    checkpoint_every: Option<u64>,
) -> PyResult<Bound<'py, PyDict>> {
    let opts = pdfem::RunOptions {
        quiet: !progress,
        threads,
        checkpoint: checkpoint_every.map(pdfem::simulation::Checkpointing::Steps),
        ..Default::default()
    };
    let d = dir.clone();
    let outcome = run_watching_signals(py, move || pdfem::resume(d, opts))?;
    finish(py, outcome, dir, false)
}

#[pymodule]
fn _pdfem(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCase>()?;
    m.add_function(wrap_pyfunction!(resume, m)?)?;
    m.add("CaseError", m.py().get_type::<CaseError>())?;
    m.add("RunFailed", m.py().get_type::<RunFailed>())?;
    m.add("UnstableError", m.py().get_type::<UnstableError>())?;
    m.add("NotConvergedError", m.py().get_type::<NotConvergedError>())?;
    m.add("CheckpointError", m.py().get_type::<CheckpointError>())?;
    m.add("KIND_PD", pdfem::NodeFields::PD)?;
    m.add("KIND_FEM", pdfem::NodeFields::FEM)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
