//! One diagnostic of every row, stored flat: a value, a vector or a matrix
//! per row in one `Vec`, written to JSON as nested arrays.
//!
//! Why not `Vec<Vec<Vec<f32>>>`: each innermost `Vec` is its own allocation
//! with a 24-byte header, for rows of two to six values, so the headers and
//! the allocator's overhead came to several times the values (the measured
//! peaks are in docs/import-act.md).

use serde::ser::{Serialize, SerializeSeq, Serializer};

/// The shape of one row's entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowShape {
    /// One value per row (SAC's `q`).
    Scalar,
    /// `[n]` per row.
    Vector(usize),
    /// `[n][m]` per row.
    Matrix(usize, usize),
}

impl RowShape {
    /// Values per row.
    pub const fn size(self) -> usize {
        match self {
            RowShape::Scalar => 1,
            RowShape::Vector(n) => n,
            RowShape::Matrix(n, m) => n * m,
        }
    }
}

/// Every row's entry of one diagnostic, flat, in row order.
#[derive(Clone, Debug, PartialEq)]
pub struct Rows<T> {
    data: Vec<T>,
    shape: RowShape,
}

impl<T> Default for Rows<T> {
    fn default() -> Self {
        Self {
            data: Vec::new(),
            shape: RowShape::Vector(0),
        }
    }
}

impl<T: Copy> Rows<T> {
    /// No rows yet, each to be of `shape`.
    pub const fn new(shape: RowShape) -> Self {
        Self {
            data: Vec::new(),
            shape,
        }
    }

    /// The shape of each row's entry.
    pub const fn shape(&self) -> RowShape {
        self.shape
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.shape.size()).unwrap_or(0)
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Appends a row given as its values in row-major order.
    ///
    /// # Panics
    /// If `values` is not of the shape's size: the callers pass arrays whose
    /// sizes are the model's const generics, so this is a bug, not bad data.
    pub fn push(&mut self, values: &[T]) {
        assert_eq!(values.len(), self.shape.size(), "a row of another shape");
        self.data.extend_from_slice(values);
    }

    /// Appends a `[N][M]` matrix row.
    pub fn push_matrix<const N: usize, const M: usize>(&mut self, m: &[[T; M]; N]) {
        self.push(m.as_flattened());
    }

    /// Row `i`'s values, row-major (`None` past the end).
    pub fn row(&self, i: usize) -> Option<&[T]> {
        let n = self.shape.size();
        self.data.get(i * n..(i + 1) * n)
    }

    /// Every row's values, row-major.
    pub fn iter(&self) -> impl Iterator<Item = &[T]> {
        self.data.chunks_exact(self.shape.size().max(1))
    }
}

/// The values of one row as JSON wants them: a number, an array, or an array
/// of arrays.
struct Entry<'a, T> {
    values: &'a [T],
    shape: RowShape,
}

impl<T: Serialize> Serialize for Entry<'_, T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.shape {
            // A scalar row holds one value (`push` checks the size).
            RowShape::Scalar => self.values.first().serialize(s),
            RowShape::Vector(_) => self.values.serialize(s),
            RowShape::Matrix(_, m) => {
                let mut seq = s.serialize_seq(Some(self.values.len() / m.max(1)))?;
                for r in self.values.chunks_exact(m.max(1)) {
                    seq.serialize_element(r)?;
                }
                seq.end()
            }
        }
    }
}

impl<T: Serialize + Copy> Serialize for Rows<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(self.len()))?;
        for values in self.iter() {
            seq.serialize_element(&Entry {
                values,
                shape: self.shape,
            })?;
        }
        seq.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_written_as_the_nested_arrays_they_were_given_as() {
        let mut m = Rows::new(RowShape::Matrix(2, 3));
        m.push_matrix(&[[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        m.push_matrix(&[[7.0f32, 8.0, 9.0], [0.5, 0.25, 0.0]]);
        assert_eq!(m.len(), 2);
        assert_eq!(m.row(1), Some(&[7.0, 8.0, 9.0, 0.5, 0.25, 0.0][..]));
        assert_eq!(m.row(2), None);
        assert_eq!(
            serde_json::to_string(&m).unwrap(),
            "[[[1.0,2.0,3.0],[4.0,5.0,6.0]],[[7.0,8.0,9.0],[0.5,0.25,0.0]]]"
        );
        let mut v = Rows::new(RowShape::Vector(2));
        v.push(&[1u8, 0]);
        assert_eq!(serde_json::to_string(&v).unwrap(), "[[1,0]]");
        let mut s = Rows::new(RowShape::Scalar);
        s.push(&[-1.5f32]);
        s.push(&[2.0]);
        assert_eq!(serde_json::to_string(&s).unwrap(), "[-1.5,2.0]");
        let one_by_one = {
            let mut r = Rows::new(RowShape::Matrix(1, 1));
            r.push_matrix(&[[3.0f32]]);
            r
        };
        assert_eq!(serde_json::to_string(&one_by_one).unwrap(), "[[[3.0]]]");
    }
}
