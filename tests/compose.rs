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
    // Besides the robot, the HWC-LoCo pipelines differ in the domain randomization the
    // official code gives each robot (G1: Kp, Kd x [0.8, 1.2], motors [0.9, 1.1]).
    fn without_randomization(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.remove("randomization");
                m.values_mut().for_each(without_randomization);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(without_randomization),
            _ => {}
        }
    }
    let g1_kp = dag("g1_hwcloco")["stages"]
        .as_array()
        .expect("stages")
        .iter()
        .find(|s| s["stage"] == "goal_tracking")
        .map(|s| s["params"]["env"]["randomization"]["kp"].clone());
    assert_eq!(g1_kp, Some(serde_json::json!([0.8, 1.2])));
    for (h1, g1) in [("h1_hwcloco", "g1_hwcloco"), ("retarget_h1", "retarget_g1")] {
        let (mut a, mut b) = (dag(h1), dag(g1));
        without_randomization(&mut a);
        without_randomization(&mut b);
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
    // nfpo_vs_ppo: robot x family x seed training stages, each seeded explicitly, an
    // evaluation per robot and the report.
    let v = dag("nfpo_vs_ppo");
    let stages = v["stages"].as_array().expect("stages");
    assert_eq!(stages.len(), 15);
    assert!(stages.iter().any(|s| s["stage"] == "report"));
    assert!(stages.iter().any(|s| s["stage"] == "train_g1_lower_nfpo_3"));
}

const WRITTEN_OUT: &str = r#"
[pipeline]
name = "frag"
seed = 4

[defaults.command]
params = { from = "defaults", level = "defaults", kept = "defaults" }

[stages.a]
kind = "command"
run = "echo $HWCPIPE_PARAM_FROM $HWCPIPE_PARAM_LEVEL > out.txt"
params = { from = "own", level = "later", kept = "defaults", base = "yes", who = "hello-1", list = [3] }
matrix = { n = [1] }

[stages.b]
kind = "command"
run = "cat $HWCPIPE_IN_A > b.txt"
inputs = { a = "@a_1/out.txt" }
params = { from = "defaults", level = "earlier", kept = "defaults", base = "yes", list = [1, 2] }
"#;

/// WRITTEN_OUT with the shared keys in fragments: `base` used by `earlier`, and `a`
/// stacking two fragments that both set `params.level` and `params.list`.
const WITH_FRAGMENTS: &str = r#"
[pipeline]
name = "frag"
seed = 4

[vars]
greeting = "hello"

[defaults.command]
params = { from = "defaults", level = "defaults", kept = "defaults" }

[fragments.base]
params.base = "yes"
params.from = "base"

[fragments.earlier]
use = ["base"]
params.level = "earlier"
params.from = "defaults"
params.list = [1, 2]

[fragments.later]
kind = "command"
params = { level = "later", who = "${greeting}-${n}", list = [3] }

[stages.a]
use = ["earlier", "later"]
run = "echo $HWCPIPE_PARAM_FROM $HWCPIPE_PARAM_LEVEL > out.txt"
params.from = "own"
matrix = { n = [1] }

[stages.b]
kind = "command"
use = ["earlier"]
run = "cat $HWCPIPE_IN_A > b.txt"
inputs = { a = "@a_1/out.txt" }
"#;

fn dag_json(ws: &Ws, file: &str) -> serde_json::Value {
    let r = ws.hw(&["dag", file, "--json"]);
    assert_eq!(r.code, 0, "{file}: {}", r.stderr);
    let mut v: serde_json::Value = serde_json::from_str(&r.stdout).expect("json");
    v["description"] = serde_json::Value::Null;
    v
}

#[test]
fn fragments_stack_in_order_over_defaults_under_the_stage() {
    let ws = Ws::new();
    ws.write("pipelines/frag.toml", WITH_FRAGMENTS);
    let v = dag_json(&ws, "pipelines/frag.toml");
    let stage = |id: &str| {
        v["stages"]
            .as_array()
            .expect("stages")
            .iter()
            .find(|s| s["stage"] == id)
            .cloned()
            .unwrap_or_else(|| panic!("no stage {id} in {v}"))
    };
    let a = stage("a_1");
    // The later fragment wins over the earlier one; the stage's own key over both;
    // fragments over defaults; what nothing overrides stays.
    assert_eq!(a["params"]["params"]["level"], "later");
    assert_eq!(a["params"]["params"]["from"], "own");
    assert_eq!(a["params"]["params"]["kept"], "defaults");
    // A fragment's own `use` goes under it: `base` reaches `a` through `earlier`.
    assert_eq!(a["params"]["params"]["base"], "yes");
    // Arrays are replaced whole; fragment strings are templates of the stage.
    assert_eq!(a["params"]["params"]["list"], serde_json::json!([3]));
    assert_eq!(a["params"]["params"]["who"], "hello-1");
    assert!(a["params"].get("use").is_none(), "{a}");
    let b = stage("b");
    assert_eq!(b["params"]["params"]["from"], "defaults");
    assert_eq!(b["params"]["params"]["level"], "earlier");
    assert!(b["params"].get("use").is_none(), "{b}");
}

