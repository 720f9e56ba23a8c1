//! Learning: the networks as candle modules, the learner that computes every
//! loss and its gradients, the fused CPU kernels it runs on, and Adam.

pub mod adam;
pub mod kernels;
pub mod learner;
pub mod nets;
