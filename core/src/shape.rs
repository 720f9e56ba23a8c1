//! The supported model shapes: which (robot, feature set) pairs exist, and
//! the sizes `S` (observation), `A` (action) and `D` (features = primitives)
//! each one fixes. The models are const-generic over these sizes; this is the
//! one place that turns a runtime (env, features) pair, read from a blob or a
//! command line, into them.
//!
//! [`with_shape!`](crate::with_shape) is that dispatch, in the way candle
//! turns a runtime dtype into a typed call: inside its body `S`, `A` and `D`
//! are consts and `Robot` is the robot's plant model type.
//!
//! ```
//! use sfcomp_core::{with_shape, EnvId, FeatureSet, Shape};
//! fn sizes<const S: usize, const A: usize, const D: usize>() -> (usize, usize, usize) {
//!     (S, A, D)
//! }
//! let shape = Shape::of(EnvId::Pointer2d, FeatureSet::Regular).unwrap();
//! let dims = with_shape!(shape, |S, A, D, Robot| sizes::<S, A, D>());
//! assert_eq!(dims, (10, 2, 5));
//! assert!(Shape::of(EnvId::Pointer2d, FeatureSet::Simple).is_none());
//! ```

use crate::arch::{model_table, Arch, ModelKind, Table};
use crate::task::{feature_dim, EnvId, FeatureSet};

/// A supported (robot, feature set) pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Shape {
    /// Pointmass2D, simple features (S 7, A 2, D 2).
    Pointmass2dSimple,
    /// Pointmass2D, regular features (S 7, A 2, D 6).
    Pointmass2dRegular,
    /// Pointmass2D, augmented features (S 7, A 2, D 7).
    Pointmass2dAugment,
    /// Pointer2D, regular features (S 10, A 2, D 5).
    Pointer2dRegular,
    /// Pointmass3D, simple features (S 10, A 3, D 3).
    Pointmass3dSimple,
    /// Pointmass3D, regular features (S 10, A 3, D 8).
    Pointmass3dRegular,
    /// Pointmass3D, augmented features (S 10, A 3, D 9).
    Pointmass3dAugment,
}

impl Shape {
    /// Every supported shape.
    pub const ALL: [Shape; 7] = [
        Shape::Pointmass2dSimple,
        Shape::Pointmass2dRegular,
        Shape::Pointmass2dAugment,
        Shape::Pointer2dRegular,
        Shape::Pointmass3dSimple,
        Shape::Pointmass3dRegular,
        Shape::Pointmass3dAugment,
    ];

    /// The shape of `features` on `env`, or `None` where the pair does not
    /// exist (the Pointer has only `regular`).
    pub const fn of(env: EnvId, features: FeatureSet) -> Option<Shape> {
        use EnvId::{Pointer2d, Pointmass2d, Pointmass3d};
        use FeatureSet::{Augment, Regular, Simple};
        Some(match (env, features) {
            (Pointmass2d, Simple) => Shape::Pointmass2dSimple,
            (Pointmass2d, Regular) => Shape::Pointmass2dRegular,
            (Pointmass2d, Augment) => Shape::Pointmass2dAugment,
            (Pointer2d, Regular) => Shape::Pointer2dRegular,
            (Pointmass3d, Simple) => Shape::Pointmass3dSimple,
            (Pointmass3d, Regular) => Shape::Pointmass3dRegular,
            (Pointmass3d, Augment) => Shape::Pointmass3dAugment,
            (Pointer2d, Simple | Augment) => return None,
        })
    }

    /// The robot.
    pub const fn env(self) -> EnvId {
        match self {
            Shape::Pointmass2dSimple | Shape::Pointmass2dRegular | Shape::Pointmass2dAugment => {
                EnvId::Pointmass2d
            }
            Shape::Pointer2dRegular => EnvId::Pointer2d,
            Shape::Pointmass3dSimple | Shape::Pointmass3dRegular | Shape::Pointmass3dAugment => {
                EnvId::Pointmass3d
            }
        }
    }

    /// The feature set.
    pub const fn features(self) -> FeatureSet {
        match self {
            Shape::Pointmass2dSimple | Shape::Pointmass3dSimple => FeatureSet::Simple,
            Shape::Pointmass2dRegular | Shape::Pointer2dRegular | Shape::Pointmass3dRegular => {
                FeatureSet::Regular
            }
            Shape::Pointmass2dAugment | Shape::Pointmass3dAugment => FeatureSet::Augment,
        }
    }

