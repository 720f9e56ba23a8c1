//! The learner's gradients against candle's autograd on `crate::learning::nets`' modules,
//! its targets on a hand-made batch, and the order of an update's steps.

use super::passes::{drops, hidden, hidden_backward, NetView, Obs, H};
use super::*;
use crate::learning::kernels::{tensor, GradIn, RowSet};
use crate::learning::nets::values;
use candle_core::{Device, Tensor, D};

fn cfg(action: TargetAction, bonus: bool) -> LearnerConfig {
    LearnerConfig {
        obs_dim: 7,
        act_dim: 2,
        heads: 3,
        features: 3,
        gamma: 0.9,
        tau: 0.005,
        sf_adam: AdamParams::default(),
        policy_adam: AdamParams::default(),
        alpha_adam: AdamParams::default(),
        init_log_alpha: -0.7,
        target_entropy: -2.0,
        target_action: action,
        target_entropy_bonus: bonus,
        entropy_tuning: true,
        dropout: 0.0,
        arch: Arch::REFERENCE,
        seed: 5,
    }
}

/// Random values everywhere (LayerNorm weights near 1), so no gradient is trivially zero.
fn randomise(vars: &[&Var], seed: u64) {
    let mut rng = sfcomp_core::rng::seeded(seed);
    for v in vars {
        let n = v.elem_count();
        let ln = v.dims().len() == 1 && n == H;
        let vals: Vec<f32> = (0..n)
            .map(|_| {
                let z = sfcomp_core::rng::normal(&mut rng);
                if ln {
                    1.0 + 0.2 * z
                } else {
                    0.4 * z
                }
            })
            .collect();
        v.set(&tensor(vals, v.dims()).unwrap()).unwrap();
    }
}

fn learner(action: TargetAction, bonus: bool) -> Learner {
    learner_of(cfg(action, bonus))
}

fn learner_of(c: LearnerConfig) -> Learner {
    let l = Learner::new(c).unwrap();
    randomise(&l.policy.vars(), 1);
    randomise(&l.sf.vars(), 2);
    randomise(&l.sf_target.vars(), 3);
    l
}

struct Data {
    obs: Vec<f32>,
    act: Vec<f32>,
    feat: Vec<f32>,
    next_obs: Vec<f32>,
    terminal: Vec<f32>,
}

fn data(b: usize, c: &LearnerConfig) -> Data {
    let mut rng = sfcomp_core::rng::seeded(11);
    let mut r = |n: usize, s: f32| -> Vec<f32> {
        (0..n)
            .map(|_| s * sfcomp_core::rng::normal(&mut rng))
            .collect()
    };
    Data {
        obs: r(b * c.obs_dim, 2.0),
        act: r(b * c.act_dim, 0.5).iter().map(|x| x.tanh()).collect(),
        feat: r(b * c.features, 1.0),
        next_obs: r(b * c.obs_dim, 2.0),
        terminal: (0..b).map(|i| if i % 3 == 1 { 1.0 } else { 0.0 }).collect(),
    }
}

impl Data {
    fn batch(&self) -> BatchRef<'_> {
        BatchRef {
            obs: &self.obs,
            act: &self.act,
            feat: &self.feat,
            next_obs: &self.next_obs,
            terminal: &self.terminal,
            weights: None,
        }
    }
}

fn t(v: &[f32], dims: &[usize]) -> Tensor {
    tensor(v.to_vec(), dims).unwrap()
}

fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-3);
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(
        err <= tol * scale,
        "{what}: max error {err} (scale {scale})"
    );
}

