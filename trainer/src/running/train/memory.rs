//! Memory and threads: the estimate a config is refused by before anything
//! is allocated, and the worker-thread count.

use super::TrainError;
use crate::config::{Agent, Config};

/// Bytes for people: `1.5 GiB`.
pub fn bytes(n: u64) -> String {
    let units = ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut x = n as f64;
    let mut u = 0;
    while x >= 1024.0 && u + 1 < units.len() {
        x /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} bytes")
    } else {
        format!("{x:.1} {} ({n} bytes)", units[u])
    }
}

/// The memory a run's buffers take, estimated before anything is allocated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The replay buffer: `buffer_size` transitions.
    pub buffer: u64,
    /// The training robots' state, observations, actions and composers.
    pub robots: u64,
    /// The evaluation robots'.
    pub eval_robots: u64,
    /// One mini-batch and the learner's activations on it.
    pub batch: u64,
}

impl MemoryEstimate {
    /// All of it.
    pub fn total(&self) -> u64 {
        self.buffer
            .saturating_add(self.robots)
            .saturating_add(self.eval_robots)
            .saturating_add(self.batch)
    }
}

/// Estimates the memory of `cfg`'s buffers (an over- rather than an under-estimate).
pub fn memory_estimate(cfg: &Config) -> MemoryEstimate {
    let env = cfg.env;
    let (s, a, d) = (env.obs_dim(), env.action_dim(), cfg.feature_dim());
    let row = (2 * s + a + d + 1) as u64 * 4;
    // Per robot: simulator state, obs / next obs / phi / actions / weights, composer.
    let per_robot = 4096 + 4 * row;
    let heads = if cfg.agent == Agent::Sac { 1 } else { d } as u64;
    // Per batch row: the sampled transition, and forward + backward activations of
    // both SF nets, their targets and the policy.
    let hidden = (sfcomp_core::nets::SF_HIDDEN + sfcomp_core::nets::POLICY_HIDDEN) as u64;
    let per_batch_row = row + heads * hidden * 4 * 16;
    let m = |n: usize, per: u64| (n as u64).saturating_mul(per);
    MemoryEstimate {
        buffer: m(cfg.buffer_size, row),
        robots: m(cfg.robots, per_robot),
        eval_robots: m(cfg.eval_robots, per_robot),
        batch: m(cfg.batch_size, per_batch_row),
    }
}

/// `MemAvailable` of /proc/meminfo in bytes (Linux; `None` elsewhere).
pub fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Refuses `cfg` if its estimated memory exceeds `available` bytes.
///
/// # Errors
/// [`TrainError::TooMuchMemory`] with the estimate.
pub fn check_memory(cfg: &Config, available: Option<u64>) -> Result<MemoryEstimate, TrainError> {
    let e = memory_estimate(cfg);
    if let Some(available) = available {
        if e.total() > available {
            return Err(TrainError::TooMuchMemory {
                need: e.total(),
                available,
                detail: format!(
                    "buffer_size {}: {}, robots {}: {}, eval_robots {}: {}, batch_size {}: {}",
                    cfg.buffer_size,
                    bytes(e.buffer),
                    cfg.robots,
                    bytes(e.robots),
                    cfg.eval_robots,
                    bytes(e.eval_robots),
                    cfg.batch_size,
                    bytes(e.batch)
                ),
            });
        }
    }
    Ok(e)
}

/// The worker threads of `cfg` on a machine with `cores`: 0 means one per core,
/// more than the cores is clamped to them (with a warning on stderr).
pub fn worker_threads(cfg: &Config, cores: usize) -> usize {
    if cfg.threads == 0 {
        cores
    } else if cfg.threads > cores {
        crate::errln!(
            "warning: threads = {} but this machine has {cores} cores; using {cores}",
            cfg.threads
        );
        cores
    } else {
        cfg.threads
    }
}
