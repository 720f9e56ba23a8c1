//! Replay buffer: a preallocated ring of transitions `(s, phi(s'), a, s', terminal)`,
//! struct-of-arrays (one flat array per field, row-major), sampled uniformly
//! with replacement.
//!
//! `terminal` is 1 only for a failure ([`StepOutcome::Failure`]); a timeout is
//! stored with `terminal = 0`, so targets bootstrap through it from the TRUE
//! final observation `s'` (the vector env hands it over before resetting).
//! When full, each new transition overwrites the oldest.
//!
//! ```
//! use sfcomp_core::env::StepOutcome;
//! use sfcomp_trainer::running::buffer::ReplayBuffer;
//! let mut rb = ReplayBuffer::new(3, 1, 1, 1).unwrap();
//! rb.push_many(&[1.0, 2.0], &[0.1, 0.2], &[0.0, 0.0], &[1.5, 2.5],
//!              &[StepOutcome::Timeout, StepOutcome::Failure]).unwrap();
//! assert_eq!(rb.len(), 2);
//! assert_eq!(rb.terminal(), &[0.0, 1.0]); // the timeout is not terminal
//! ```

use super::priority::Priorities;
use sfcomp_core::env::StepOutcome;
use thiserror::Error;

/// What the buffer refused.
#[derive(Clone, Debug, PartialEq, Eq, Error)]
pub enum BufferError {
    /// Capacity or a dimension of 0.
    #[error("replay buffer: capacity and dimensions must be positive (capacity {capacity}, S {obs_dim}, A {act_dim}, d {feat_dim})")]
    ZeroSize {
        /// Transitions asked for.
        capacity: usize,
        /// S.
        obs_dim: usize,
        /// A.
        act_dim: usize,
        /// d.
        feat_dim: usize,
    },
    /// A buffer too large to address.
    #[error("replay buffer: {capacity} transitions do not fit in memory")]
    TooLarge {
        /// Transitions asked for.
        capacity: usize,
    },
    /// An index past the stored transitions.
    #[error("replay buffer: index {index} past the {len} stored transitions")]
    Index {
        /// The index.
        index: usize,
        /// Transitions stored.
        len: usize,
    },
    /// A sample asked of an empty buffer.
    #[error("replay buffer: cannot sample an empty buffer")]
    Empty,
    /// Arrays of a push that disagree with each other or with the buffer's dimensions.
    #[error("replay buffer: `{what}` has {got} values, expected {expected}")]
    Length {
        /// Which array.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
}

/// A fixed-capacity ring of transitions.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    feat_dim: usize,
    obs: Vec<f32>,
    phi: Vec<f32>,
    act: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: Vec<f32>,
    /// Next slot to write.
    pos: usize,
    /// Slots holding data.
    len: usize,
    /// Prioritised replay's priorities (`None`: uniform sampling).
    priorities: Option<Priorities>,
}

