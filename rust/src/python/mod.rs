//! The PyO3 layer of `branchfilter._core`: it borrows numpy arrays, releases the GIL while the
//! kernels run, maps [`Error`] to Python exceptions and hands owned arrays back without copying.
//! Validation of Python-level types and values happens in `python/branchfilter`, before this.

use std::panic::{catch_unwind, AssertUnwindSafe};

mod graph;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple, PyType};

use ndarray::Array2;

use crate::contract::{self, Kind, Value};
use crate::error::Error;
use crate::filter::{filter_mask_hinted, FilterParams, Hint, Layers, StageTimings, Stat};
use crate::image::buffers;
use crate::parallel;
use crate::synth;
use crate::thinning::{thin_with, Method};

impl From<Error> for PyErr {
    fn from(err: Error) -> PyErr {
        match err {
            Error::EmptyImage { .. }
            | Error::ImageTooLarge { .. }
            | Error::InvalidParameter { .. }
            | Error::ShapeMismatch { .. }
            | Error::LengthMismatch { .. } => value_error(err.to_string()),
            Error::UnknownParameter { .. } => {
                python_error("BranchfilterTypeError", err.to_string())
            }
        }
    }
}

/// `branchfilter.errors.BranchfilterValueError(message)` (a `ValueError`).
fn value_error(message: String) -> PyErr {
    python_error("BranchfilterValueError", message)
}

/// `branchfilter.errors.<class>(message)`, or the built-in `ValueError` or `TypeError` it
/// derives from where the Python package is not importable (the core on its own).
fn python_error(class: &str, message: String) -> PyErr {
    Python::attach(|py| {
        let found = py
            .import("branchfilter.errors")
            .and_then(|module| module.getattr(class))
            .and_then(|class| Ok(class.cast_into::<PyType>()?));
        match found {
            Ok(class) => PyErr::from_type(class, message),
            Err(_) if class == "BranchfilterTypeError" => PyTypeError::new_err(message),
            Err(_) => PyValueError::new_err(message),
        }
    })
}

/// Runs a kernel without the GIL on `threads` threads; a panic becomes a `RuntimeError`.
fn compute<T: Send>(
    py: Python<'_>,
    threads: Option<usize>,
    kernel: impl FnOnce() -> crate::Result<T> + Send,
) -> PyResult<T> {
    let threads = threads.unwrap_or_else(parallel::default_threads);
    let outcome = py.detach(|| catch_unwind(AssertUnwindSafe(|| parallel::run(threads, kernel))));
    match outcome {
        Ok(result) => Ok(result?),
        Err(_) => Err(PyRuntimeError::new_err(
            "branchfilter internal error (a Rust panic); please report it with the input that caused it",
        )),
    }
}

/// Parses a method name of `skeletonize` (`skeleton = true`) or `thin`.
fn parse_method(name: &str, skeleton: bool) -> PyResult<Method> {
    match (name, skeleton) {
        ("zhang", true) => Ok(Method::Zhang),
        ("opencv", true) => Ok(Method::OpenCvZhangSuen),
        ("guo-hall", false) => Ok(Method::GuoHall),
        ("opencv", false) => Ok(Method::OpenCvGuoHall),
        (other, true) => Err(value_error(format!(
            "skeletonize method must be 'zhang' or 'opencv', got {other:?}"
        ))),
        (other, false) => Err(value_error(format!(
            "thin method must be 'guo-hall' or 'opencv', got {other:?}"
        ))),
    }
}

#[pyfunction]
#[pyo3(signature = (image, method = "zhang", *, threads = None))]
fn skeletonize<'py>(
    py: Python<'py>,
    image: PyReadonlyArray2<'py, u8>,
    method: &str,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<bool>>> {
    let method = parse_method(method, true)?;
    let view = image.as_array();
    let out = compute(py, threads, || thin_with(view, method, None))?;
    Ok(out.into_pyarray(py))
}

#[pyfunction]
#[pyo3(signature = (image, max_num_iter = None, method = "guo-hall", *, threads = None))]
fn thin<'py>(
    py: Python<'py>,
    image: PyReadonlyArray2<'py, u8>,
    max_num_iter: Option<u32>,
    method: &str,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<bool>>> {
    let method = parse_method(method, false)?;
    let view = image.as_array();
    let out = compute(py, threads, || thin_with(view, method, max_num_iter))?;
    Ok(out.into_pyarray(py))
}

