//! The learning core learns, resumes exactly, survives NaNs, and is deterministic.

mod common;

use hwcpipe::learn::selftest;

#[test]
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
fn the_flow_reaches_both_goals_of_the_gridworld() {
    let o = selftest::run("gridworld").expect("selftest");
    let f = o.figures["flow_goal_fractions"].as_array().unwrap();
    let (l, r) = (f[0].as_f64().unwrap(), f[1].as_f64().unwrap());
    assert!(l + r >= 0.8, "flow success {}", l + r);
    assert!(l.min(r) >= 0.2, "flow uses one goal: {l} / {r}");
    let g = o.figures["gaussian_success_rate"].as_f64().unwrap();
    assert!(g >= 0.8, "gaussian success {g}");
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
    for n in ["ppo-control", "gridworld", "resume-exact", "nan-guard"] {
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
