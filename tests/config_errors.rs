//! Every kind of bad pipeline gives an error with file, line, column and key path, and
//! exit status 2; never a panic, and nothing in the store is touched.

mod common;

use common::Ws;

fn check(pipeline: &str, expect_loc: &str, expect: &[&str]) {
    let ws = Ws::new();
    ws.write("data/x.txt", "x\n");
    ws.write("pipelines/bad.toml", pipeline);
    let r = ws.hw(&["run", "pipelines/bad.toml"]);
    assert_eq!(r.code, 2, "stdout: {}\nstderr: {}", r.stdout, r.stderr);
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    let loc = format!("pipelines/bad.toml:{expect_loc}:");
    assert!(r.stderr.contains(&loc), "expected {loc} in:\n{}", r.stderr);
    for e in expect {
        assert!(r.stderr.contains(e), "expected {e:?} in:\n{}", r.stderr);
    }
    assert!(
        !ws.path(".hwcpipe/objects").exists(),
        "a bad config must not touch the store"
    );
    // status and dag report the same error.
    let s = ws.hw(&["status", "pipelines/bad.toml"]);
    assert_eq!(s.code, 2);
    assert!(s.stderr.contains(&loc), "{}", s.stderr);
}

#[test]
fn unknown_key() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"true\"\ncolour = 3\n",
        "4:1",
        &["stages.a.colour", "unknown key"],
    );
}

#[test]
fn unknown_key_in_nested_table_and_in_pipeline_header() {
    check(
        "[pipeline]\nname = \"x\"\nsede = 3\n[stages.a]\nkind = \"command\"\nrun = \"true\"\n",
        "3:1",
        &["pipeline.sede", "unknown"],
    );
}

#[test]
fn wrong_type() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = 5\n",
        "3:7",
        &["stages.a.run", "expected a string"],
    );
}

#[test]
fn wrong_type_inside_an_inline_table() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"true\"\ninputs = { f = 3 }\n",
        "4:16",
        &["stages.a.inputs.f"],
    );
}

#[test]
fn unknown_stage_kind_lists_the_known_ones() {
    check(
        "[stages.a]\nkind = \"comand\"\nrun = \"x\"\n",
        "2:8",
        &[
            "stages.a.kind",
            "unknown stage kind `comand`",
            "known kinds: command",
        ],
    );
}

#[test]
fn missing_input_file() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\ninputs = { f = \"nope/missing.txt\" }\n",
        "4:16",
        &["stages.a.inputs.f", "not found: nope/missing.txt"],
    );
}

#[test]
fn missing_extends_file() {
    check(
        "[pipeline]\nextends = \"base.toml\"\n[stages.a]\nkind = \"command\"\nrun = \"x\"\n",
        "2:11",
        &["pipeline.extends", "not found"],
    );
}

#[test]
fn dangling_stage_reference() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\ninputs = { f = \"@zzz/out.txt\" }\n",
        "4:16",
        &["stages.a.inputs.f", "no stage named `zzz`"],
    );
}

#[test]
fn dangling_needs() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\nneeds = [\"data\", \"b\"]\n",
        "4:10",
        &["stages.a.needs[0]", "no stage named `data`"],
    );
}

#[test]
fn cycle_is_named_in_full() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\nneeds = [\"c\"]\n\n[stages.b]\nkind = \"command\"\nrun = \"x\"\ninputs = { q = \"@a\" }\n\n[stages.c]\nkind = \"command\"\nrun = \"x\"\nneeds = [\"b\"]\n",
        "4:10",
        &["dependency cycle: a -> b -> c -> a", "stages.a.needs[0]"],
    );
}

#[test]
fn self_cycle() {
    check(
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\nneeds = [\"a\"]\n",
        "4:10",
        &["dependency cycle: a -> a"],
    );
}

#[test]
fn toml_syntax_error() {
    check("[stages.a\nkind = \"command\"\n", "1:10", &["invalid TOML"]);
}

#[test]
fn missing_kind() {
    check(
        "[stages.a]\nrun = \"x\"\n",
        "1:9",
        &["missing key `kind`", "known stage kinds"],
    );
}

#[test]
fn errors_from_an_extended_file_name_that_file() {
    let ws = Ws::new();
    ws.write(
        "pipelines/base.toml",
        "[stages.a]\nkind = \"command\"\nrun = \"x\"\nbogus = 1\n",
    );
    ws.write(
        "pipelines/child.toml",
        "[pipeline]\nextends = \"base.toml\"\n",
    );
    let r = ws.hw(&["run", "pipelines/child.toml"]);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr
            .contains("pipelines/base.toml:4:1: stages.a.bogus: unknown key"),
        "{}",
        r.stderr
    );
}