/// Owns a filter layer while numpy uses its memory (it is the numpy array's `base`). When
/// Python frees the array, the buffer goes back to the filter's image cache on that thread, so
/// the next frame reuses it without zeroing a fresh one.
#[pyclass(frozen, module = "branchfilter._core")]
struct LayerBuffer(Array2<bool>);

impl Drop for LayerBuffer {
    fn drop(&mut self) {
        buffers::give_back_array(std::mem::take(&mut self.0));
    }
}

fn layer_array(py: Python<'_>, layer: Array2<bool>) -> PyResult<Bound<'_, PyArray2<bool>>> {
    let owner = Bound::new(py, LayerBuffer(layer))?;
    // SAFETY: the numpy array holds `owner` as its base, and a frozen `LayerBuffer` never
    // moves or reallocates its array's data before it is dropped.
    Ok(unsafe { PyArray2::borrow_from_array(&owner.get().0, owner.clone().into_any()) })
}

/// A keyword argument of `filter_mask`, converted by its parameter's kind.
enum Given {
    Int(u32),
    Name(String),
}

/// The filter parameters given as keyword arguments; the others keep their defaults.
fn filter_params(params: Option<&Bound<'_, PyDict>>) -> PyResult<FilterParams> {
    let mut given = Vec::new();
    for (key, value) in params.into_iter().flatten() {
        let name: String = key.extract()?;
        let value = match contract::param(&name).map(|p| p.kind) {
            Some(Kind::Choice(_)) => Given::Name(value.extract()?),
            // An unknown name is reported by `from_values`.
            Some(Kind::Int { .. }) | None => Given::Int(value.extract()?),
        };
        given.push((name, value));
    }
    let values = given.iter().map(|(name, value)| {
        let value = match value {
            Given::Int(v) => Value::Int(*v),
            Given::Name(n) => Value::Name(n),
        };
        (name.as_str(), value)
    });
    Ok(FilterParams::from_values("default", values)?)
}

#[pyfunction]
#[pyo3(signature = (mask, *, layers = None, threads = None, stable_hint = None, hint_relief = 0, **params))]
fn filter_mask<'py>(
    py: Python<'py>,
    mask: PyReadonlyArray2<'py, u8>,
    layers: Option<Vec<String>>,
    threads: Option<usize>,
    stable_hint: Option<PyReadonlyArray2<'py, u8>>,
    hint_relief: u32,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyDict>)> {
    let params = filter_params(params)?;
    let wanted = match layers {
        None => Layers::ALL,
        Some(names) => names.iter().try_fold(Layers::NONE, |set, name| {
            Layers::named(name).map(|l| set | l).ok_or_else(|| {
                let known: Vec<_> = Layers::NAMED
                    .iter()
                    .chain(&Layers::OTHERS)
                    .map(|(n, _)| *n)
                    .collect();
                value_error(format!("unknown layer {name:?}; layers are {known:?}"))
            })
        })?,
    };
    let view = mask.as_array();
    let hint = stable_hint.as_ref().map(|stable| Hint {
        stable: stable.as_array(),
        relief: hint_relief,
    });
    let mut out = compute(py, threads, || {
        filter_mask_hinted(view, &params, wanted, hint)
    })?;
    let layers = PyDict::new(py);
    for (name, array) in out.take_layers() {
        layers.set_item(name, layer_array(py, array)?)?;
    }
    if let Some(squared) = out.skeleton_squared.take() {
        layers.set_item("skeleton_squared", squared.into_pyarray(py))?;
    }
    if let Some(points) = out.junction_points.take() {
        let flat = points.iter().flat_map(|p| p.map(i64::from)).collect();
        let points =
            Array2::from_shape_vec((points.len(), 2), flat).expect("two coordinates per point");
        layers.set_item("junction_points", points.into_pyarray(py))?;
    }
    let runs: Bound<'py, PyArray1<i32>> = out.column_runs.into_pyarray(py);
    layers.set_item("column_runs", runs)?;
    let timings = PyDict::new(py);
    for (name, ms) in out.timings.named() {
        timings.set_item(name, ms)?;
    }
    let stats = PyDict::new(py);
    for (name, stat) in out.stats.named() {
        match stat {
            Stat::Count(n) => stats.set_item(name, n)?,
            Stat::Ratio(r) => stats.set_item(name, r)?,
        }
    }
    Ok((layers, stats, timings))
}

/// The parameters given by keyword over the defaults, checked and with `junction_source`
/// `"auto"` resolved, as a dict of every parameter.
#[pyfunction]
#[pyo3(signature = (**params))]
fn resolve_params<'py>(
    py: Python<'py>,
    params: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let resolved = PyDict::new(py);
    for (name, value) in filter_params(params)?.values() {
        resolved.set_item(name, value_object(py, value)?)?;
    }
    Ok(resolved)
}

