//! Output arrays that are handed to Python and taken back once Python has let
//! go of them.
//!
//! A vector env of 16384 robots returns about a megabyte of fresh arrays every
//! step. Allocated anew each time, that memory goes back to the operating
//! system between steps (the allocator trims it) and every page faults in
//! again on the next: page faults then cost more than the physics
//! (docs/benchmarks.md). So each output keeps a few arrays of its own and
//! reuses one that nobody else holds any more: its reference count is 1, ours.
//! An array that Python still holds, directly or through a view, is never
//! written again, so what a step returned stays as it was (Gymnasium's
//! `copy=True` semantics) at the cost of no copy.

use numpy::ndarray::Dimension;
use numpy::{Element, PyArray, PyArrayDescrMethods, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Arrays kept per output: the one Python holds now, the one it is letting
/// go of, and a spare.
const KEPT: usize = 3;

/// The arrays of one output, all of one shape.
pub struct Recycled<T, D> {
    kept: Vec<Py<PyArray<T, D>>>,
    /// Which kept array a new one replaces when all are still held.
    next: usize,
}

impl<T: Element, D: Dimension> Recycled<T, D> {
    pub fn new() -> Self {
        Self {
            kept: Vec::with_capacity(KEPT),
            next: 0,
        }
    }

    /// An array of `shape` that only this pool references, to be filled
    /// completely by the caller: a kept one if Python let go of it, else a
    /// fresh one (zeroed), which is then kept in place of the oldest.
    pub fn take<'py>(&mut self, py: Python<'py>, shape: D) -> Bound<'py, PyArray<T, D>> {
        if let Some(a) = self
            .kept
            .iter()
            .find(|a| reusable(a.bind(py), shape.slice()))
        {
            return a.bind(py).clone();
        }
        let fresh = PyArray::<T, D>::zeros(py, shape, false);
        if self.kept.len() < KEPT {
            self.kept.push(fresh.clone().unbind());
        } else {
            // Every kept array is still held by Python: it owns that one now.
            self.kept[self.next] = fresh.clone().unbind();
            self.next = (self.next + 1) % KEPT;
        }
        fresh
    }
}

/// Nobody but the pool holds `a`, and Python has not changed it in a way that
/// would make writing into it wrong: same shape, dtype, layout, writeable.
fn reusable<T: Element, D: Dimension>(a: &Bound<'_, PyArray<T, D>>, shape: &[usize]) -> bool {
    // On the GIL-holding CPython that abi3 targets the count is exact: 1 means
    // only the pool's reference is left (a view or buffer holds its base).
    #[allow(deprecated)]
    let alone = a.get_refcnt() == 1;
    alone
        && a.shape() == shape
        && a.is_c_contiguous()
        && a.dtype().is_equiv_to(&numpy::dtype::<T>(a.py()))
        && a.try_readwrite().is_ok()
}
