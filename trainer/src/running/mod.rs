//! Running: the training loop, the actors that drive robots from a blob, the
//! vector env, the replay buffer (uniform or prioritised) and the checkpoints
//! of a run folder.

pub mod buffer;
pub mod checkpoint;
pub mod priority;
pub mod progress;
pub mod rollout;
pub mod train;
pub mod vecenv;
