//! The layers of the library, enforced: each top-level module may import only the modules
//! listed for it (imports point down), so the science never depends on the engine or a
//! stage, and the engine knows no science. A wrong `use crate::...` fails here, naming the
//! file and line.

use std::collections::BTreeMap;
use std::path::Path;

/// Module -> the modules it may import (besides itself).
fn allowed() -> BTreeMap<&'static str, Vec<&'static str>> {
    let science_base = ["core", "robot", "record"];
    let mut m = BTreeMap::new();
    m.insert("core", vec![]);
    m.insert("numerics", vec![]);
    m.insert("robot", vec!["core"]);
    m.insert("record", vec!["core", "robot"]);
    m.insert("motion", science_base.to_vec());
    m.insert("sim", science_base.to_vec());
    m.insert("learn", vec!["core", "numerics"]);
    m.insert(
        "env",
        vec!["core", "robot", "record", "motion", "sim", "learn"],
    );
    let loops = vec![
        "core", "numerics", "robot", "record", "motion", "sim", "learn", "env",
    ];
    m.insert("train", loops.clone());
    let mut eval = loops.clone();
    eval.push("train");
    m.insert("eval", eval.clone());
    let mut artifacts = eval.clone();
    artifacts.push("eval");
    m.insert("artifacts", artifacts.clone());
    // The engine: config, DAG, keys, store, scheduler. It knows no stage kind.
    m.insert("pipeline", vec!["core"]);
    let mut upper = artifacts.clone();
    upper.extend(["artifacts", "pipeline"]);
    m.insert("report", upper.clone());
    let mut stages = upper.clone();
    stages.push("report");
    m.insert("stages", stages.clone());
    let mut top = stages.clone();
    top.push("stages");
    m.insert("bench", top.clone());
    top.push("bench");
    m.insert("commands", top);
    m
}

/// The top-level module a source file belongs to (`src/sim/world.rs` -> `sim`).
fn module_of(src: &Path, file: &Path) -> Option<String> {
    let rel = file.strip_prefix(src).ok()?;
    let first = rel.components().next()?.as_os_str().to_str()?;
    Some(first.trim_end_matches(".rs").to_string())
}

#[test]
fn imports_point_down_the_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let allowed = allowed();
    let mut wrong = Vec::new();
    let mut files = 0;
    for entry in walkdir::WalkDir::new(&src) {
        let entry = entry.expect("walk src");
        let path = entry.path();
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let module = module_of(&src, path).expect("module");
        if module == "lib" || module == "main" {
            continue;
        }
        files += 1;
        let Some(may) = allowed.get(module.as_str()) else {
            wrong.push(format!(
                "{}: module `{module}` has no place in the layer table (tests/layers.rs)",
                path.display()
            ));
            continue;
        };
        let text = std::fs::read_to_string(path).expect("read");
        for (n, line) in text.lines().enumerate() {
            let mut rest = line;
            while let Some(i) = rest.find("crate::") {
                let after = &rest[i + "crate::".len()..];
                let name: String = after
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '{')
                    .collect();
                let in_macro = rest[..i].ends_with('$');
                rest = &after[name.len()..];
                // `$crate::` inside a macro names the macro's own crate.
                if in_macro {
                    continue;
                }
                if name.starts_with('{') {
                    wrong.push(format!(
                        "{}:{}: write one `use crate::<module>::...` per module so the layers \
                         can be checked",
                        path.display(),
                        n + 1
                    ));
                    continue;
                }
                if name != module && !may.contains(&name.as_str()) {
                    wrong.push(format!(
                        "{}:{}: `{module}` imports `{name}` (it may import: {})",
                        path.display(),
                        n + 1,
                        may.join(", ")
                    ));
                }
            }
        }
    }
    assert!(
        files > 50,
        "found only {files} source files under {}",
        src.display()
    );
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_layer_check_catches_a_wrong_import() {
    // The rule itself, on a line the science must never write.
    let allowed = allowed();
    assert!(!allowed["sim"].contains(&"env"));
    assert!(!allowed["train"].contains(&"pipeline"));
    assert!(!allowed["eval"].contains(&"stages"));
    assert!(!allowed["learn"].contains(&"env"));
    assert!(!allowed["pipeline"].contains(&"stages"));
    for (module, may) in &allowed {
        for m in may {
            assert!(
                !allowed[m].contains(module),
                "{module} and {m} may import each other: a cycle"
            );
        }
    }
}