#[test]
fn a_pipeline_with_fragments_has_the_stage_keys_of_the_one_written_out() {
    let ws = Ws::new();
    ws.write("pipelines/frag.toml", WITH_FRAGMENTS);
    ws.write("pipelines/out.toml", WRITTEN_OUT);
    assert_eq!(
        dag_json(&ws, "pipelines/frag.toml"),
        dag_json(&ws, "pipelines/out.toml")
    );
    let written = ws.run_ok(&["pipelines/out.toml"]);
    assert_eq!(
        written.with_status("ran"),
        ["a_1", "b"],
        "{}",
        written.stdout
    );
    // The same keys: everything is cached.
    let composed = ws.run_ok(&["pipelines/frag.toml"]);
    assert_eq!(
        composed.with_status("cached"),
        ["a_1", "b"],
        "{}",
        composed.stdout
    );
    let key_of = |lock: &str| -> Vec<String> {
        ws.read(lock)
            .lines()
            .filter(|l| l.starts_with("key = "))
            .map(str::to_string)
            .collect()
    };
    assert_eq!(key_of("pipelines/frag.lock"), key_of("pipelines/out.lock"));
}

#[test]
fn an_included_file_of_fragments_is_shared_by_pipelines() {
    let ws = Ws::new();
    ws.write(
        "pipelines/fragments/common.toml",
        "[fragments.greet]\nkind = \"command\"\nrun = \"echo hi > out.txt\"\nparams.who = \"shared\"\n",
    );
    ws.write(
        "pipelines/p.toml",
        "[pipeline]\ninclude = [\"fragments/common.toml\"]\n\
         [fragments.greet]\nparams.who = \"mine\"\n\
         [stages.a]\nuse = [\"greet\"]\n",
    );
    let v = dag_json(&ws, "pipelines/p.toml");
    let a = &v["stages"][0];
    assert_eq!(a["stage"], "a");
    assert_eq!(a["params"]["run"], "echo hi > out.txt");
    // The file's own fragment of the same name goes over the included one.
    assert_eq!(a["params"]["params"]["who"], "mine");
}

#[test]
fn fragment_errors_point_at_the_use_entry_or_the_fragment() {
    expect_error(
        "[fragments.f]\nparams.x = 1\n[stages.a]\nkind = \"command\"\nrun = \"true\"\nuse = [\"f\", \"nope\"]\n",
        "6:13",
        "stages.a.use[1]: unknown fragment `nope`",
    );
    expect_error(
        "[stages.a]\nkind = \"command\"\nrun = \"true\"\nuse = [\"nope\"]\n",
        "4:8",
        "no [fragments.<name>] tables are defined here",
    );
    expect_error(
        "[fragments.x]\nuse = [\"y\"]\n[fragments.y]\nuse = [\"x\"]\n\
         [stages.a]\nkind = \"command\"\nrun = \"true\"\nuse = [\"x\"]\n",
        "4:8",
        "fragments.y.use[0]: fragment cycle: x -> y -> x",
    );
    expect_error(
        "[fragments]\nwalk = 3\n[stages.a]\nkind = \"command\"\nrun = \"true\"\n",
        "2:8",
        "fragments.walk: expected a table of stage keys, found integer",
    );
    expect_error(
        "[fragments.f]\nparams.x = 1\n[stages.a]\nkind = \"command\"\nrun = \"true\"\nuse = \"f\"\n",
        "6:7",
        "stages.a.use: expected an array of fragment names, found string",
    );
    expect_error(
        "[pipeline]\ninclude = [\"missing.toml\"]\n[stages.a]\nkind = \"command\"\nrun = \"true\"\n",
        "2:12",
        "pipeline.include[0]: file not found: pipelines/missing.toml",
    );
}

#[test]
fn an_included_file_holds_only_fragments() {
    let ws = Ws::new();
    ws.write(
        "pipelines/lib.toml",
        "[fragments.f]\nparams.x = 1\n\n[stages.b]\nkind = \"command\"\n",
    );
    ws.write(
        "pipelines/bad.toml",
        "[pipeline]\ninclude = [\"lib.toml\"]\n[stages.a]\nkind = \"command\"\nrun = \"true\"\n",
    );
    let r = ws.hw(&["dag", "pipelines/bad.toml"]);
    assert_eq!(r.code, 2, "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains("pipelines/lib.toml:4:2:")
            && r.stderr
                .contains("an included file holds only [fragments.<name>] tables"),
        "{}",
        r.stderr
    );
}
