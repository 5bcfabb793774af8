//! The learning core learns, resumes exactly, survives NaNs, and is deterministic.

mod common;

use hwcpipe::learn::selftest;

#[test]
#[ignore = "slow: trains both policy families to control (~45 s)"]
fn ppo_learns_point_mass_control_with_both_policy_families() {
    let o = selftest::run("ppo-control").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
    for family in ["gaussian", "flow"] {
        let after = o.figures[&format!("{family}_score_after")]
            .as_f64()
            .unwrap();
        assert!(after >= 0.45, "{family}: {after}");
    }
}

#[test]
#[ignore = "slow: trains the flow policy to both goals (~1-2 min)"]
fn the_flow_reaches_both_goals_of_the_gridworld() {
    // Exactly what `hwcpipe selftest gridworld` reports to a user.
    let o = selftest::run("gridworld").expect("selftest");
    assert!(o.passed, "selftest gridworld fails: {:?}", o.figures);
    let f = o.figures["flow_goal_fractions"].as_array().unwrap();
    let (l, r) = (f[0].as_f64().unwrap(), f[1].as_f64().unwrap());
    assert!(l.min(r) >= 0.2, "flow uses one goal: {l} / {r}");
}

#[test]
fn training_resumes_bit_identically_from_a_checkpoint() {
    let o = selftest::run("resume-exact").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
}

#[test]
fn the_nan_guard_restores_good_weights_and_fails_on_repeats() {
    let o = selftest::run("nan-guard").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
}