#[test]
fn missing_pipeline_file_is_a_clear_error() {
    let ws = Ws::new();
    let r = ws.hw(&["run", "pipelines/nope.toml"]);
    assert_eq!(r.code, 2);
    assert!(
        r.stderr.contains("cannot read pipeline") && r.stderr.contains("nope.toml"),
        "{}",
        r.stderr
    );
}

#[test]
fn a_bad_edit_after_a_good_run_loses_nothing() {
    let ws = common::diamond();
    ws.run_ok(&["pipelines/diamond.toml"]);
    let lock = ws.read("pipelines/diamond.lock");
    ws.write(
        "pipelines/diamond.toml",
        &common::DIAMOND.replace(
            "kind = \"command\"\nrun = \"cat $HWCPIPE_IN_B",
            "kind = \"nope\"\nrun = \"cat $HWCPIPE_IN_B",
        ),
    );
    let r = ws.hw(&["run", "pipelines/diamond.toml"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert_eq!(ws.read("pipelines/diamond.lock"), lock);
    assert_eq!(ws.hw(&["verify"]).code, 0);
}

/// Flag values out of range are refused before anything runs (clap's exit status 2),
/// naming the flag and the value: a non-finite or negative push was ignored or gave NaN
/// resets, `--jobs 0` was accepted.
#[test]
fn bad_flag_values_are_refused_with_the_flag_named() {
    let ws = Ws::new();
    let cases: &[(&[&str], &str)] = &[
        (
            &["rollout", "--robot", "h1", "--push", "nan"],
            "not a finite number",
        ),
        (
            &["rollout", "--robot", "h1", "--push", "inf"],
            "not a finite number",
        ),
        (&["rollout", "--robot", "h1", "--push=-5"], "is negative"),
        (
            &["rollout", "--robot", "h1", "--seconds", "0"],
            "must be positive",
        ),
        (
            &["rollout", "--robot", "h1", "--envs", "0"],
            "must be at least 1",
        ),
        (
            &["run", "pipelines/x.toml", "--jobs", "0"],
            "must be at least 1",
        ),
        (&["run", "pipelines/x.toml", "--grace=-1"], "is negative"),
        (&["bench", "env", "--envs", "0"], "must be at least 1"),
    ];
    for (args, expect) in cases {
        let r = ws.hw(args);
        assert_eq!(r.code, 2, "{args:?}: exit {}\n{}", r.code, r.stderr);
        let flag = args
            .iter()
            .rev()
            .find(|a| a.starts_with("--"))
            .map(|a| a.split('=').next().unwrap_or(a))
            .unwrap_or_default();
        assert!(
            r.stderr.contains(expect) && r.stderr.contains(flag),
            "{args:?}: expected {expect:?} and {flag} in:\n{}",
            r.stderr
        );
        assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
    }
}

#[test]
fn stage_settings_are_checked_when_the_pipeline_loads() {
    // A misspelled reward term and out-of-range learner settings fail `--dry-run` with
    // their lines, before any stage runs.
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "terrains"]);
    ws.write(
        "pipelines/p.toml",
        "[stages.t]\nkind = \"train_policy\"\nrole = \"goal_tracking\"\nrobot = \"h1\"\n\
         terrain = \"flat\"\nenvs = 4\niterations = 2\nenv.rewards.weights.alvie = 1.0\ndiscriminator.reward_scale = -1.0\n\
         \n[stages.s]\nkind = \"train_selector\"\nrobot = \"h1\"\ngoal_tracking = \"@t\"\n\
         recovery = \"@t\"\nenvs = 4\nsteps = 10\ndqn.gamma = 1.5\n",
    );
    let r = ws.hw(&["run", "pipelines/p.toml", "--dry-run"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    for (loc, msg) in [
        ("pipelines/p.toml:8:", "unknown reward term"),
        ("pipelines/p.toml:9:", "reward_scale: must be a number >= 0"),
        ("pipelines/p.toml:18:", "gamma: a discount lies in [0, 1]"),
    ] {
        assert!(r.stderr.contains(loc), "expected {loc} in {}", r.stderr);
        assert!(r.stderr.contains(msg), "expected {msg:?} in {}", r.stderr);
    }
}