/// The SF targets, written with candle's modules: per head, the head's own
/// bootstrap action through both target nets, the head's block of features.
fn targets_with_candle(l: &Learner, d: &Data, eps: &[f32]) -> Vec<f32> {
    let c = &l.cfg;
    let (b, n, f, a) = (d.terminal.len(), c.heads, c.features, c.act_dim);
    let s2 = t(&d.next_obs, &[b, c.obs_dim]);
    let (mean, ls) = l.policy.forward(&s2).unwrap();
    let act = match c.target_action {
        TargetAction::Mean => mean.clone(),
        TargetAction::Sample => (mean + (ls.exp().unwrap() * t(eps, &[b, n, a])).unwrap())
            .unwrap()
            .tanh()
            .unwrap(),
    };
    let logp = log_pi(&act, &l.policy.forward(&s2).unwrap().1, &t(eps, &[b, n, a]));
    let logp = kernels::to_vec(&logp).unwrap();
    let alpha = l.alpha();
    let mut y = vec![0.0; b * n * f];
    for i in 0..n {
        let ai = act
            .narrow(1, i, 1)
            .unwrap()
            .squeeze(1)
            .unwrap()
            .contiguous()
            .unwrap();
        let psi = l.sf_target.forward_min(&s2, &ai).unwrap();
        let psi = kernels::to_vec(&psi.narrow(1, i * f, f).unwrap()).unwrap();
        for bi in 0..b {
            let bonus = if c.target_entropy_bonus {
                alpha[i] * logp[bi * n + i]
            } else {
                0.0
            };
            for k in 0..f {
                y[(bi * n + i) * f + k] = d.feat[bi * f + k]
                    + c.gamma * (1.0 - d.terminal[bi]) * (psi[bi * f + k] - bonus);
            }
        }
    }
    y
}

/// `log pi` `[B, n]` of squashed samples `a = tanh(u)`, in candle ops.
fn log_pi(a: &Tensor, ls: &Tensor, eps: &Tensor) -> Tensor {
    let gauss = ((eps.sqr().unwrap() * -0.5).unwrap() - ls).unwrap();
    let squash = ((a.sqr().unwrap().neg().unwrap() + (1.0 + f64::from(LOG_PI_EPS)))
        .unwrap()
        .log())
    .unwrap();
    ((gauss - squash).unwrap() - f64::from(HALF_LOG_2PI))
        .unwrap()
        .sum(D::Minus1)
        .unwrap()
}

fn check_against_autograd(action: TargetAction, bonus: bool, b: usize) {
    check_learner(learner(action, bonus), b);
}

/// SAC's shape: one head, one "feature" (the reward).
fn check_sac_shape(action: TargetAction, bonus: bool, b: usize) {
    let mut c = cfg(action, bonus);
    c.heads = 1;
    c.features = 1;
    check_learner(learner_of(c), b);
}

fn check_learner(l: Learner, b: usize) {
    check_learner_within(l, b, 1e-4);
}

