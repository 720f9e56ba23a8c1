//! `sfcomp._core`: the Rust half of the Python package. Two classes, both thin
//! over sfcomp-core (the package's Python modules wrap them for Gymnasium):
//!
//! - [`VecEnv`]: N robots of one kind with a feature set and task weights,
//!   stepped in one call on numpy arrays (reward `phi . w`, `phi` returned).
//! - [`Model`]: a blob, acting through the core's `Policy` on rows of
//!   observations, for every rule and for SAC blobs, exactly as `sfcomp act`.
//!
//! Every input is checked here: arrays must be C-contiguous `float32` of the
//! stated shape, and NaN or infinity is refused with the core's message (a
//! `ValueError` in Python), never a panic.
#![forbid(unsafe_code)]

mod model;
mod recycle;
mod vecenv;

use numpy::{PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use sfcomp_core::{EnvId, FeatureSet};

pub use model::Model;
pub use vecenv::VecEnv;

/// `s` cut to `n` characters, with `...` where it was cut (a value shown in a
/// message).
pub(crate) fn clip(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_string()
    } else {
        format!("{}...", s.chars().take(n).collect::<String>())
    }
}

pub(crate) fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

pub(crate) fn env_id(name: &str) -> PyResult<EnvId> {
    EnvId::from_name(&name.to_ascii_lowercase()).ok_or_else(|| {
        value_error(format!(
            "unknown robot `{name}` (expected pointmass2d, pointer2d or pointmass3d)"
        ))
    })
}

pub(crate) fn feature_set(name: &str) -> PyResult<FeatureSet> {
    FeatureSet::from_name(&name.to_ascii_lowercase()).ok_or_else(|| {
        value_error(format!(
            "unknown feature set `{name}` (expected simple, regular or augment)"
        ))
    })
}

/// Rows of a C-contiguous `float32` array with `cols` columns.
pub(crate) fn rows<'a>(
    what: &str,
    a: &'a PyReadonlyArray2<'_, f32>,
    cols: usize,
) -> PyResult<&'a [f32]> {
    let shape = a.shape();
    if shape[1] != cols {
        return Err(value_error(format!(
            "{what} has {} columns, expected {cols}",
            shape[1]
        )));
    }
    // `as_slice` also takes a Fortran-order array, whose values it would
    // hand out column by column: rows would be read transposed.
    if !a.is_c_contiguous() {
        return Err(value_error(format!("{what} must be C-contiguous")));
    }
    a.as_slice()
        .map_err(|_| value_error(format!("{what} must be C-contiguous")))
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_class::<Model>()?;
    m.add("__core_version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MAX_ROBOTS", vecenv::MAX_ROBOTS)?;
    Ok(())
}
