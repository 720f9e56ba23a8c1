//! Composition rules: algebraic properties (proptest), the analytic impact
//! matrix against finite differences, and the composer's contract (errors,
//! per-robot impact state, explore mode).

use proptest::prelude::*;
use sfcomp_core::arch::{Arch, NetOptions};
use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::ModelKind;
use sfcomp_core::compose::*;
use sfcomp_core::nets::{CompositionModel, Pointer2dRegular, Pointmass2dRegular};
use sfcomp_core::rng::seeded;
use sfcomp_core::task::{EnvId, FeatureSet};

const A: usize = 2;
const H: usize = 4;

fn gaussians() -> impl Strategy<Value = ([[f32; A]; H], [[f32; A]; H])> {
    (
        prop::array::uniform4(prop::array::uniform2(-0.99f32..0.99)),
        prop::array::uniform4(prop::array::uniform2(-2.0f32..1.0)),
    )
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

proptest! {
    #[test]
    fn mcp_of_identical_gaussians_is_that_gaussian(
        mu in prop::array::uniform2(-0.99f32..0.99),
        ls in prop::array::uniform2(-2.0f32..1.0),
        g in prop::array::uniform4(0.01f32..1.0),
    ) {
        let s: f32 = g.iter().sum();
        let gating: [[f32; A]; H] = core::array::from_fn(|i| [g[i] / s; A]);
        let (m, sd) = mcp(&[mu; H], &[ls; H], &gating, false);
        for k in 0..A {
            prop_assert!(close(m[k], mu[k], 1e-5), "mean {} vs {}", m[k], mu[k]);
            prop_assert!(close(sd[k], ls[k].exp(), 1e-5), "std {} vs {}", sd[k], ls[k].exp());
        }
        // Reference mode: the same mean up to its 1e-6 regulariser.
        let (m, _) = mcp(&[mu; H], &[ls; H], &gating, true);
        for k in 0..A {
            prop_assert!(close(m[k], mu[k], 1e-4));
        }
    }

    #[test]
    fn one_hot_gating_returns_that_primitive((mu, ls) in gaussians(), h in 0usize..H) {
        let gating: [[f32; A]; H] = core::array::from_fn(|i| [if i == h { 1.0 } else { 0.0 }; A]);
        let (m, sd) = mcp(&mu, &ls, &gating, false);
        for k in 0..A {
            prop_assert!(close(m[k], mu[h][k], 1e-6));
            prop_assert!(close(sd[k], ls[h][k].exp(), 1e-5));
        }
        // MSF's gating of a one-hot task is that one-hot gating.
        let mut w = [0.0f32; H];
        w[h] = 3.0;
        let g = msf_gating(&w, false).unwrap();
        prop_assert_eq!(g, core::array::from_fn(|i| gating[i][0]));
    }

    #[test]
    fn gpi_returns_the_argmax_candidate(q in prop::array::uniform4(prop::array::uniform4(-50.0f32..50.0))) {
        let i = gpi_argmax(&q);
        let best = q.iter().flatten().fold(f32::NEG_INFINITY, |a, b| a.max(*b));
        prop_assert!(q[i].contains(&best));
        // First maximum: no earlier candidate holds it.
        prop_assert!(q[..i].iter().all(|row| !row.contains(&best)));
    }

    #[test]
    fn dacgpi_reduces_to_sfgpi_when_one_head_dominates(
        cand in prop::array::uniform4(prop::array::uniform2(-1.0f32..1.0)),
        kappa in prop::array::uniform4(prop::array::uniform2(0.0f32..1.0)),
        q in prop::array::uniform4(prop::array::uniform4(-5.0f32..5.0)),
        h in 0usize..H,
    ) {
        // Head h dominates every action component (and SF-GPI's Q).
        let mut kappa = kappa;
        let mut q = q;
        kappa[h] = [2.0; A];
        q[h][0] = 10.0;
        let (a, chosen) = dacgpi_action(&cand, &kappa);
        prop_assert_eq!(chosen, [h as u8; A]);
        prop_assert_eq!(a, cand[gpi_argmax(&q)]);
    }

    #[test]
    fn dac_equals_msf_when_kappa_is_constant_across_components(
        (mu, ls) in gaussians(),
        c in prop::array::uniform4(0.0f32..3.0),
        compat in any::<bool>(),
    ) {
        prop_assume!(c.iter().sum::<f32>() > 1e-3);
        let kappa: [[f32; A]; H] = core::array::from_fn(|j| [c[j]; A]);
        let dac = mcp(&mu, &ls, &dac_gating(&kappa, compat), compat);
        let g = msf_gating(&c, compat).unwrap();
        let msf = mcp(&mu, &ls, &core::array::from_fn(|i| [g[i]; A]), compat);
        for k in 0..A {
            prop_assert!(close(dac.0[k], msf.0[k], 1e-6) && close(dac.1[k], msf.1[k], 1e-6));
        }
    }

    #[test]
    fn advantage_sums_to_zero_over_heads(psi in prop::array::uniform4(prop::array::uniform4(prop::array::uniform4(-5.0f32..5.0)))) {
        let g = advantage(&psi);
        for f in 0..H {
            let s: f32 = g.iter().map(|head| head[f]).sum();
            prop_assert!(s.abs() < 1e-4);
        }
    }
}

fn model_blob(env: EnvId, seed: u64) -> Vec<u8> {
    model_blob_with(env, seed, Arch::REFERENCE)
}

fn model_blob_with(env: EnvId, seed: u64, arch: Arch) -> Vec<u8> {
    let mut meta = BlobMeta::new(ModelKind::Composition, env, FeatureSet::Regular).unwrap();
    meta.arch = arch;
    random_model(&meta, seed).unwrap()
}

/// Every architecture switch, the same on both networks.
fn every_arch() -> Vec<Arch> {
    NetOptions::ALL.map(|o| Arch { policy: o, sf: o }).to_vec()
}

/// The analytic Jacobian of every SF twin agrees with finite differences.
///
/// A ReLU unit whose pre-activation is within h of zero puts a kink inside the
/// difference interval; there the central difference is no derivative, but the
/// analytic value (one side's slope) still matches a one-sided difference. Every
/// entry must match the central or a one-sided difference, and most the central.
fn check_jvp_against_fd<const S: usize, const D: usize>(
    model: &CompositionModel<'_, S, 2, D>,
    obs: &[f32; S],
) {
    let cand = model.policy.forward(obs).mean;
    let h = 1e-3;
    let (mut central_ok, mut total) = (0usize, 0usize);
    for net in &model.sf.nets {
        let mut psi = [[[0.0; D]; D]; D];
        let mut dpsi = [[[[0.0; D]; D]; 2]; D];
        net.forward_jvp(obs, &cand, &mut psi, &mut dpsi);
        let mut plain = [[[0.0; D]; D]; D];
        net.forward(obs, &cand, &mut plain);
        assert_eq!(psi, plain, "forward_jvp's primal equals forward");
        for k in 0..2 {
            let shifted = |d: f32| {
                let mut a = cand;
                for c in a.iter_mut() {
                    c[k] += d;
                }
                let mut out = [[[0.0; D]; D]; D];
                net.forward(obs, &a, &mut out);
                out
            };
            let (up, dn) = (shifted(h), shifted(-h));
            for i in 0..D {
                for j in 0..D {
                    for f in 0..D {
                        let an = dpsi[i][k][j][f];
                        let central = (up[i][j][f] - dn[i][j][f]) / (2.0 * h);
                        let right = (up[i][j][f] - psi[i][j][f]) / h;
                        let left = (psi[i][j][f] - dn[i][j][f]) / h;
                        let tol = 5e-3 * (1.0 + central.abs());
                        total += 1;
                        if (an - central).abs() < tol {
                            central_ok += 1;
                        } else {
                            assert!(
                                (an - right).abs() < 3.0 * tol || (an - left).abs() < 3.0 * tol,
                                "d psi[{i}][{j}][{f}] / d a{k}: jvp {an}, fd central {central} left {left} right {right}"
                            );
                        }
                    }
                }
            }
        }
    }
    assert!(
        central_ok * 10 >= total * 9,
        "only {central_ok} of {total} entries match central differences"
    );
}

/// The impact matrix equals |central differences of psi_bar| (mean over candidates and heads of the min-twin SF).
fn check_impact_against_fd<const S: usize, const D: usize>(
    model: &CompositionModel<'_, S, 2, D>,
    obs: &[f32; S],
) {
    let cand = model.policy.forward(obs).mean;
    let mut psi = [[[0.0; D]; D]; D];
    let mut dpsi = [[[[0.0; D]; D]; 2]; D];
    model.sf.psi_min_jvp(obs, &cand, &mut psi, &mut dpsi);
    let p = impact_now(&dpsi);
    let psi_bar = |a: &[[f32; 2]; D]| -> [f32; D] {
        let mut out = [[[0.0; D]; D]; D];
        model.sf.psi_min(obs, a, &mut out);
        core::array::from_fn(|f| {
            out.iter()
                .map(|c| c.iter().map(|h| h[f]).sum::<f32>())
                .sum::<f32>()
                / (D * D) as f32
        })
    };
    let h = 1e-3;
    for k in 0..2 {
        let (mut up, mut dn) = (cand, cand);
        for i in 0..D {
            up[i][k] += h;
            dn[i][k] -= h;
        }
        let (bu, bd) = (psi_bar(&up), psi_bar(&dn));
        for f in 0..D {
            let fd = ((bu[f] - bd[f]) / (2.0 * h)).abs();
            assert!(
                (fd - p[f][k]).abs() < 5e-3 * (1.0 + fd),
                "impact[{f}][{k}]: fd {fd} vs analytic {}",
                p[f][k]
            );
        }
    }
}

#[test]
fn jacobian_and_impact_match_finite_differences() {
    for seed in 0..4 {
        let b = model_blob(EnvId::Pointmass2d, seed);
        let m = Pointmass2dRegular::from_bytes(&b).unwrap();
        let obs = [1.5, -3.0, 0.2, 0.7, -0.4, 0.9, -1.1];
        check_jvp_against_fd(&m, &obs);
        check_impact_against_fd(&m, &obs);
        let b = model_blob(EnvId::Pointer2d, seed);
        let m = Pointer2dRegular::from_bytes(&b).unwrap();
        let obs = [0.3, 0.5, -0.86, 4.0, -2.0, 0.5, 0.1, -0.4, 2.0, 0.0];
        check_jvp_against_fd(&m, &obs);
        check_impact_against_fd(&m, &obs);
    }
}

#[test]
fn every_architecture_switch_loads_and_its_jacobian_matches_finite_differences() {
    for arch in every_arch() {
        let b = model_blob_with(EnvId::Pointmass2d, 7, arch);
        let m = Pointmass2dRegular::from_bytes(&b).unwrap();
        assert_eq!(m.info.arch, arch);
        let obs = [1.5, -3.0, 0.2, 0.7, -0.4, 0.9, -1.1];
        check_jvp_against_fd(&m, &obs);
        check_impact_against_fd(&m, &obs);
        // The means-only path gives the forward's bits under every switch.
        assert_eq!(
            m.policy.means(&obs),
            m.policy.forward(&obs).mean,
            "{arch:?}"
        );
        let b = model_blob_with(EnvId::Pointer2d, 7, arch);
        let m = Pointer2dRegular::from_bytes(&b).unwrap();
        let obs = [0.3, 0.5, -0.86, 4.0, -2.0, 0.5, 0.1, -0.4, 2.0, 0.0];
        check_jvp_against_fd(&m, &obs);
        check_impact_against_fd(&m, &obs);
    }
}

#[test]
fn bad_inputs_are_errors_and_leave_state_unchanged() {
    let b = model_blob(EnvId::Pointmass2d, 1);
    let m = Pointmass2dRegular::from_bytes(&b).unwrap();
    let mut rng = seeded(1);
    let mut c = Composer::<7, 2, 6>::new(ComposeConfig::default());
    let obs = [1.0, 2.0, 0.0, 0.0, 0.0, 0.5, 0.5];
    let w = m.info.eval_nav;
    c.compose(&m, &obs, &w, Rule::Dac, Mode::Exploit, &mut rng)
        .unwrap();
    let state = *c.impact_state();
    let mut bad = obs;
    bad[3] = f32::NAN;
    for rule in Rule::ALL {
        assert_eq!(
            c.compose(&m, &bad, &w, rule, Mode::Exploit, &mut rng),
            Err(ComposeError::NonFiniteObservation { index: 3 })
        );
        let mut bw = w;
        bw[5] = f32::INFINITY;
        assert_eq!(
            c.compose(&m, &obs, &bw, rule, Mode::Explore, &mut rng),
            Err(ComposeError::NonFiniteTask { index: 5 })
        );
    }
    let neg = [1.0, -1.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.compose(&m, &obs, &neg, Rule::Msf, Mode::Exploit, &mut rng),
        Err(ComposeError::NegativeTaskWeight { index: 1 })
    );
    assert_eq!(
        c.compose(&m, &obs, &[0.0; 6], Rule::Msf, Mode::Exploit, &mut rng),
        Err(ComposeError::ZeroTask)
    );
    assert_eq!(
        c.impact_state(),
        &state,
        "errors leave the impact state alone"
    );
    // The reference's softmax gating accepts any w.
    let mut rc = Composer::<7, 2, 6>::new(ComposeConfig {
        reference_compat: true,
    });
    assert!(rc
        .compose(&m, &obs, &neg, Rule::Msf, Mode::Exploit, &mut rng)
        .is_ok());
    // Other rules accept negative weights.
    assert!(c
        .compose(&m, &obs, &neg, Rule::DacGpi, Mode::Exploit, &mut rng)
        .is_ok());
}

#[test]
fn impact_is_smoothed_per_robot_and_reset_at_episode_start() {
    let b = model_blob(EnvId::Pointer2d, 2);
    let m = Pointer2dRegular::from_bytes(&b).unwrap();
    let mut rng = seeded(1);
    let obs = [0.3, 0.5, -0.86, 4.0, -2.0, 0.5, 0.1, -0.4, 2.0, 0.0];
    let w = m.info.eval_nav;
    let mut c = Composer::<10, 2, 5>::new(ComposeConfig::default());
    c.compose(&m, &obs, &w, Rule::Dac, Mode::Exploit, &mut rng)
        .unwrap();
    let first = c.diagnostics().impact;
    // P_now from the same state: the first step uses P_now / 2, the second (P_now/2 + P_now) / 2.
    c.compose(&m, &obs, &w, Rule::Dac, Mode::Exploit, &mut rng)
        .unwrap();
    let second = c.diagnostics().impact;
    for f in 0..5 {
        for k in 0..2 {
            assert!(
                close(second[f][k], 1.5 * first[f][k], 1e-6),
                "{} vs 1.5 * {}",
                second[f][k],
                first[f][k]
            );
        }
    }
    c.reset();
    assert_eq!(c.impact_state(), &[[0.0; 2]; 5]);
    c.compose(&m, &obs, &w, Rule::Dac, Mode::Exploit, &mut rng)
        .unwrap();
    assert_eq!(c.diagnostics().impact, first);
    // SF-GPI neither needs nor touches the impact state.
    let before = *c.impact_state();
    c.compose(&m, &obs, &w, Rule::SfGpi, Mode::Exploit, &mut rng)
        .unwrap();
    assert_eq!(c.impact_state(), &before);
}

#[test]
fn explore_is_random_bounded_and_reproducible() {
    let b = model_blob(EnvId::Pointmass2d, 4);
    let m = Pointmass2dRegular::from_bytes(&b).unwrap();
    let obs = [1.0, 2.0, 0.0, 0.0, 0.0, 0.5, 0.5];
    let w = m.info.eval_nav;
    for rule in Rule::ALL {
        let run = |seed| {
            let mut rng = seeded(seed);
            let mut c = Composer::<7, 2, 6>::new(ComposeConfig::default());
            (0..20)
                .map(|_| {
                    c.compose(&m, &obs, &w, rule, Mode::Explore, &mut rng)
                        .unwrap()
                })
                .collect::<Vec<_>>()
        };
        let (a, b2, other) = (run(5), run(5), run(6));
        assert_eq!(a, b2, "{}: same seed, same actions", rule.name());
        assert_ne!(a, other, "{}: explore samples", rule.name());
        assert!(a.iter().flatten().all(|v| v.abs() < 1.0));
        let mut rng = seeded(5);
        let mut c = Composer::<7, 2, 6>::new(ComposeConfig::default());
        let e1 = c
            .compose(&m, &obs, &w, rule, Mode::Exploit, &mut rng)
            .unwrap();
        let e2 = c
            .compose(&m, &obs, &w, rule, Mode::Exploit, &mut rng)
            .unwrap();
        if !rule.uses_impact() {
            assert_eq!(e1, e2, "{}: exploit is deterministic", rule.name());
        }
    }
}

#[test]
fn paper_and_reference_gating_differ_as_documented() {
    // One-hot w: the paper's gating follows it, the reference's softmax(w / n) barely does.
    let w = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(msf_gating(&w, false).unwrap(), w);
    let g = msf_gating(&w, true).unwrap();
    assert!(
        (g[0] - 0.19111657).abs() < 1e-6 && (g[1] - 0.16177669).abs() < 1e-6,
        "{g:?}"
    );
    assert_eq!(Rule::from_name("dacgpi"), Some(Rule::DacGpi));
    assert_eq!(Rule::from_name("nope"), None);
}

/// Deterministic SF-GPI and DAC-GPI read only the policy's means: they must be
/// bit for bit the means of the full forward pass, on both deployment shapes.
#[test]
fn policy_means_are_the_forward_means_bit_for_bit() {
    fn check<const S: usize, const D: usize>(env: EnvId) {
        let blob = random_model(
            &BlobMeta::new(ModelKind::Composition, env, FeatureSet::Regular).unwrap(),
            7,
        )
        .unwrap();
        let model = CompositionModel::<S, 2, D>::from_bytes(&blob).unwrap();
        for t in 0..20 {
            let obs: [f32; S] = core::array::from_fn(|i| ((i + 3 * t) as f32 * 0.61).sin() * 3.0);
            let full = model.policy.forward(&obs).mean;
            let means = model.policy.means(&obs);
            let bits = |m: &[[f32; 2]; D]| {
                m.as_flattened()
                    .iter()
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&means), bits(&full), "{env:?} obs {t}");
        }
    }
    check::<7, 6>(EnvId::Pointmass2d);
    check::<10, 5>(EnvId::Pointer2d);
}

#[test]
fn a_non_finite_network_output_does_not_blame_the_task() {
    use sfcomp_core::compose::{ComposeError, Stage};
    for stage in [Stage::Policy, Stage::Psi] {
        let msg = ComposeError::NonFinite { stage }.to_string();
        assert!(
            msg.contains(stage.name())
                && msg.contains("networks overflow")
                && !msg.contains("scale w down"),
            "{msg}"
        );
    }
    for stage in [Stage::Q, Stage::Advantage, Stage::Action] {
        let msg = ComposeError::NonFinite { stage }.to_string();
        assert!(msg.contains("scale w down"), "{msg}");
    }
}
