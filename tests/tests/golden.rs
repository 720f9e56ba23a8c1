//! The core reproduces the published implementation on its own golden outputs
//! (`tests/data/golden`, see its README): every network output, intermediate
//! and composed exploit action, in reference-compatible mode, within 1e-5
//! (absolute, relative above magnitude 1).

use serde_json::Value;
use sfcomp_core::compose::{ComposeConfig, Composer, Mode, Rule};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::rng::seeded;
use sfcomp_core::Kernel;
use sfcomp_tests::{assert_close, flat, load_golden};

const TOL: f32 = 1e-5;

fn arr<const N: usize>(v: &Value) -> [f32; N] {
    let f = flat(v);
    f.try_into().expect("length")
}

fn check_cases<const S: usize, const A: usize, const D: usize>(set: &str) {
    let g = load_golden(set);
    let model = CompositionModel::<S, A, D>::from_bytes(&g.blob).expect("golden blob loads");
    let cases = g.json["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 32);
    let mut rng = seeded(0);
    for case in cases {
        let idx = case["index"].as_u64().unwrap();
        let obs: [f32; S] = arr(&case["obs"]);
        let w: [f32; D] = arr(&case["w"]);
        let tag = |what: &str| format!("{set} case {idx} {what}");
        // The golden `case[key]`, within TOL.
        let check = |key: &str, got: &[f32]| assert_close(&tag(key), got, &flat(&case[key]), TOL);

        let pi = model.policy.forward(&obs);
        check("policy_mean", pi.mean.as_flattened());
        check("policy_log_std", pi.log_std.as_flattened());

        for (k, key) in ["sf1", "sf2"].iter().enumerate() {
            let mut psi = [[[0.0; D]; D]; D];
            model.sf.nets[k].forward(&obs, &pi.mean, &mut psi);
            check(key, psi.as_flattened().as_flattened());
        }
        let mut psi = [[[0.0; D]; D]; D];
        model.sf.psi_min(&obs, &pi.mean, &mut psi);
        check("sf_min", psi.as_flattened().as_flattened());

        let actions = &case["actions"];
        for rule in Rule::ALL {
            let mut c = Composer::<S, A, D>::new(ComposeConfig {
                reference_compat: true,
            });
            let a = c
                .compose(&model, &obs, &w, rule, Mode::Exploit, &mut rng)
                .unwrap_or_else(|e| panic!("{}: {e}", tag(rule.name())));
            assert_close(&tag(rule.name()), &a, &flat(&actions[rule.name()]), TOL);
            let d = c.diagnostics();
            match rule {
                Rule::SfGpi => {
                    // q = psi . w: psi's rounding (checked at 1e-5 above) scales with |w| (up to 10).
                    let w_max = w.iter().fold(1.0f32, |m, v| m.max(v.abs()));
                    assert_close(
                        &tag("q"),
                        d.q.as_flattened(),
                        &flat(&case["q"]),
                        TOL * w_max,
                    );
                    let want = case["sfgpi_candidate_index"].as_u64().unwrap() as u8;
                    assert_eq!(d.chosen, [want; A], "{}", tag("sfgpi_candidate_index"));
                }
                Rule::Msf => {
                    let g: Vec<f32> = d.gating.iter().map(|row| row[0]).collect();
                    check("msf_gating", &g);
                    check("msf_composed_std", &d.composed_std);
                }
                Rule::Sfcpi => {
                    let g: Vec<f32> = d.gating.iter().map(|row| row[0]).collect();
                    check("sfcpi_gating", &g);
                    check("sfcpi_composed_std", &d.composed_std);
                }
                Rule::Dac | Rule::DacGpi => {
                    check("impact", d.impact.as_flattened());
                    check("advantage", d.advantage.as_flattened());
                    check("kappa", d.kappa.as_flattened());
                    // The composer keeps the smoothed impact for the next step.
                    assert_eq!(c.impact_state(), &d.impact);
                    if rule == Rule::Dac {
                        check("dac_gating", d.gating.as_flattened());
                        check("dac_composed_std", &d.composed_std);
                    } else {
                        let want: Vec<u8> = flat(&case["dacgpi_head_index"])
                            .iter()
                            .map(|v| *v as u8)
                            .collect();
                        assert_eq!(d.chosen.to_vec(), want, "{}", tag("dacgpi_head_index"));
                    }
                }
            }
        }
    }
}

#[test]
fn pm2d_regular_matches_reference() {
    check_cases::<7, 2, 6>("pm2d_regular");
}

#[test]
fn ptr2d_regular_matches_reference() {
    check_cases::<10, 2, 5>("ptr2d_regular");
}

#[test]
fn pm2d_simple_matches_reference() {
    check_cases::<7, 2, 2>("pm2d_simple");
}

/// Every copy of the matrix kernel this CPU runs (portable, AVX2, AVX-512; see
/// `sfcomp_core::Kernel`) reproduces the reference, not only the one picked by
/// default. The kernel is process-wide; the other tests of this file may run
/// on any of them meanwhile, and each must pass on all.
#[test]
fn every_kernel_matches_reference() {
    let kernels: Vec<Kernel> = Kernel::ALL
        .into_iter()
        .filter(|k| k.is_supported())
        .collect();
    let default = Kernel::active();
    for &k in &kernels {
        k.select().expect("a supported kernel can be selected");
        assert_eq!(Kernel::active(), k);
        eprintln!("golden cases on the {k} kernel ({:?})", k.arithmetic());
        check_cases::<7, 2, 6>("pm2d_regular");
        check_cases::<10, 2, 5>("ptr2d_regular");
        check_cases::<7, 2, 2>("pm2d_simple");
    }
    default.select().unwrap();
}

/// Six consecutive DAC / DAC-GPI steps of one robot: the smoothed impact state
/// carries over from step to step exactly as in the reference.
#[test]
fn pm2d_regular_temporal_sequence_matches_reference() {
    let g = load_golden("pm2d_regular");
    let model = CompositionModel::<7, 2, 6>::from_bytes(&g.blob).unwrap();
    let seq = &g.json["sequence"];
    let w: [f32; 6] = arr(&seq["w"]);
    let mut rng = seeded(0);
    for rule in [Rule::Dac, Rule::DacGpi] {
        let mut c = Composer::<7, 2, 6>::new(ComposeConfig {
            reference_compat: true,
        });
        for step in seq["steps"].as_array().unwrap() {
            let t = step["t"].as_u64().unwrap();
            let s = &step[rule.name()];
            let tag = |what: &str| format!("sequence {} t={t} {what}", rule.name());
            // The golden `s[key]`, within TOL.
            let check = |key: &str, got: &[f32]| assert_close(&tag(key), got, &flat(&s[key]), TOL);
            let obs: [f32; 7] = arr(&step["obs"]);
            check("prev_impact", c.impact_state().as_flattened());
            let a = c
                .compose(&model, &obs, &w, rule, Mode::Exploit, &mut rng)
                .unwrap();
            let d = c.diagnostics();
            check("impact", d.impact.as_flattened());
            check("advantage", d.advantage.as_flattened());
            check("kappa", d.kappa.as_flattened());
            check("action", &a);
            if rule == Rule::Dac {
                check("gating", d.gating.as_flattened());
                check("composed_std", &d.composed_std);
            } else {
                let want: Vec<u8> = flat(&s["head_index"]).iter().map(|v| *v as u8).collect();
                assert_eq!(d.chosen.to_vec(), want, "{}", tag("head_index"));
            }
        }
    }
}
