//! `hwcpipe schema`: the JSON Schema of the pipeline format, generated from the types the
//! loader decodes. Every pipeline in pipelines/ validates against it in Python's
//! `jsonschema` (required where `HWCPIPE_REQUIRE_JSONSCHEMA=1`, as in CI), and
//! pipelines the loader refuses for an unknown key or a wrong type fail it too.

mod common;

use std::path::PathBuf;
use std::process::Command;

fn schema() -> serde_json::Value {
    let out = Command::new(common::bin())
        .arg("schema")
        .output()
        .expect("hwcpipe schema");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the schema is JSON")
}

/// The validator's verdict per TOML document: None where it passes, else its first error.
/// None for the whole call where `jsonschema` is not installed (and not required).
fn validate(schema: &serde_json::Value, docs: &[String]) -> Option<Vec<Option<String>>> {
    if !common::python_has("jsonschema", "HWCPIPE_REQUIRE_JSONSCHEMA") {
        return None;
    }
    let dir = tempfile::tempdir().expect("tmp");
    let schema_path = dir.path().join("schema.json");
    std::fs::write(&schema_path, schema.to_string()).expect("write");
    let mut paths = Vec::new();
    for (i, d) in docs.iter().enumerate() {
        let p = dir.path().join(format!("{i}.toml"));
        std::fs::write(&p, d).expect("write");
        paths.push(p);
    }
    let script = r#"
import json, sys, tomllib
import jsonschema
schema = json.load(open(sys.argv[1]))
jsonschema.Draft7Validator.check_schema(schema)
v = jsonschema.Draft7Validator(schema)
out = []
for p in sys.argv[2:]:
    doc = tomllib.load(open(p, "rb"))
    errs = sorted(v.iter_errors(doc), key=lambda e: list(e.absolute_path))
    out.append(None if not errs else "/".join(map(str, errs[0].absolute_path)) + ": " + errs[0].message[:300])
print(json.dumps(out))
"#;
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&schema_path)
        .args(&paths)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "jsonschema: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("json"))
}

#[test]
fn every_pipeline_in_the_repository_validates_against_the_schema() {
    let s = schema();
    // Each kind's parameters are there, with their doc text and defaults.
    let defs = &s["definitions"];
    let kinds = Command::new(common::bin())
        .args(["kinds", "--json"])
        .output()
        .expect("kinds");
    let kinds: Vec<serde_json::Value> = serde_json::from_slice(&kinds.stdout).expect("json");
    for k in &kinds {
        let name = k["kind"].as_str().expect("kind");
        assert!(
            defs[format!("stage_{name}")]["properties"].is_object(),
            "no schema for kind {name}"
        );
    }
    let init = &defs["stage_train_policy"]["properties"]["init"];
    assert!(
        init["description"]
            .as_str()
            .is_some_and(|d| d.contains("train_policy")),
        "{init}"
    );
    assert_eq!(
        defs["stage_train_policy"]["properties"]["envs"]["default"],
        64
    );

    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut names = Vec::new();
    let mut docs = Vec::new();
    for e in std::fs::read_dir(&dir).expect("pipelines") {
        let p = e.expect("entry").path();
        if p.extension().is_some_and(|x| x == "toml") {
            names.push(p.file_name().expect("name").to_string_lossy().into_owned());
            docs.push(std::fs::read_to_string(&p).expect("read"));
        }
    }
    assert!(names.len() >= 5, "{names:?}");
    let Some(verdicts) = validate(&s, &docs) else {
        return;
    };
    for (name, v) in names.iter().zip(&verdicts) {
        assert!(v.is_none(), "pipelines/{name} fails the schema: {v:?}");
    }
}

#[test]
fn the_committed_schema_is_the_one_this_build_prints() {
    let out = Command::new(common::bin())
        .arg("schema")
        .output()
        .expect("hwcpipe schema");
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("pipelines/pipeline.schema.json");
    let committed = std::fs::read_to_string(&path).expect("pipelines/pipeline.schema.json");
    assert!(
        committed == String::from_utf8_lossy(&out.stdout),
        "pipelines/pipeline.schema.json is stale: `hwcpipe schema > pipelines/pipeline.schema.json`"
    );
}

#[test]
fn unknown_keys_and_wrong_types_fail_the_schema_as_they_fail_the_loader() {
    let s = schema();
    let ok = r#"
[pipeline]
name = "t"
seed = 1
[vars]
its = 3
[defaults.train_policy]
robot = "h1"
[stages.a]
kind = "train_policy"
role = "goal_tracking"
iterations = "${its}"
env.rewards.weights.stand = 0.0
ppo.policy = { family = "gaussian", hidden = [32], init_std = 1.0 }
"#;
    let bad = [
        // An unknown stage parameter.
        ok.replace("iterations = ", "iteratons = "),
        // An unknown key deep in the env overrides.
        ok.replace("weights.stand", "weights.stnad"),
        // A wrong type.
        ok.replace("\"${its}\"", "\"many\""),
        // An unknown top-level table and an unknown kind.
        format!("{ok}\n[extra]\nx = 1\n"),
        ok.replace("kind = \"train_policy\"", "kind = \"train_polcy\""),
        // An unknown policy family.
        ok.replace("family = \"gaussian\"", "family = \"gauss\""),
    ];
    let mut docs = vec![ok.to_string()];
    docs.extend(bad.iter().cloned());
    let Some(verdicts) = validate(&s, &docs) else {
        return;
    };
    assert_eq!(
        verdicts[0], None,
        "the valid pipeline fails: {:?}",
        verdicts[0]
    );
    for (doc, v) in bad.iter().zip(&verdicts[1..]) {
        assert!(v.is_some(), "the schema accepts:\n{doc}");
    }
    // The loader refuses each of them too (with a dry run, which plans and runs nothing).
    let ws = common::Ws::new();
    ws.copy_from_repo(&["robots", "motions", "terrains"]);
    ws.write("pipelines/ok.toml", ok);
    let r = ws.hw(&["run", "pipelines/ok.toml", "--dry-run"]);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    for (i, doc) in bad.iter().enumerate() {
        let name = format!("pipelines/bad{i}.toml");
        ws.write(&name, doc);
        let r = ws.hw(&["run", &name, "--dry-run"]);
        assert_ne!(r.code, 0, "the loader accepts:\n{doc}");
    }
}
