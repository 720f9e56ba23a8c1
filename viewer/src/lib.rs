//! sfcomp's live viewer, the engine half: [`Scene`] flies 1 to 256 robots on
//! a blob with the core's one acting entry point, under a task the page's
//! sliders or preset buttons choose, and keeps what each composition
//! computed (primitive actions, kappa, the chosen head, returns) for the
//! page to draw.
//!
//! Built for `wasm32-unknown-unknown` by scripts/build-viewer.sh, it is the
//! module the page of `sfcomp view` loads; the exports it offers the page are
//! in `wasm` (the one module here allowed `unsafe_code`, for `no_mangle`
//! alone). Built natively it is the reference the browser test compares with
//! bit for bit (no fused multiply-add on either side).
#![deny(unsafe_code)]

mod pose;
mod scene;
mod wasm;

pub use pose::{Pose, POSE};
pub use scene::{Frame, Info, Presets, Scene, DEFAULT_ROBOTS, MAX_ROBOTS};

/// What the viewer refused; each message names the problem.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ViewerError {
    /// The core's loader refused the blob (its message).
    #[error("blob rejected by the loader: {0}")]
    Blob(String),
    /// A robot count outside 1 to [`MAX_ROBOTS`].
    #[error("need between 1 and {MAX_ROBOTS} robots, got {got}")]
    Robots {
        /// The count asked for.
        got: usize,
    },
    /// An unknown rule, or one the blob cannot fly.
    #[error("{0}")]
    Rule(String),
    /// A task that does not fit the blob.
    #[error("{0}")]
    Task(String),
    /// A goal that is not a finite point.
    #[error("the goal ({x}, {y}) is not a finite point")]
    Goal {
        /// x asked for.
        x: f32,
        /// y asked for.
        y: f32,
    },
    /// The core could not act for a robot (a non-finite value, and where).
    #[error("robot {robot}: {reason}")]
    Act {
        /// Which robot.
        robot: usize,
        /// The core's message.
        reason: String,
    },
    /// No blob is loaded yet.
    #[error("no blob loaded: choose a model file")]
    NoModel,
    /// A request the page made that does not fit (too large, not UTF-8).
    #[error("{0}")]
    Request(String),
}