#[test]
fn training_is_identical_for_one_and_two_threads() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| selftest::run("resume-exact").expect("selftest"))
            .figures["straight_blake3"]
            .clone()
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn selftest_cli_lists_and_reports_json() {
    let ws = common::Ws::new();
    let list = ws.hw(&["selftest", "--list"]);
    assert_eq!(list.code, 0);
    for n in [
        "ppo-control",
        "gridworld",
        "dqn-chain",
        "discriminator",
        "estimator",
        "resume-exact",
        "nan-guard",
    ] {
        assert!(list.stdout.lines().any(|l| l == n), "{}", list.stdout);
    }
    let r = ws.hw(&["selftest", "resume-exact", "--json"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let v: serde_json::Value = serde_json::from_str(r.stdout.trim()).expect("json");
    assert_eq!(v["name"], "resume-exact");
    assert_eq!(v["passed"], true);
    assert!(v["figures"].is_object());
    let bad = ws.hw(&["selftest", "dance"]);
    assert_ne!(bad.code, 0);
    assert!(
        bad.stderr.contains("unknown selftest `dance`"),
        "{}",
        bad.stderr
    );
}

#[test]
fn double_dqn_solves_the_chain_optimally() {
    let o = selftest::run("dqn-chain").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
}

#[test]
fn the_wgan_critic_separates_expert_from_policy_with_unit_gradients() {
    let o = selftest::run("discriminator").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
}

#[test]
fn the_explicit_input_gradient_matches_finite_differences() {
    use hwcpipe::learn::discriminator::forward_with_input_grad;
    use hwcpipe::learn::nn::{Mlp, matrix, values};
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;
    let device = burn::tensor::Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let net = Mlp::new(&mut rng, 5, &[16, 8], 1, 1.0, &device);
    let x: Vec<f32> = (0..3 * 5)
        .map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0)
        .collect();
    let (_, g) = forward_with_input_grad(&net, matrix(x.clone(), 3, 5, &device));
    let g = values(g);
    let f = |x: &[f32]| values(net.forward(matrix(x.to_vec(), 3, 5, &device)));
    let h = 1e-2f32;
    for k in 0..x.len() {
        let (mut up, mut down) = (x.clone(), x.clone());
        up[k] += h;
        down[k] -= h;
        let row = k / 5;
        let fd = (f(&up)[row] - f(&down)[row]) / (2.0 * h);
        assert!(
            (fd - g[k]).abs() < 2e-3 * (1.0 + fd.abs()),
            "d f / d x[{k}]: explicit {} vs finite difference {fd}",
            g[k]
        );
    }
}

#[test]
fn the_estimator_pools_a_noisy_history_into_a_velocity_estimate() {
    let o = selftest::run("estimator").expect("selftest");
    assert!(o.passed, "{:?}", o.figures);
    let mae = o.figures["velocity_mae"].as_f64().unwrap();
    let single = o.figures["single_frame_mae"].as_f64().unwrap();
    assert!(mae < 0.6 * single, "{mae} vs one frame {single}");
}

#[test]
fn fourier_encoding_has_sin_and_cos_per_band() {
    // Value-major, band-minor; all sines, then all cosines.
    let e = hwcpipe::learn::estimator::fourier_encode(&[0.25, -0.5], 2);
    let pi = std::f32::consts::PI;
    let angles = [pi * 0.25, 2.0 * pi * 0.25, -pi * 0.5, -2.0 * pi * 0.5];
    let expect: Vec<f32> = angles
        .iter()
        .map(|a| a.sin())
        .chain(angles.iter().map(|a| a.cos()))
        .collect();
    assert_eq!(e.len(), expect.len());
    for (a, b) in e.iter().zip(expect) {
        assert!((a - b).abs() < 1e-6, "{e:?}");
    }
}

#[test]
fn a_history_spec_that_does_not_fit_the_observation_is_an_error() {
    use hwcpipe::learn::ppo::{HistorySpec, Ppo, PpoConfig};
    let cfg = PpoConfig {
        history: Some(HistorySpec {
            frames: 5,
            encoder: vec![32],
            merger: vec![16],
        }),
        ..PpoConfig::default()
    };
    let err = Ppo::new(cfg.clone(), 68 * 5 + 1, 10, 19, 0)
        .err()
        .expect("an error");
    assert!(format!("{err}").contains("history.frames = 5"), "{err}");
    assert!(Ppo::new(cfg, 68 * 5, 10, 19, 0).is_ok());
}

/// The fused ELU and tanh ops (one pass each way, our own exp) against burn's own `elu`
/// and `tanh`: value and gradient agree to a few ulp everywhere, at exact zeros, underflow
/// and large inputs, for a tensor big enough to be split over the pool and for a
/// transposed (strided) view.
#[test]
fn fused_activations_match_burns_in_value_and_gradient() {
    use burn::tensor::Tensor;
    use hwcpipe::learn::activation;
    use hwcpipe::learn::nn::{matrix, normal, train_device, values};
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;
    type Op = fn(Tensor<2>) -> Tensor<2>;
    let device = train_device();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (rows, cols) = (512, 256);
    let n = rows * cols;
    // Both signs, exact zeros, tiny and large magnitudes, past exp's underflow.
    let mut x: Vec<f32> = (0..n).map(|_| (3.0 * normal(&mut rng)) as f32).collect();
    for (k, v) in [
        0.0f32, -0.0, 1e-30, -1e-30, 80.0, -80.0, -87.5, -200.0, -1e-7, 1e-4,
    ]
    .iter()
    .enumerate()
    {
        x[k] = *v;
    }
    let pairs: [(&str, Op, Op); 2] = [
        (
            "elu",
            |t| burn::tensor::activation::elu(t, 1.0),
            activation::elu,
        ),
        ("tanh", |t| t.tanh(), activation::tanh),
    ];
    for (name, theirs, ours) in pairs {
        for transposed in [false, true] {
            let run = |f: Op| {
                let t = matrix(x.clone(), rows, cols, &device).require_grad();
                let input = if transposed {
                    t.clone().transpose()
                } else {
                    t.clone()
                };
                let y = f(input);
                let y = if transposed { y.transpose() } else { y };
                // A loss whose gradient differs per element, so every slope is checked.
                let w = matrix(
                    (0..n).map(|k| 1.0 + k as f32 / n as f32).collect(),
                    rows,
                    cols,
                    &device,
                );
                let grads = (y.clone() * w).sum().backward();
                let g = t.grad(&grads).expect("gradient");
                (values(y.inner()), values(g))
            };
            let (y0, g0) = run(theirs);
            let (y1, g1) = run(ours);
            // Relative, plus burn's own rounding near 0 (its elu is exp(x) - 1, which
            // loses tiny x; ours is expm1): the unit tests hold ours to f64 libm.
            // The slope 1 - y^2 near |y| = 1 turns an ulp of y into ~1.2e-7 absolute.
            let close =
                |a: f32, b: f32, abs: f32| (a - b).abs() <= 4e-7 * a.abs().max(b.abs()) + abs;
            for k in 0..n {
                let (v, s) = (y0[k], g0[k]);
                assert!(
                    close(v, y1[k], 1.2e-7),
                    "{name} at x = {}: {v} vs {}",
                    x[k],
                    y1[k]
                );
                assert!(
                    close(s, g1[k], 8e-7),
                    "{name}' at x = {}: {s} vs {}",
                    x[k],
                    g1[k]
                );
            }
            if name == "elu" {
                for k in 0..n {
                    if x[k] >= 0.0 {
                        assert_eq!(y1[k], x[k], "elu is the identity for x >= 0");
                    }
                }
            }
        }
    }
}

/// The minibatch gradient summed over parallel slices is the whole minibatch's: the
/// same losses, gradient norm and (to rounding) weights after the update, with uneven
/// slices and the estimator's masked reconstruction term in the loss.
#[test]
fn sliced_minibatch_gradients_add_up_to_the_whole_minibatch() {
    use burn::module::{Module, ModuleVisitor, Param};
    use hwcpipe::learn::estimator::{EstimatorConfig, EstimatorTargets};
    use hwcpipe::learn::nn::{normal, values};
    use hwcpipe::learn::policy::PolicySpec;
    use hwcpipe::learn::ppo::{Ppo, PpoConfig, Rollout, Schedule};
    use rand_chacha::ChaCha8Rng;
    use rand_chacha::rand_core::SeedableRng;

    struct Weights(Vec<f32>);
    impl ModuleVisitor for Weights {
        fn visit_float<const D: usize>(&mut self, p: &Param<burn::tensor::Tensor<D>>) {
            self.0.extend(values(p.val()));
        }
    }
    let (frame, frames, critic, act, envs, steps) = (10, 3, 12, 4, 7, 10);
    let obs = frame * frames;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| normal(&mut rng) as f32).collect() };
    let b = envs * steps;
    let mut r = Rollout {
        envs,
        actor_obs: draw(b * obs),
        critic_obs: draw(b * critic),
        rewards: draw(b),
        values: draw(b),
        ..Default::default()
    };
    r.dones = (0..b).map(|k| k % 9 == 4).collect();
    r.timeouts = (0..b).map(|k| k % 23 == 11).collect();
    let last = draw(envs);
    let run = |slices: usize| {
        let cfg = PpoConfig {
            policy: PolicySpec::Gaussian {
                hidden: vec![32, 16],
                init_std: 0.5,
            },
            critic_hidden: vec![32],
            estimator: Some(EstimatorConfig {
                hidden: vec![16],
                latent: 3,
                ..EstimatorConfig::default()
            }),
            epochs: 2,
            minibatches: 2,
            schedule: Schedule::Fixed,
            learning_rate: 1e-3,
            slices,
            ..PpoConfig::default()
        };
        let targets = EstimatorTargets {
            columns: vec![0, 1, 2],
            encoded_from: 2,
            frame,
        };
        let mut ppo = Ppo::with_targets(cfg, obs, critic, act, Some(targets), 11).expect("ppo");
        let mut ro = r.clone();
        let (a, lp) = ppo.act(&ro.actor_obs);
        ro.actions = a;
        ro.log_probs = lp;
        let st = ppo.update(&ro, &last).expect("update");
        let mut w = Weights(Vec::new());
        ppo.model.visit(&mut w);
        (st, w.0)
    };
    let (whole, w1) = run(1);
    for slices in [2, 3] {
        let (sliced, ws) = run(slices);
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-5 * (1.0 + a.abs()),
                "{slices} slices: {what} {a} vs {b}"
            )
        };
        close(whole.policy_loss, sliced.policy_loss, "policy loss");
        close(whole.value_loss, sliced.value_loss, "value loss");
        close(whole.entropy, sliced.entropy, "entropy");
        close(whole.kl, sliced.kl, "kl");
        close(whole.grad_norm, sliced.grad_norm, "grad norm");
        let (e1, es) = (whole.estimator_mse.unwrap(), sliced.estimator_mse.unwrap());
        close(e1, es, "estimator mse");
        let worst = w1
            .iter()
            .zip(&ws)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        // Four Adam steps of 1e-3 each: rounding-level gradient differences stay far
        // below one step.
        assert!(worst < 1e-5, "{slices} slices: weights differ by {worst}");
    }
}
