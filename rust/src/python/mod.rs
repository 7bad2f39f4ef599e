//! The PyO3 layer of `branchfilter._core`: it borrows numpy arrays, releases the GIL while the
//! kernels run, maps [`Error`] to Python exceptions and hands owned arrays back without copying.
//! Validation of Python-level types and values happens in `python/branchfilter`, before this.

use std::panic::{catch_unwind, AssertUnwindSafe};

mod graph;

use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};

use ndarray::Array2;

use crate::error::Error;
use crate::filter::{
    filter_mask_hinted, FilterParams, FilterStats, Hint, JunctionSource, Layers, OverlapRule,
};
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
            | Error::ShapeMismatch { .. } => value_error(err.to_string()),
        }
    }
}

/// `branchfilter.errors.BranchfilterValueError(message)` (a `ValueError`), or a plain
/// `ValueError` where the Python package is not importable (the core on its own).
fn value_error(message: String) -> PyErr {
    Python::attach(|py| {
        let class = py
            .import("branchfilter.errors")
            .and_then(|module| module.getattr("BranchfilterValueError"))
            .and_then(|class| Ok(class.cast_into::<PyType>()?));
        match class {
            Ok(class) => PyErr::from_type(class, message),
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

/// Parses the name of a choice option; the error lists the accepted names.
fn parse_choice<T: Copy>(
    option: &str,
    name: &str,
    named: &[(&'static str, T)],
    lookup: fn(&str) -> Option<T>,
) -> PyResult<T> {
    lookup(name).ok_or_else(|| {
        let known: Vec<_> = named.iter().map(|(n, _)| *n).collect();
        value_error(format!("{option} must be one of {known:?}, got {name:?}"))
    })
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

#[pyfunction]
#[pyo3(signature = (
    mask, min_area, junction_threshold, overlap_min_runs, overlap_radius, junction_box,
    min_spur_area, *, overlap_rule = "clearance", clearance = 30, clearance_spur_length = 20,
    junction_source = "pruned", max_hole_area = 0, clearance_width_percent = 0, junction_width_percent = 0,
    spur_width_percent = 0, layers = None, threads = None, stable_hint = None, hint_relief = 0
))]
#[allow(clippy::too_many_arguments)]
fn filter_mask<'py>(
    py: Python<'py>,
    mask: PyReadonlyArray2<'py, u8>,
    min_area: u32,
    junction_threshold: u32,
    overlap_min_runs: u32,
    overlap_radius: u32,
    junction_box: u32,
    min_spur_area: u32,
    overlap_rule: &str,
    clearance: u32,
    clearance_spur_length: u32,
    junction_source: &str,
    max_hole_area: u32,
    clearance_width_percent: u32,
    junction_width_percent: u32,
    spur_width_percent: u32,
    layers: Option<Vec<String>>,
    threads: Option<usize>,
    stable_hint: Option<PyReadonlyArray2<'py, u8>>,
    hint_relief: u32,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>, Bound<'py, PyDict>)> {
    let params = FilterParams {
        min_area,
        max_hole_area,
        junction_threshold,
        overlap_min_runs,
        overlap_radius,
        junction_box,
        min_spur_area,
        overlap_rule: parse_choice(
            "overlap_rule",
            overlap_rule,
            OverlapRule::NAMED,
            OverlapRule::named,
        )?,
        clearance,
        clearance_spur_length,
        junction_source: parse_choice(
            "junction_source",
            junction_source,
            JunctionSource::NAMED,
            JunctionSource::named,
        )?,
        clearance_width_percent,
        junction_width_percent,
        spur_width_percent,
    };
    let wanted = match layers {
        None => Layers::ALL,
        Some(names) => names.iter().try_fold(Layers::NONE, |set, name| {
            Layers::named(name).map(|l| set | l).ok_or_else(|| {
                let known: Vec<_> = Layers::NAMED.iter().map(|(n, _)| *n).collect();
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
    let runs: Bound<'py, PyArray1<i32>> = out.column_runs.into_pyarray(py);
    layers.set_item("column_runs", runs)?;
    let timings = PyDict::new(py);
    for (name, ms) in out.timings.named() {
        timings.set_item(name, ms)?;
    }
    Ok((layers, stats_dict(py, &out.stats)?, timings))
}

fn stats_dict<'py>(py: Python<'py>, s: &FilterStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("skeleton_length", s.skeleton_length)?;
    d.set_item("refined_length", s.refined_length)?;
    d.set_item("safe_ratio", s.safe_ratio)?;
    d.set_item("junction_pixels", s.junction_pixels)?;
    d.set_item("junction_count", s.junction_count)?;
    d.set_item("overlap_columns", s.overlap_columns)?;
    d.set_item("removed_overlap_area", s.removed_overlap_area)?;
    d.set_item("removed_area", s.removed_area)?;
    d.set_item("clearance_conflicts", s.clearance_conflicts)?;
    d.set_item("pruned_spurs", s.pruned_spurs)?;
    Ok(d)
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
    m.add_function(wrap_pyfunction!(skeletonize, m)?)?;
    m.add_function(wrap_pyfunction!(thin, m)?)?;
    m.add_function(wrap_pyfunction!(filter_mask, m)?)?;
    m.add_function(wrap_pyfunction!(default_threads, m)?)?;
    m.add_function(wrap_pyfunction!(branch_scene, m)?)?;
    m.add_function(wrap_pyfunction!(vessel_scene, m)?)?;
    m.add_function(wrap_pyfunction!(text_scene, m)?)?;
    graph::register(m)?;
    Ok(())
}
