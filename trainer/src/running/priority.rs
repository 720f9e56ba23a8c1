//! Proportional prioritised replay (Schaul et al., 2016): slot `i` of the
//! replay ring is drawn with probability
//!
//! ```text
//! P(i) = p_i / sum_k p_k,    p_i = (|delta_i| + EPS)^alpha
//! ```
//!
//! where `delta_i` is the slot's last TD error (a new transition gets the
//! largest priority seen so far, so that it is replayed at least once), and
//! its loss is weighted by the importance-sampling correction
//!
//! ```text
//! w_i = (N P(i))^-beta / max_{j in batch} (N P(j))^-beta
//! ```
//!
//! A sum tree over the slots draws a batch in `O(B log N)`: the total is cut
//! into `B` equal segments and one point is drawn in each (stratified).

/// Added to `|delta|` so that no slot's probability is 0.
pub const EPS: f64 = 1e-6;

/// A sum tree over a fixed number of slots.
#[derive(Clone, Debug, PartialEq)]
pub struct Priorities {
    /// Leaves live at `size + i`; node `k` holds the sum of `2k` and `2k + 1`.
    tree: Vec<f64>,
    size: usize,
    slots: usize,
    alpha: f64,
    max: f64,
}

impl Priorities {
    /// Priorities of `slots` slots (all 0: nothing stored yet), exponent `alpha`.
    pub fn new(slots: usize, alpha: f64) -> Self {
        let size = slots.max(1).next_power_of_two();
        Self {
            tree: vec![0.0; 2 * size],
            size,
            slots,
            alpha,
            max: 1.0,
        }
    }

    /// Slot `i` gets priority `p` (already raised to alpha).
    fn set(&mut self, i: usize, p: f64) {
        let mut k = self.size + i;
        self.tree[k] = p;
        while k > 1 {
            k /= 2;
            self.tree[k] = self.tree[2 * k] + self.tree[2 * k + 1];
        }
    }

    /// A newly written slot: the largest priority so far.
    pub fn fresh(&mut self, i: usize) {
        self.set(i, self.max);
    }

    /// The slots' new TD errors `|delta|` (one per index).
    pub fn update(&mut self, indices: &[usize], errors: &[f32]) {
        for (&i, &e) in indices.iter().zip(errors) {
            let e = f64::from(e.abs());
            // A non-finite error (a diverging run stops on its loss anyway) keeps
            // the slot's priority.
            if !e.is_finite() || i >= self.slots {
                continue;
            }
            let p = (e + EPS).powf(self.alpha);
            self.max = self.max.max(p);
            self.set(i, p);
        }
    }

    /// Sum of every priority.
    pub fn total(&self) -> f64 {
        self.tree[1]
    }

    /// Slot `i`'s priority.
    pub fn get(&self, i: usize) -> f64 {
        self.tree[self.size + i]
    }

    /// The slot whose cumulative range holds `u` in `[0, total)`.
    fn find(&self, mut u: f64, len: usize) -> usize {
        let mut k = 1;
        while k < self.size {
            let left = self.tree[2 * k];
            if u < left {
                k *= 2;
            } else {
                u -= left;
                k = 2 * k + 1;
            }
        }
        // Rounding can step past the last stored slot: take the last stored one.
        (k - self.size).min(len - 1)
    }

    /// `batch` slots among the first `len`, drawn in proportion to their
    /// priorities, into `indices`, with their importance weights for `beta`
    /// into `weights`. `len` must be positive and the priorities set.
    pub fn sample<R: rand_core::Rng + ?Sized>(
        &self,
        len: usize,
        batch: usize,
        beta: f64,
        rng: &mut R,
        indices: &mut Vec<usize>,
        weights: &mut Vec<f32>,
    ) {
        indices.clear();
        weights.clear();
        let total = self.total();
        let segment = total / batch.max(1) as f64;
        for b in 0..batch {
            let u = (b as f64 + unit(rng)) * segment;
            indices.push(self.find(u.min(total * (1.0 - f64::EPSILON)), len));
        }
        // (N P)^-beta, divided by the batch's largest.
        let raw: Vec<f64> = indices
            .iter()
            .map(|&i| (len as f64 * self.get(i).max(f64::MIN_POSITIVE) / total).powf(-beta))
            .collect();
        let top = raw.iter().copied().fold(0.0f64, f64::max);
        weights.extend(raw.iter().map(|w| (w / top) as f32));
    }

