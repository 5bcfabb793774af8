//! Pipelines that compose: `[vars]`, `[defaults.<kind>]`, a stage `matrix` with explicit
//! seeds, and `extends`; the expanded stages run, cache and report errors like written ones.

mod common;

use common::Ws;

const MATRIX: &str = r#"
[pipeline]
name = "grid"
seed = 3

[vars]
greeting = "hello"
opts = { loud = true, times = 2 }

[defaults.command]
params = { shared = "from-defaults", label = "default", who = "${greeting}" }

[stages.make]
kind = "command"
matrix = { size = [1, 2], mode = [{ name = "fast", k = 10 }, { name = "slow", k = 20 }] }
seed = "${size}"
run = "echo $HWCPIPE_PARAM_SHARED $HWCPIPE_PARAM_LABEL $HWCPIPE_PARAM_K $HWCPIPE_SEED > out.txt"
params = { label = "${greeting}-${size}-${mode.name}", k = "${mode.k}", loud = "${opts.loud}" }

[stages.join]
kind = "command"
run = "cat $HWCPIPE_IN_A $HWCPIPE_IN_B > all.txt"
inputs = { a = "@make_1_fast/out.txt", b = "@make_2_slow/out.txt" }
"#;

#[test]
fn a_matrix_expands_into_stages_with_their_own_seeds_and_defaults_under_them() {
    let ws = Ws::new();
    ws.write("pipelines/grid.toml", MATRIX);
    let dag = ws.hw(&["dag", "pipelines/grid.toml", "--json"]);
    assert_eq!(dag.code, 0, "{}", dag.stderr);
    let v: serde_json::Value = serde_json::from_str(&dag.stdout).expect("json");
    let mut ids: Vec<&str> = v["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .map(|s| s["stage"].as_str().expect("id"))
        .collect();
    ids.sort();
    assert_eq!(
        ids,
        [
            "join",
            "make_1_fast",
            "make_1_slow",
            "make_2_fast",
            "make_2_slow"
        ]
    );
    let stage = |id: &str| {
        v["stages"]
            .as_array()
            .expect("stages")
            .iter()
            .find(|s| s["stage"] == id)
            .cloned()
            .expect("stage")
    };
    let s = stage("make_2_slow");
    // Whole-string references keep the value's type; partial ones insert its text.
    assert_eq!(s["params"]["params"]["k"], 20);
    assert_eq!(s["params"]["params"]["loud"], true);
    assert_eq!(s["params"]["params"]["label"], "hello-2-slow");
    // Defaults go under the stage: its own keys win, the rest stay.
    assert_eq!(s["params"]["params"]["shared"], "from-defaults");
    // Defaults are templates too.
    assert_eq!(s["params"]["params"]["who"], "hello");
    assert!(s["params"].get("matrix").is_none());

    ws.run_ok(&["pipelines/grid.toml"]);
    let out = ws.read("pipelines/grid.lock");
    assert!(out.contains("make_2_slow"), "{out}");
    let show = ws.hw(&["show", "pipelines/grid.toml", "join", "--json"]);
    assert_eq!(show.code, 0, "{}", show.stderr);
    let shown: serde_json::Value = serde_json::from_str(&show.stdout).expect("json");
    let dir = shown["path"].as_str().expect("output path");
    let text = std::fs::read_to_string(std::path::Path::new(dir).join("all.txt")).expect("all");
    // The explicit seed is the stage's seed, whatever its id.
    assert_eq!(
        text,
        "from-defaults hello-1-fast 10 1\nfrom-defaults hello-2-slow 20 2\n"
    );
    // Cached on a second run; an override of one instance reruns only it (and join).
    let again = ws.run_ok(&["pipelines/grid.toml"]);
    assert_eq!(again.with_status("cached").len(), 5, "{}", again.stdout);
    let one = ws.run_ok(&[
        "pipelines/grid.toml",
        "--set",
        "stages.make_1_fast.params.shared=\"override\"",
    ]);
    assert_eq!(
        one.with_status("ran"),
        ["join", "make_1_fast"],
        "{}",
        one.stdout
    );
}

fn expect_error(pipeline: &str, loc: &str, message: &str) {
    let ws = Ws::new();
    ws.write("pipelines/bad.toml", pipeline);
    let r = ws.hw(&["dag", "pipelines/bad.toml"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains(&format!("pipelines/bad.toml:{loc}:")),
        "expected {loc} in {}",
        r.stderr
    );
    assert!(
        r.stderr.contains(message),
        "expected {message:?} in {}",
        r.stderr
    );
}

#[test]
fn template_errors_point_at_the_template() {
    expect_error(
        "[stages.a]\nkind = \"command\"\nrun = \"echo ${nope}\"\n",
        "3:7",
        "unknown variable `${nope}`",
    );
    expect_error(
        "[stages.a]\nkind = \"command\"\nmatrix = { x = [] }\nrun = \"true\"\n",
        "3:16",
        "an empty matrix axis makes no stages",
    );
    expect_error(
        "[stages.a]\nkind = \"command\"\nmatrix = { x = [{ k = 1 }] }\nrun = \"true\"\n",
        "3:17",
        "needs a `name`",
    );
    expect_error(
        "[vars]\nt = { a = 1 }\n[stages.a]\nkind = \"command\"\nrun = \"echo ${t}x\"\n",
        "5:7",
        "only a whole-string reference",
    );
    expect_error(
        "[stages.a]\nkind = \"command\"\nseed = -1\nrun = \"true\"\n",
        "3:8",
        "non-negative integer",
    );
}

#[test]
fn the_g1_pipelines_are_the_h1_ones_with_another_robot() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dag = |name: &str| {
        let r = common::Ws::new().hw(&[
            "--root",
            repo.to_str().expect("utf8"),
            "dag",
            &format!("pipelines/{name}.toml"),
            "--json",
        ]);
        assert_eq!(r.code, 0, "{name}: {}", r.stderr);
        serde_json::from_str::<serde_json::Value>(&r.stdout).expect("json")
    };
    for (h1, g1) in [("h1_hwcloco", "g1_hwcloco"), ("retarget_h1", "retarget_g1")] {
        let (a, b) = (dag(h1), dag(g1));
        let a = a
            .to_string()
            .replace("\"h1\"", "\"ROBOT\"")
            .replace("h1_hwcloco", "X");
        let b = b
            .to_string()
            .replace("\"g1\"", "\"ROBOT\"")
            .replace("g1_hwcloco", "X");
        let strip = |s: String| s.replace("retarget-h1", "R").replace("retarget-g1", "R");
        assert_eq!(strip(a), strip(b), "{h1} and {g1} differ beyond the robot");
    }
    // nfpo_vs_ppo: robot x family x seed training stages, each seeded explicitly.
    let v = dag("nfpo_vs_ppo");
    let stages = v["stages"].as_array().expect("stages");
    assert_eq!(stages.len(), 14);
    assert!(stages.iter().any(|s| s["stage"] == "train_g1_lower_nfpo_3"));
}