/// [`check_learner`] with the gradients' tolerance `tol`.
fn check_learner_within(l: Learner, b: usize, tol: f32) {
    let c = l.cfg.clone();
    let (n, a, f) = (c.heads, c.act_dim, c.features);
    let d = data(b, &c);
    let mut noise = Noise::from_seed(&c, b, 77);
    // Moderate noise keeps tanh away from +-1, where log(1 - a^2 + 1e-6)
    // amplifies the last bit of tanh (the two sides use different tanh code).
    for e in noise.policy.iter_mut().chain(noise.target.iter_mut()) {
        *e *= 0.3;
    }
    let g = l.gradients(&d.batch(), &noise).unwrap();

    // Targets.
    let y_ref = targets_with_candle(&l, &d, &noise.target);
    let y = l.targets(&d.batch(), &noise.target, noise.seed).unwrap();
    close("targets", &y, &y_ref, 1e-5);

    // SF losses of both twins against the (detached) targets.
    let s = t(&d.obs, &[b, c.obs_dim]);
    let act = t(&d.act, &[b, a]);
    let yt = t(&y_ref, &[b, n * f]);
    for (k, net) in l.sf.nets.iter().enumerate() {
        let loss = (net.forward(&s, &act).unwrap() - &yt)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        for (j, (v, mine)) in net.with_grads(&g.sf[k]).iter().enumerate() {
            let gr = kernels::to_vec(grads.get(v).unwrap()).unwrap();
            close(&format!("sf twin {k} param {j}"), mine, &gr, tol);
        }
    }

    // Policy loss: reparameterised samples of every head, min-twin SF on e_i.
    let (mean, ls) = l.policy.forward(&s).unwrap();
    let eps = t(&noise.policy, &[b, n, a]);
    let u = (&mean + (ls.exp().unwrap() * &eps).unwrap()).unwrap();
    let act_s = u.tanh().unwrap();
    let logp = log_pi(&act_s, &ls, &eps);
    let mut qs = Vec::new();
    for i in 0..n {
        let ai = act_s.narrow(1, i, 1).unwrap().squeeze(1).unwrap();
        let col = i * f + i;
        let q1 = l.sf.nets[0]
            .forward(&s, &ai)
            .unwrap()
            .narrow(1, col, 1)
            .unwrap();
        let q2 = l.sf.nets[1]
            .forward(&s, &ai)
            .unwrap()
            .narrow(1, col, 1)
            .unwrap();
        qs.push(q1.minimum(&q2).unwrap());
    }
    let q = Tensor::cat(&qs, 1).unwrap();
    let alpha = t(&l.alpha(), &[1, n]);
    let loss = (logp.broadcast_mul(&alpha).unwrap() - &q)
        .unwrap()
        .mean_all()
        .unwrap();
    let lv = loss.to_scalar::<f32>().unwrap();
    assert!(
        (lv - g.stats.loss_policy).abs() < 1e-4 * lv.abs().max(1.0),
        "policy loss {lv} vs {}",
        g.stats.loss_policy
    );
    let grads = loss.backward().unwrap();
    for (j, (v, mine)) in l.policy.with_grads(&g.policy).iter().enumerate() {
        let gr = kernels::to_vec(grads.get(v).unwrap()).unwrap();
        close(&format!("policy param {j}"), mine, &gr, tol);
    }

    // Temperatures: d/dlog_alpha_i of -mean(log_alpha_i (log pi + target)).
    let lp = kernels::to_vec(&logp).unwrap();
    let want: Vec<f32> = (0..n)
        .map(|i| {
            -(0..b)
                .map(|bi| lp[bi * n + i] + c.target_entropy)
                .sum::<f32>()
                / (b * n) as f32
        })
        .collect();
    close("log_alpha", &g.log_alpha, &want, 1e-5);
}

#[test]
fn gradients_match_candle_autograd_reference_target() {
    check_against_autograd(TargetAction::Mean, false, 6);
}

#[test]
fn gradients_match_candle_autograd_over_several_chunks() {
    check_against_autograd(TargetAction::Mean, false, CHUNK_ROWS + 123);
}

#[test]
fn sac_shape_gradients_match_candle_autograd() {
    check_sac_shape(TargetAction::Sample, true, 6);
    check_sac_shape(TargetAction::Sample, false, CHUNK_ROWS + 123);
    check_sac_shape(TargetAction::Mean, false, 7);
}

/// Every LayerNorm and activation switch, on both networks, through the
/// generic layer: targets, SF (Q) and policy gradients as candle's autograd
/// gives them, composition and SAC shapes.
#[test]
fn every_architecture_switch_matches_candle_autograd() {
    for arch in crate::learning::nets::tests::every_arch() {
        let mut c = cfg(TargetAction::Sample, true);
        c.arch = arch;
        // Without norms the randomised nets' SFs are large, and the sums of
        // their gradients round differently in the two implementations.
        let tol = if arch.sf.layer_norm { 1e-4 } else { 5e-4 };
        check_learner_within(learner_of(c.clone()), 9, tol);
        c.heads = 1;
        c.features = 1;
        check_learner_within(learner_of(c), 7, tol);
    }
}