/// A sampled mini-batch, owned (reused between samples).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// `s`, `[B, S]`.
    pub obs: Vec<f32>,
    /// `phi(s')`, `[B, d]`.
    pub phi: Vec<f32>,
    /// `a`, `[B, A]`.
    pub act: Vec<f32>,
    /// `s'`, `[B, S]`.
    pub next_obs: Vec<f32>,
    /// 1 for a failure, else 0, `[B]`.
    pub terminal: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty buffer of `capacity` transitions; all memory is allocated here.
    ///
    /// # Errors
    /// [`BufferError::ZeroSize`] for a zero capacity or dimension, [`BufferError::TooLarge`]
    /// for an overflowing size.
    pub fn new(
        capacity: usize,
        obs_dim: usize,
        act_dim: usize,
        feat_dim: usize,
    ) -> Result<Self, BufferError> {
        if capacity == 0 || obs_dim == 0 || act_dim == 0 || feat_dim == 0 {
            return Err(BufferError::ZeroSize {
                capacity,
                obs_dim,
                act_dim,
                feat_dim,
            });
        }
        let row = 2 * obs_dim + act_dim + feat_dim + 1;
        capacity
            .checked_mul(row)
            .and_then(|n| n.checked_mul(4))
            .ok_or(BufferError::TooLarge { capacity })?;
        Ok(Self {
            capacity,
            obs_dim,
            act_dim,
            feat_dim,
            obs: vec![0.0; capacity * obs_dim],
            phi: vec![0.0; capacity * feat_dim],
            act: vec![0.0; capacity * act_dim],
            next_obs: vec![0.0; capacity * obs_dim],
            terminal: vec![0.0; capacity],
            pos: 0,
            len: 0,
            priorities: None,
        })
    }

    /// The same buffer sampled by prioritised replay with exponent `alpha`
    /// ([`super::priority`]).
    #[must_use]
    pub fn prioritized(mut self, alpha: f64) -> Self {
        self.priorities = Some(Priorities::new(self.capacity, alpha));
        self
    }

    /// Whether it samples by priority.
    pub fn is_prioritized(&self) -> bool {
        self.priorities.is_some()
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Most transitions it holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Slot the next transition goes to.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// `(S, A, d)`.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.obs_dim, self.act_dim, self.feat_dim)
    }

    /// Terminal flags of the stored slots, in slot order.
    pub fn terminal(&self) -> &[f32] {
        &self.terminal[..self.len]
    }

    /// Stores one transition per robot (`N` rows in each array). `outcomes`
    /// says how each step ended: only [`StepOutcome::Failure`] is terminal.
    ///
    /// # Errors
    /// [`BufferError::Length`] if the arrays disagree; nothing is stored then.
    pub fn push_many(
        &mut self,
        obs: &[f32],
        phi: &[f32],
        act: &[f32],
        next_obs: &[f32],
        outcomes: &[StepOutcome],
    ) -> Result<(), BufferError> {
        let n = outcomes.len();
        self.check_lengths(n, obs, phi, act, next_obs)?;
        // A batch larger than the ring keeps only its last `capacity` rows.
        let skip = n.saturating_sub(self.capacity);
        for i in skip..n {
            let p = self.pos;
            let (s, a, d) = (self.obs_dim, self.act_dim, self.feat_dim);
            self.obs[p * s..(p + 1) * s].copy_from_slice(&obs[i * s..(i + 1) * s]);
            self.next_obs[p * s..(p + 1) * s].copy_from_slice(&next_obs[i * s..(i + 1) * s]);
            self.act[p * a..(p + 1) * a].copy_from_slice(&act[i * a..(i + 1) * a]);
            self.phi[p * d..(p + 1) * d].copy_from_slice(&phi[i * d..(i + 1) * d]);
            // Timeouts are NOT terminal: bootstrap through them.
            self.terminal[p] = if outcomes[i].is_terminal() { 1.0 } else { 0.0 };
            if let Some(pr) = &mut self.priorities {
                pr.fresh(p);
            }
            self.pos = (p + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
        }
        Ok(())
    }

    /// Fills `out` with the transitions at `indices` (each `< len`).
    ///
    /// # Errors
    /// [`BufferError::Index`] for an index past the stored data.
    pub fn gather(&self, indices: &[usize], out: &mut Batch) -> Result<(), BufferError> {
        if let Some(i) = indices.iter().find(|i| **i >= self.len) {
            return Err(BufferError::Index {
                index: *i,
                len: self.len,
            });
        }
        let (s, a, d) = (self.obs_dim, self.act_dim, self.feat_dim);
        let take = |src: &[f32], w: usize, dst: &mut Vec<f32>| {
            dst.clear();
            dst.reserve(indices.len() * w);
            for &i in indices {
                dst.extend_from_slice(&src[i * w..(i + 1) * w]);
            }
        };
        take(&self.obs, s, &mut out.obs);
        take(&self.phi, d, &mut out.phi);
        take(&self.act, a, &mut out.act);
        take(&self.next_obs, s, &mut out.next_obs);
        take(&self.terminal, 1, &mut out.terminal);
        Ok(())
    }

    /// `batch` transitions drawn uniformly with replacement, into `out`.
    ///
    /// # Errors
    /// [`BufferError::Empty`] when the buffer is empty.
    pub fn sample<R: rand_core::Rng + ?Sized>(
        &self,
        batch: usize,
        rng: &mut R,
        out: &mut Batch,
    ) -> Result<(), BufferError> {
        if self.len == 0 {
            return Err(BufferError::Empty);
        }
        let mut idx = Vec::with_capacity(batch);
        self.uniform_slots(batch, rng, &mut idx);
        self.gather(&idx, out)
    }

    /// `batch` transitions drawn in proportion to their priorities, into
    /// `out`, their slots into `indices` and their importance weights for
    /// `beta` into `weights`; uniform draws (weights 1) when the buffer is not
    /// prioritised.
    ///
    /// # Errors
    /// [`BufferError::Empty`] when the buffer is empty.
    pub fn sample_prioritized<R: rand_core::Rng + ?Sized>(
        &self,
        batch: usize,
        beta: f64,
        rng: &mut R,
        out: &mut Batch,
        indices: &mut Vec<usize>,
        weights: &mut Vec<f32>,
    ) -> Result<(), BufferError> {
        if self.len == 0 {
            return Err(BufferError::Empty);
        }
        match &self.priorities {
            Some(p) => p.sample(self.len, batch, beta, rng, indices, weights),
            None => {
                self.uniform_slots(batch, rng, indices);
                weights.clear();
                weights.resize(batch, 1.0);
            }
        }
        self.gather(indices, out)
    }

    /// `batch` slots drawn uniformly with replacement into `indices`.
    fn uniform_slots<R: rand_core::Rng + ?Sized>(
        &self,
        batch: usize,
        rng: &mut R,
        indices: &mut Vec<usize>,
    ) {
        let n = self.len as u64;
        // Multiply-shift: unbiased enough for n << 2^32, and one draw per index.
        indices.clear();
        indices.extend((0..batch).map(|_| ((u64::from(rng.next_u32()) * n) >> 32) as usize));
    }

    /// The sampled slots' new TD errors (nothing without priorities).
    pub fn update_priorities(&mut self, indices: &[usize], errors: &[f32]) {
        if let Some(p) = &mut self.priorities {
            p.update(indices, errors);
        }
    }

    /// The stored arrays, for checkpoints: `(obs, phi, act, next_obs,
    /// terminal)` and, when prioritised, `priority`, over the first `len` slots.
    pub fn arrays(&self) -> Vec<(&'static str, std::borrow::Cow<'_, [f32]>, usize)> {
        use std::borrow::Cow::Borrowed;
        let n = self.len;
        let mut a = vec![
            ("obs", Borrowed(&self.obs[..n * self.obs_dim]), self.obs_dim),
            (
                "phi",
                Borrowed(&self.phi[..n * self.feat_dim]),
                self.feat_dim,
            ),
            ("act", Borrowed(&self.act[..n * self.act_dim]), self.act_dim),
            (
                "next_obs",
                Borrowed(&self.next_obs[..n * self.obs_dim]),
                self.obs_dim,
            ),
            ("terminal", Borrowed(&self.terminal[..n]), 1),
        ];
        if let Some(p) = &self.priorities {
            a.push(("priority", std::borrow::Cow::Owned(p.leaves(n)), 1));
        }
        a
    }

    /// Restores the priorities [`arrays`](Self::arrays) wrote (after
    /// [`restore`](Self::restore)); without them every stored slot gets the
    /// priority of a new one.
    ///
    /// # Errors
    /// [`BufferError::Length`] for another number of slots than stored.
    pub fn restore_priorities(&mut self, leaves: Option<&[f32]>) -> Result<(), BufferError> {
        let n = self.len;
        if let Some(p) = &mut self.priorities {
            match leaves {
                Some(l) if l.len() != n => {
                    return Err(BufferError::Length {
                        what: "priority",
                        expected: n,
                        got: l.len(),
                    })
                }
                Some(l) => p.restore(l),
                None => (0..n).for_each(|i| p.fresh(i)),
            }
        }
        Ok(())
    }

    /// Restores the contents written by [`arrays`](Self::arrays) (the same
    /// dimensions, at most `capacity` rows) and the write position.
    ///
    /// # Errors
    /// [`BufferError::Length`] if the arrays do not fit.
    pub fn restore(
        &mut self,
        obs: &[f32],
        phi: &[f32],
        act: &[f32],
        next_obs: &[f32],
        terminal: &[f32],
        pos: usize,
    ) -> Result<(), BufferError> {
        let n = terminal.len();
        if n > self.capacity
            || pos >= self.capacity.max(1)
            || (n < self.capacity && pos != n % self.capacity)
        {
            return Err(BufferError::Length {
                what: "terminal",
                expected: self.capacity,
                got: n,
            });
        }
        self.check_lengths(n, obs, phi, act, next_obs)?;
        self.obs[..obs.len()].copy_from_slice(obs);
        self.phi[..phi.len()].copy_from_slice(phi);
        self.act[..act.len()].copy_from_slice(act);
        self.next_obs[..next_obs.len()].copy_from_slice(next_obs);
        self.terminal[..n].copy_from_slice(terminal);
        self.len = n;
        self.pos = pos;
        Ok(())
    }
}

