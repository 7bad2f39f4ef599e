//! `_core.branch_graph`: the branch table of [`crate::graph`] as a dict of numpy arrays.

use numpy::{IntoPyArray, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::compute;
use crate::graph;

fn widen(values: Vec<u32>) -> Vec<i64> {
    values.into_iter().map(i64::from).collect()
}

#[pyfunction]
#[pyo3(signature = (skeleton, mask = None, stable = None, squared = None))]
fn branch_graph<'py>(
    py: Python<'py>,
    skeleton: PyReadonlyArray2<'py, u8>,
    mask: Option<PyReadonlyArray2<'py, u8>>,
    stable: Option<PyReadonlyArray2<'py, u8>>,
    squared: Option<PyReadonlyArray1<'py, u32>>,
) -> PyResult<Bound<'py, PyDict>> {
    let skeleton = skeleton.as_array();
    let stable = stable.as_ref().map(|s| s.as_array());
    let squared = squared.as_ref().map(|s| s.as_slice()).transpose()?;
    let widths = match (squared, &mask) {
        (Some(squared), _) => Some(graph::WidthSource::Squared(squared)),
        (None, Some(mask)) => Some(graph::WidthSource::Mask(mask.as_array())),
        (None, None) => None,
    };
    // One pass per image: serial on the calling thread (a crew of helpers would only cost their
    // wake-ups).
    let t = compute(py, Some(1), || {
        graph::branch_graph(skeleton, widths, stable)
    })?;
    let out = PyDict::new(py);
    let ints = [
        ("skeleton_id", t.skeleton_id),
        ("node_id_src", t.node_id_src),
        ("node_id_dst", t.node_id_dst),
        ("image_coord_src_0", t.src_row),
        ("image_coord_src_1", t.src_col),
        ("image_coord_dst_0", t.dst_row),
        ("image_coord_dst_1", t.dst_col),
    ];
    for (name, values) in ints {
        out.set_item(name, widen(values).into_pyarray(py))?;
    }
    // One entry per path pixel: moved as it is (`BranchGraph.paths` widens it on demand).
    out.set_item("path_pixels", t.path_pixels.into_pyarray(py))?;
    let offsets: Vec<i64> = t.path_offsets.into_iter().map(|o| o as i64).collect();
    out.set_item("path_offsets", offsets.into_pyarray(py))?;
    let kinds: Vec<i64> = t.branch_type.into_iter().map(i64::from).collect();
    out.set_item("branch_type", kinds.into_pyarray(py))?;
    out.set_item("branch_distance", t.branch_distance.into_pyarray(py))?;
    out.set_item("euclidean_distance", t.euclidean_distance.into_pyarray(py))?;
    out.set_item("angle", t.angle.into_pyarray(py))?;
    if let Some(w) = t.widths {
        out.set_item("width_mean", w.mean.into_pyarray(py))?;
        out.set_item("width_min", w.min.into_pyarray(py))?;
        out.set_item("width_max", w.max.into_pyarray(py))?;
    }
    if let Some(fraction) = t.stable_fraction {
        out.set_item("stable_fraction", fraction.into_pyarray(py))?;
    }
    Ok(out)
}

pub(super) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(branch_graph, m)?)
}