/// The policy loss runs each twin's backward on the rows where it is the
/// smaller twin (`RowSet::Picked`): those rows' gradients are the all-rows
/// pass's in which the other rows carry zeros, dropout masks included, on the
/// fused kernels and on the generic layer; the other rows of the all-rows
/// pass are exact zeros. Parameter gradients need every row.
#[test]
fn picked_rows_backward_equals_the_all_rows_backward() {
    let generic = Arch {
        sf: sfcomp_core::arch::NetOptions {
            layer_norm: true,
            activation: sfcomp_core::arch::Activation::Selu,
        },
        ..Arch::REFERENCE
    };
    for arch in [Arch::REFERENCE, generic] {
        let mut c = cfg(TargetAction::Sample, false);
        c.arch = arch;
        let l = learner_of(c.clone());
        let len = 37;
        let d = data(len, &c);
        let v = NetView::of(&l.sf.nets[1]).unwrap();
        let drop = drops(0.25, 77);
        let hid = hidden(&v, Obs::Rows(&d.obs), &d.act, len, drop, true).unwrap();
        let (w, _) = v.out_row(1, 1).unwrap();
        let picked: Vec<usize> = (0..len).filter(|r| r % 3 != 1 && r % 7 != 2).collect();
        let dq_of = |r: usize| 0.3 - 0.02 * r as f32;
        let dq_all: Vec<f32> = (0..len)
            .map(|r| if picked.contains(&r) { dq_of(r) } else { 0.0 })
            .collect();
        let dq_picked: Vec<f32> = picked.iter().map(|&r| dq_of(r)).collect();
        let back = |dq: &[f32], rows: RowSet<'_>| {
            let g = GradIn::Scalar { dq, w: &w };
            let (dz0, _) = hidden_backward(&v, &hid, g, rows, drop, false).unwrap();
            crate::learning::kernels::to_vec(&dz0).unwrap()
        };
        let all = back(&dq_all, RowSet::All(len));
        let some = back(&dq_picked, RowSet::Picked(&picked));
        assert_eq!(some.len(), picked.len() * H);
        for (k, &r) in picked.iter().enumerate() {
            let want = &all[r * H..(r + 1) * H];
            close(&format!("row {r}"), &some[k * H..(k + 1) * H], want, 1e-6);
            assert!(want.iter().any(|x| *x != 0.0), "row {r} has a gradient");
        }
        for r in (0..len).filter(|r| !picked.contains(r)) {
            assert!(all[r * H..(r + 1) * H].iter().all(|x| *x == 0.0), "row {r}");
        }
        let g = GradIn::Scalar {
            dq: &dq_picked,
            w: &w,
        };
        assert!(hidden_backward(&v, &hid, g, RowSet::Picked(&picked), drop, true).is_err());
        let beyond = [0, len];
        let g = GradIn::Scalar {
            dq: &dq_picked[..2],
            w: &w,
        };
        assert!(hidden_backward(&v, &hid, g, RowSet::Picked(&beyond), drop, false).is_err());
    }
}

#[test]
fn gradients_match_candle_autograd_sampled_soft_target() {
    check_against_autograd(TargetAction::Sample, true, 6);
}