/// The contract's parameters as `(name, kind, default, bounds, doc, help)`: `kind` is `"int"`
/// (`bounds` is `(low, high)`) or `"choice"` (`bounds` holds the names, the default first).
fn params_table(py: Python<'_>) -> PyResult<Bound<'_, PyTuple>> {
    let rows = contract::PARAMS.iter().map(|p| {
        let (kind, bounds) = match p.kind {
            Kind::Int { low, high } => ("int", (low, high).into_pyobject(py)?),
            Kind::Choice(names) => ("choice", PyTuple::new(py, names)?),
        };
        (
            p.name,
            kind,
            value_object(py, p.default)?,
            bounds,
            p.doc,
            p.help,
        )
            .into_pyobject(py)
    });
    PyTuple::new(py, rows.collect::<PyResult<Vec<_>>>()?)
}

fn value_object<'py>(py: Python<'py>, value: Value<'_>) -> PyResult<Bound<'py, PyAny>> {
    match value {
        Value::Int(v) => Ok(v.into_pyobject(py)?.into_any()),
        Value::Name(n) => Ok(n.into_pyobject(py)?.into_any()),
    }
}

/// The presets as `{name: {parameter: value}}`.
fn presets_dict(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let presets = PyDict::new(py);
    for (name, values) in contract::PRESETS {
        let preset = PyDict::new(py);
        for &(param, value) in *values {
            preset.set_item(param, value_object(py, value)?)?;
        }
        presets.set_item(name, preset)?;
    }
    Ok(presets)
}

#[pyfunction]
#[pyo3(signature = (rows, cols, branches, foreground, seed = 0))]
fn branch_scene<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    branches: usize,
    foreground: f64,
    seed: u64,
) -> Bound<'py, PyArray2<u8>> {
    let scene = py.detach(|| synth::branch_scene(rows, cols, branches, foreground, seed));
    scene.into_pyarray(py)
}

#[pyfunction]
#[pyo3(signature = (rows, cols, seed = 0))]
fn vessel_scene(py: Python<'_>, rows: usize, cols: usize, seed: u64) -> Bound<'_, PyArray2<u8>> {
    py.detach(|| synth::vessel_scene(rows, cols, seed))
        .into_pyarray(py)
}

#[pyfunction]
#[pyo3(signature = (rows, cols, seed = 0))]
fn text_scene(py: Python<'_>, rows: usize, cols: usize, seed: u64) -> Bound<'_, PyArray2<u8>> {
    py.detach(|| synth::text_scene(rows, cols, seed))
        .into_pyarray(py)
}

/// The number of threads used when a call passes `threads=None`.
#[pyfunction]
fn default_threads() -> usize {
    parallel::default_threads()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("THREADS_ENV", parallel::THREADS_ENV)?;
    let py = m.py();
    m.add("PARAMS", params_table(py)?)?;
    m.add("PRESETS", presets_dict(py)?)?;
    m.add("STAT_NAMES", PyTuple::new(py, contract::STAT_NAMES)?)?;
    m.add(
        "LAYER_NAMES",
        PyTuple::new(py, Layers::NAMED.iter().map(|(n, _)| *n))?,
    )?;
    m.add(
        "BRANCH_LAYERS",
        PyTuple::new(
            py,
            Layers::NAMED
                .iter()
                .filter(|(_, l)| Layers::BRANCHES.contains(*l))
                .map(|(n, _)| *n)
                .collect::<Vec<_>>(),
        )?,
    )?;
    m.add("TIMING_NAMES", PyTuple::new(py, StageTimings::NAMES)?)?;
    m.add("TABLE5", PyTuple::new(py, synth::TABLE5)?)?;
    m.add("TABLE5_REPORTED", PyTuple::new(py, synth::TABLE5_REPORTED)?)?;
    m.add_function(wrap_pyfunction!(skeletonize, m)?)?;
    m.add_function(wrap_pyfunction!(thin, m)?)?;
    m.add_function(wrap_pyfunction!(filter_mask, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_params, m)?)?;
    m.add_function(wrap_pyfunction!(default_threads, m)?)?;
    m.add_function(wrap_pyfunction!(branch_scene, m)?)?;
    m.add_function(wrap_pyfunction!(vessel_scene, m)?)?;
    m.add_function(wrap_pyfunction!(text_scene, m)?)?;
    graph::register(m)?;
    Ok(())
}