impl ReplayBuffer {
    /// Each of `obs`, `phi`, `act`, `next_obs` holds `n` rows of its width.
    fn check_lengths(
        &self,
        n: usize,
        obs: &[f32],
        phi: &[f32],
        act: &[f32],
        next_obs: &[f32],
    ) -> Result<(), BufferError> {
        for (what, got, per) in [
            ("obs", obs.len(), self.obs_dim),
            ("phi", phi.len(), self.feat_dim),
            ("act", act.len(), self.act_dim),
            ("next_obs", next_obs.len(), self.obs_dim),
        ] {
            if got != n * per {
                return Err(BufferError::Length {
                    what,
                    expected: n * per,
                    got,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use StepOutcome::{Failure, Running, Timeout};

    fn push(rb: &mut ReplayBuffer, base: f32, outcomes: &[StepOutcome]) {
        let n = outcomes.len();
        let v = |k: usize, off: f32| -> Vec<f32> {
            (0..n * k).map(|i| base + off + (i / k) as f32).collect()
        };
        rb.push_many(&v(2, 0.0), &v(1, 0.5), &v(1, 0.25), &v(2, 0.75), outcomes)
            .unwrap();
    }

    #[test]
    fn timeouts_are_not_terminal_failures_are() {
        let mut rb = ReplayBuffer::new(8, 2, 1, 1).unwrap();
        push(&mut rb, 0.0, &[Running, Timeout, Failure]);
        assert_eq!(rb.terminal(), &[0.0, 0.0, 1.0]);
    }

    #[test]
    fn wraps_around_and_overwrites_the_oldest() {
        let mut rb = ReplayBuffer::new(4, 2, 1, 1).unwrap();
        push(&mut rb, 0.0, &[Running; 3]); // rows 0, 1, 2
        push(&mut rb, 10.0, &[Running, Failure]); // rows 10, 11: 11 lands in slot 0
        assert_eq!(rb.len(), 4);
        assert_eq!(rb.position(), 1);
        let mut b = Batch::default();
        rb.gather(&[0, 1, 2, 3], &mut b).unwrap();
        // Slot 0 holds the newest row (11), slots 1..3 rows 1, 2, 10.
        assert_eq!(b.obs, vec![11.0, 11.0, 1.0, 1.0, 2.0, 2.0, 10.0, 10.0]);
        assert_eq!(b.phi, vec![11.5, 1.5, 2.5, 10.5]);
        assert_eq!(b.act, vec![11.25, 1.25, 2.25, 10.25]);
        assert_eq!(b.next_obs[0], 11.75);
        assert_eq!(b.terminal, vec![1.0, 0.0, 0.0, 0.0]);
        // A push larger than the ring keeps its last rows.
        push(&mut rb, 100.0, &[Running; 6]);
        rb.gather(&[0, 1, 2, 3], &mut b).unwrap();
        let mut firsts: Vec<f32> = b.obs.chunks(2).map(|r| r[0]).collect();
        firsts.sort_by(f32::total_cmp);
        assert_eq!(firsts, vec![102.0, 103.0, 104.0, 105.0]);
    }

    #[test]
    fn sampling_stays_inside_the_data_and_errors_are_clear() {
        let mut rb = ReplayBuffer::new(100, 2, 1, 1).unwrap();
        let mut rng = sfcomp_core::rng::seeded(1);
        let mut b = Batch::default();
        assert!(rb.sample(4, &mut rng, &mut b).is_err());
        push(&mut rb, 0.0, &[Running; 5]);
        rb.sample(64, &mut rng, &mut b).unwrap();
        assert_eq!(b.terminal.len(), 64);
        assert!(b.obs.iter().all(|x| (0.0..5.0).contains(x)));
        assert!(rb.gather(&[5], &mut b).is_err());
        let e = rb
            .push_many(&[0.0; 3], &[0.0], &[0.0], &[0.0; 2], &[Running])
            .unwrap_err();
        assert!(
            e.to_string().contains("`obs` has 3 values, expected 2"),
            "{e}"
        );
        assert!(ReplayBuffer::new(0, 1, 1, 1).is_err());
    }

    #[test]
    fn restore_round_trips() {
        let mut rb = ReplayBuffer::new(4, 2, 1, 1).unwrap();
        push(&mut rb, 0.0, &[Running, Failure, Timeout, Running, Running]);
        let arrays = rb.arrays();
        let [o, p, a, n, t] = &arrays[..] else {
            panic!("five arrays without priorities")
        };
        let mut rb2 = ReplayBuffer::new(4, 2, 1, 1).unwrap();
        rb2.restore(&o.1, &p.1, &a.1, &n.1, &t.1, rb.position())
            .unwrap();
        assert_eq!(rb, rb2);
    }

    #[test]
    fn prioritized_sampling_follows_the_td_errors_and_round_trips() {
        let mut rb = ReplayBuffer::new(4, 2, 1, 1).unwrap().prioritized(1.0);
        assert!(rb.is_prioritized());
        push(&mut rb, 0.0, &[Running, Running, Running]);
        let mut rng = sfcomp_core::rng::seeded(2);
        let (mut b, mut idx, mut w) = (Batch::default(), Vec::new(), Vec::new());
        // New slots share the largest priority: uniform, weights 1.
        rb.sample_prioritized(30, 0.5, &mut rng, &mut b, &mut idx, &mut w)
            .unwrap();
        assert!(idx.iter().all(|&i| i < 3) && w.iter().all(|&x| (x - 1.0).abs() < 1e-6));
        // Slot 2's error dominates: it is drawn most, and weighted least.
        rb.update_priorities(&[0, 1, 2], &[0.01, 0.01, 10.0]);
        // (3000 stratified draws: segments narrower than slots 0 and 1, so both are drawn.)
        rb.sample_prioritized(3000, 1.0, &mut rng, &mut b, &mut idx, &mut w)
            .unwrap();
        let twos = idx.iter().filter(|&&i| i == 2).count();
        assert!(
            (2990..3000).contains(&twos),
            "{twos} of 3000 draws of slot 2"
        );
        let w2 = w[idx.iter().position(|&i| i == 2).unwrap()];
        assert!(w2 < 0.01, "{w2}");
        assert_eq!(b.obs.len(), 3000 * 2);
        // A new transition gets the largest priority so far.
        push(&mut rb, 1.0, &[Running]);
        let arrays = rb.arrays();
        let prio = &arrays.iter().find(|a| a.0 == "priority").unwrap().1;
        assert_eq!(prio.len(), 4);
        assert!((prio[3] - prio[2]).abs() < 1e-6);
        // Saved and restored, priorities included.
        let get = |n: &str| arrays.iter().find(|a| a.0 == n).unwrap().1.to_vec();
        let mut rb2 = ReplayBuffer::new(4, 2, 1, 1).unwrap().prioritized(1.0);
        rb2.restore(
            &get("obs"),
            &get("phi"),
            &get("act"),
            &get("next_obs"),
            &get("terminal"),
            rb.position(),
        )
        .unwrap();
        rb2.restore_priorities(Some(&get("priority"))).unwrap();
        assert_eq!(rb2.arrays(), rb.arrays());
        assert!(rb2.restore_priorities(Some(&[1.0])).is_err());
    }
}