    /// The first `len` priorities, for a checkpoint.
    pub fn leaves(&self, len: usize) -> Vec<f32> {
        (0..len).map(|i| self.get(i) as f32).collect()
    }

    /// Restores priorities written by [`leaves`](Self::leaves) (the largest
    /// of them becomes the priority of new slots).
    pub fn restore(&mut self, leaves: &[f32]) {
        self.tree.iter_mut().for_each(|x| *x = 0.0);
        self.max = 1.0;
        for (i, &p) in leaves.iter().enumerate().take(self.slots) {
            let p = f64::from(p);
            if p.is_finite() && p > 0.0 {
                self.max = self.max.max(p);
                self.tree[self.size + i] = p;
            }
        }
        for k in (1..self.size).rev() {
            self.tree[k] = self.tree[2 * k] + self.tree[2 * k + 1];
        }
    }
}

/// Uniform in `[0, 1)` from 53 random bits.
fn unit<R: rand_core::Rng + ?Sized>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_follow_the_priorities_and_weights_correct_them() {
        let mut p = Priorities::new(5, 1.0);
        for i in 0..4 {
            p.fresh(i);
        }
        // |delta| 1, 2, 3, 4 with alpha 1: probabilities 0.1 .. 0.4.
        p.update(&[0, 1, 2, 3], &[1.0, 2.0, 3.0, 4.0]);
        assert!((p.total() - (10.0 + 4.0 * EPS)).abs() < 1e-9);
        let mut rng = sfcomp_core::rng::seeded(3);
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        let mut counts = [0usize; 4];
        for _ in 0..2000 {
            p.sample(4, 10, 1.0, &mut rng, &mut idx, &mut w);
            for &i in &idx {
                counts[i] += 1;
            }
        }
        for (i, c) in counts.iter().enumerate() {
            let want = 20_000.0 * (i + 1) as f64 / 10.0;
            assert!(
                (*c as f64 - want).abs() < 0.05 * want,
                "slot {i}: {c} draws, {want} expected"
            );
        }
        // beta = 1: w_i = (N P_i)^-1 / max = P_min / P_i among those drawn.
        p.sample(4, 4, 1.0, &mut rng, &mut idx, &mut w);
        let pmin = idx.iter().map(|&i| p.get(i)).fold(f64::MAX, f64::min);
        for (&i, &wi) in idx.iter().zip(&w) {
            assert!((f64::from(wi) - pmin / p.get(i)).abs() < 1e-6);
        }
        // beta = 0: no correction.
        p.sample(4, 4, 0.0, &mut rng, &mut idx, &mut w);
        assert!(w.iter().all(|&x| x == 1.0));
    }

    #[test]
    fn new_slots_get_the_largest_priority_and_restore_keeps_them() {
        let mut p = Priorities::new(3, 0.5);
        p.fresh(0);
        p.update(&[0], &[15.0]);
        p.fresh(1);
        assert_eq!(p.get(1), p.get(0));
        assert!((p.get(0) - (15.0 + EPS).sqrt()).abs() < 1e-9);
        // Non-finite errors and slots out of range change nothing.
        p.update(&[0, 7], &[f32::NAN, 1.0]);
        assert!((p.get(0) - (15.0 + EPS).sqrt()).abs() < 1e-9);
        let mut q = Priorities::new(3, 0.5);
        q.restore(&p.leaves(2));
        assert!((q.total() - p.total()).abs() < 1e-5);
        q.fresh(2);
        assert!((q.get(2) - p.get(0)).abs() < 1e-5);
        // Only stored slots are drawn, even when rounding reaches the end.
        let mut rng = sfcomp_core::rng::seeded(1);
        let (mut idx, mut w) = (Vec::new(), Vec::new());
        q.sample(3, 64, 0.4, &mut rng, &mut idx, &mut w);
        assert!(idx.iter().all(|&i| i < 3));
        assert!(w.iter().all(|&x| x > 0.0 && x <= 1.0));
    }
}