    /// Observation size S.
    pub const fn obs_dim(self) -> usize {
        self.env().obs_dim()
    }

    /// Action size A.
    pub const fn action_dim(self) -> usize {
        self.env().action_dim()
    }

    /// Feature dimension D (= number of primitives of a composition model).
    pub const fn feature_dim(self) -> usize {
        match feature_dim(self.env(), self.features()) {
            Some(d) => d,
            // Unreachable: every variant is a pair `feature_dim` knows.
            None => 0,
        }
    }

    /// Policy heads of a `kind` model: D primitives, or SAC's one.
    pub const fn heads(self, kind: ModelKind) -> usize {
        match kind {
            ModelKind::Composition => self.feature_dim(),
            ModelKind::Sac => 1,
        }
    }

    /// The expected tensor table of a `kind` model of this shape with the
    /// networks' switches `arch`.
    pub fn table(self, kind: ModelKind, arch: Arch) -> Table {
        model_table(
            kind,
            self.obs_dim(),
            self.action_dim(),
            self.feature_dim(),
            arch,
        )
    }
}

/// Runs `$body` with `S`, `A`, `D` bound as consts and `Robot` as the plant
/// model type of a runtime [`Shape`]: the one dispatch from (env, features)
/// to the const-generic code. Every arm of the expansion must have the same
/// type, as with any `match`.
///
/// `with_shape!(shape, |S, A, D, Robot| body)`; the four names are the
/// caller's choice.
#[macro_export]
macro_rules! with_shape {
    ($shape:expr, |$s:ident, $a:ident, $d:ident, $robot:ident| $body:expr) => {{
        #[allow(unused_imports)]
        use $crate::shape::Shape as __Shape;
        match $shape {
            __Shape::Pointmass2dSimple => {
                $crate::with_shape!(@arm $s 7, $a 2, $d 2, $robot Pointmass2d; $body)
            }
            __Shape::Pointmass2dRegular => {
                $crate::with_shape!(@arm $s 7, $a 2, $d 6, $robot Pointmass2d; $body)
            }
            __Shape::Pointmass2dAugment => {
                $crate::with_shape!(@arm $s 7, $a 2, $d 7, $robot Pointmass2d; $body)
            }
            __Shape::Pointer2dRegular => {
                $crate::with_shape!(@arm $s 10, $a 2, $d 5, $robot Pointer2d; $body)
            }
            __Shape::Pointmass3dSimple => {
                $crate::with_shape!(@arm $s 10, $a 3, $d 3, $robot Pointmass3d; $body)
            }
            __Shape::Pointmass3dRegular => {
                $crate::with_shape!(@arm $s 10, $a 3, $d 8, $robot Pointmass3d; $body)
            }
            __Shape::Pointmass3dAugment => {
                $crate::with_shape!(@arm $s 10, $a 3, $d 9, $robot Pointmass3d; $body)
            }
        }
    }};
    (@arm $s:ident $sv:literal, $a:ident $av:literal, $d:ident $dv:literal, $robot:ident $r:ident; $body:expr) => {{
        #[allow(non_upper_case_globals, dead_code)]
        const $s: usize = $sv;
        #[allow(non_upper_case_globals, dead_code)]
        const $a: usize = $av;
        #[allow(non_upper_case_globals, dead_code)]
        const $d: usize = $dv;
        #[allow(dead_code)]
        type $robot = $crate::env::$r;
        $body
    }};
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Robot;

    fn check<const S: usize, const A: usize, const D: usize, R: Robot<S, A>>(shape: Shape) {
        assert_eq!(
            (S, A, D),
            (shape.obs_dim(), shape.action_dim(), shape.feature_dim())
        );
        assert_eq!(R::ENV, shape.env());
    }

    #[test]
    fn every_shape_dispatches_to_its_sizes_and_robot() {
        for shape in Shape::ALL {
            with_shape!(shape, |S, A, D, R| check::<S, A, D, R>(shape));
            assert_eq!(Shape::of(shape.env(), shape.features()), Some(shape));
        }
    }
}