#[test]
fn targets_on_a_hand_made_batch() {
    // Output layers of the targets zeroed: psi' = their bias, whatever the input.
    let l = learner(TargetAction::Mean, false);
    let (n, f) = (3, 3);
    let biases = [
        [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
        [2.0f32, 1.0, 3.5, 4.0, 4.0, 6.0, 7.5, 8.0, 0.0],
    ];
    for (net, bias) in l.sf_target.nets.iter().zip(&biases) {
        let w = &net.fc6.weight;
        w.set(&Tensor::zeros(w.dims(), candle_core::DType::F32, &Device::Cpu).unwrap())
            .unwrap();
        net.fc6.bias.set(&t(bias, &[n * f])).unwrap();
    }
    // Two transitions: a timeout (bootstraps) and a failure (terminal).
    let obs = vec![0.1f32; 2 * 7];
    let batch = BatchRef {
        obs: &obs,
        act: &[0.0, 0.5, 0.2, -0.3],
        feat: &[-1.0, -2.0, 1.0, -0.5, 0.0, 0.0],
        next_obs: &obs,
        terminal: &[0.0, 1.0],
        weights: None,
    };
    let y = l.targets(&batch, &[0.0; 12], 0).unwrap();
    // Row 0: phi + 0.9 * min(b1, b2) per (head, feature).
    let min: Vec<f32> = (0..9).map(|j| biases[0][j].min(biases[1][j])).collect();
    for i in 0..n {
        for k in 0..f {
            let want = batch.feat[k] + 0.9 * min[i * f + k];
            assert!((y[i * f + k] - want).abs() < 1e-6, "{i} {k}");
            // Row 1 is terminal: just phi.
            assert_eq!(y[9 + i * f + k], batch.feat[3 + k]);
        }
    }
}

#[test]
fn the_sf_step_moves_targets_by_tau_toward_the_stepped_sfs() {
    let mut l = learner(TargetAction::Mean, false);
    let d = data(8, &l.cfg);
    let g = l
        .gradients(&d.batch(), &Noise::from_seed(&l.cfg, 8, 3))
        .unwrap();
    let before: Vec<Vec<f32>> = l
        .sf_target
        .vars()
        .iter()
        .map(|v| values(v).unwrap())
        .collect();
    l.step_sf(&g.sf).unwrap();
    let online: Vec<Vec<f32>> = l.sf.vars().iter().map(|v| values(v).unwrap()).collect();
    for ((t0, o), v) in before.iter().zip(&online).zip(l.sf_target.vars()) {
        let after = values(v).unwrap();
        for ((x, y), z) in t0.iter().zip(o).zip(&after) {
            assert!((z - (0.995 * x + 0.005 * y)).abs() < 1e-6);
        }
    }
}

#[test]
fn the_policy_step_uses_the_stepped_sfs() {
    // As the reference: SF step first, then the policy loss on the updated SFs.
    let c = cfg(TargetAction::Sample, false);
    let (mut l, mut m) = (learner_of(c.clone()), learner_of(c.clone()));
    let d = data(16, &c);
    l.update(&d.batch()).unwrap();
    // The same steps by hand on an identical learner.
    let seed = kernels::mix64(c.seed ^ kernels::mix64(1));
    let noise = Noise::from_seed(&c, 16, seed);
    let at_start = m.gradients(&d.batch(), &noise).unwrap();
    m.step_sf(&at_start.sf).unwrap();
    let pi = m.policy_loss(&d.batch(), &noise.policy, seed).unwrap();
    // The order matters: the SF step changes the policy's gradient.
    assert_ne!(pi.grads, at_start.policy);
    m.step_policy(&pi.grads).unwrap();
    for (x, y) in l.policy.vars().iter().zip(m.policy.vars()) {
        assert_eq!(values(x).unwrap(), values(y).unwrap());
    }
    // log_alpha steps with the log pi of the policy before its step.
    m.step_alpha(&at_start.log_alpha);
    assert_eq!(l.log_alpha, m.log_alpha);
}

#[test]
fn neighbouring_seeds_give_independent_networks() {
    // With seed + k offsets twin 2 of seed k was twin 1 of seed k + 1.
    let c = cfg(TargetAction::Mean, false);
    let of = |seed| {
        let l = Learner::new(LearnerConfig { seed, ..c.clone() }).unwrap();
        let w = |v: &Var| values(v).unwrap();
        (
            w(&l.policy.fc1.weight),
            w(&l.sf.nets[0].fc0.weight),
            w(&l.sf.nets[1].fc0.weight),
        )
    };
    for k in [0u64, 5, 41] {
        let (p0, a0, b0) = of(k);
        let (p1, a1, b1) = of(k + 1);
        assert_ne!(b0, a1, "twin 2 of seed {k} is twin 1 of seed {}", k + 1);
        assert_ne!(a0, b0);
        assert_ne!(a0, a1);
        assert_ne!(b0, b1);
        assert_ne!(p0, p1);
    }
    // And the same seed gives the same networks.
    assert_eq!(of(7), of(7));
}

#[test]
fn an_update_moves_every_parameter_group() {
    let mut l = learner(TargetAction::Sample, false);
    let d = data(8, &l.cfg);
    let p0 = values(&l.policy.fc3.weight).unwrap();
    let s0 = values(&l.sf.nets[1].fc0.weight).unwrap();
    let a0 = l.log_alpha.clone();
    let st = l.update(&d.batch()).unwrap();
    assert!(st.loss_sf.is_finite() && st.loss_policy.is_finite());
    assert_ne!(values(&l.policy.fc3.weight).unwrap(), p0);
    assert_ne!(values(&l.sf.nets[1].fc0.weight).unwrap(), s0);
    assert_ne!(l.log_alpha, a0);
    assert_eq!(
        (l.updates, l.opt_sf.t, l.opt_policy.t, l.opt_alpha.t),
        (1, 1, 1, 1)
    );
}

#[test]
fn dropout_gradient_matches_finite_differences() {
    dropout_gradient_matches_finite_differences_with(Arch::REFERENCE);
    // The generic layer's dropout: no norms, SELU.
    let plain = sfcomp_core::arch::NetOptions {
        layer_norm: false,
        activation: sfcomp_core::arch::Activation::Selu,
    };
    dropout_gradient_matches_finite_differences_with(Arch {
        sf: plain,
        ..Arch::REFERENCE
    });
}

fn dropout_gradient_matches_finite_differences_with(arch: Arch) {
    let mut c = cfg(TargetAction::Mean, false);
    c.arch = arch;
    c.dropout = 0.2;
    c.heads = 2;
    c.features = 2;
    let l = Learner::new(c.clone()).unwrap();
    randomise(&l.sf.vars(), 4);
    let d = data(5, &c);
    let y: Vec<f32> = (0..5 * 4).map(|i| (i as f32 * 0.3).sin()).collect();
    let s = t(&d.obs, &[5, 7]);
    let drop = drops(0.2, 99);
    let net = &l.sf.nets[0];
    let (_, g) = Learner::sf_grads(net, &d.batch(), &s, &y, drop).unwrap();
    let g = g.fc3_w;
    finite_differences("dropout", &net.fc3.weight, &g, || {
        Learner::sf_grads(net, &d.batch(), &s, &y, drop).unwrap().0
    });
}

/// `d loss / d w[0..4]` by central differences against `grad`.
fn finite_differences(what: &str, w: &Var, grad: &[f32], loss: impl Fn() -> f32) {
    let base = values(w).unwrap();
    for j in 0..4 {
        let h = 1e-2f32;
        let mut lw = [0.0f32; 2];
        for (k, sgn) in [1.0f32, -1.0].iter().enumerate() {
            let mut p = base.clone();
            p[j] += sgn * h;
            w.set(&t(&p, w.dims())).unwrap();
            lw[k] = loss();
        }
        w.set(&t(&base, w.dims())).unwrap();
        let fd = (lw[0] - lw[1]) / (2.0 * h);
        assert!(
            (fd - grad[j]).abs() < 2e-2 * grad[j].abs().max(0.1),
            "{what} {j}: fd {fd} vs {}",
            grad[j]
        );
    }
}

#[test]
fn without_entropy_tuning_the_temperatures_stay() {
    let mut c = cfg(TargetAction::Sample, false);
    c.entropy_tuning = false;
    let mut l = learner_of(c);
    let d = data(8, &l.cfg);
    let a0 = l.log_alpha.clone();
    let p0 = values(&l.policy.fc3.weight).unwrap();
    for _ in 0..3 {
        l.update(&d.batch()).unwrap();
    }
    assert_eq!(l.log_alpha, a0);
    assert_eq!(l.log_alpha, vec![-0.7; 3]);
    // The rest of the update still runs.
    assert_ne!(values(&l.policy.fc3.weight).unwrap(), p0);
}

/// Prioritised replay's weighted SF loss: its gradient against central
/// differences of the loss it reports, for the multi-output SFs and SAC's Q;
/// weights of 1 give the unweighted loss and gradients exactly; the rows'
/// TD errors are their mean `|psi - y|`.
#[test]
fn weighted_sf_loss_gradient_matches_finite_differences() {
    for (heads, features) in [(2, 2), (1, 1)] {
        let mut c = cfg(TargetAction::Mean, false);
        (c.heads, c.features) = (heads, features);
        let l = Learner::new(c.clone()).unwrap();
        randomise(&l.sf.vars(), 4);
        let d = data(5, &c);
        let nd = heads * features;
        let y: Vec<f32> = (0..5 * nd).map(|i| (i as f32 * 0.3).sin()).collect();
        let s = t(&d.obs, &[5, 7]);
        let net = &l.sf.nets[0];
        let weights = [0.2f32, 1.0, 0.5, 0.05, 0.8];
        let weighted = BatchRef {
            weights: Some(&weights),
            ..d.batch()
        };
        let run =
            |b: &BatchRef<'_>| Learner::sf_grads_weighted(net, b, &s, &y, [None, None]).unwrap();
        let (loss, g, errors) = run(&weighted);
        // All-1 weights are the unweighted loss, bit for bit.
        let ones = [1.0f32; 5];
        let (l1, g1, e1) = run(&BatchRef {
            weights: Some(&ones),
            ..d.batch()
        });
        let (l0, g0, e0) = run(&d.batch());
        assert_eq!((l1, &g1.fc3_w, &g1.fc6_w), (l0, &g0.fc3_w, &g0.fc6_w));
        assert!(e0.is_empty() && e1.len() == 5);
        // Each row's error, from psi itself.
        let psi = net.forward(&s, &t(&d.act, &[5, 2])).unwrap();
        let psi: Vec<f32> = psi.flatten_all().unwrap().to_vec1().unwrap();
        for r in 0..5 {
            let want: f32 = (0..nd)
                .map(|j| (psi[r * nd + j] - y[r * nd + j]).abs())
                .sum::<f32>()
                / nd as f32;
            assert!((e1[r] - want).abs() < 1e-4, "row {r}: {} vs {want}", e1[r]);
            assert_eq!(errors[r], e1[r]);
        }
        // d loss / d (fc3.weight[0, 0..4]) by central differences.
        finite_differences(
            &format!("{heads}x{features}"),
            &net.fc3.weight,
            &g.fc3_w,
            || run(&weighted).0,
        );
        assert!(loss < l0, "the weights (all <= 1) lower the loss");
    }
}

#[test]
fn an_update_with_weights_leaves_the_rows_td_errors() {
    let mut l = learner(TargetAction::Mean, false);
    let d = data(6, &l.cfg);
    l.update(&d.batch()).unwrap();
    assert!(l.td_errors.is_empty());
    let w = [1.0f32, 0.5, 0.25, 1.0, 0.5, 0.25];
    l.update(&BatchRef {
        weights: Some(&w),
        ..d.batch()
    })
    .unwrap();
    assert_eq!(l.td_errors.len(), 6);
    assert!(l.td_errors.iter().all(|e| e.is_finite() && *e > 0.0));
    // Weights of the wrong length are refused.
    let short = [1.0f32; 5];
    assert!(l
        .update(&BatchRef {
            weights: Some(&short),
            ..d.batch()
        })
        .is_err());
}
