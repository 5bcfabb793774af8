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
    // The binary parses flags and hands the work to `commands`.
    m.insert("main", vec!["core", "commands"]);
    m
}

/// Modules bottom-up: each after everything it may import (then by name).
fn layer_order(allowed: &BTreeMap<&'static str, Vec<&'static str>>) -> Vec<&'static str> {
    fn depth(m: &str, allowed: &BTreeMap<&'static str, Vec<&'static str>>) -> usize {
        allowed[m]
            .iter()
            .map(|d| 1 + depth(d, allowed))
            .max()
            .unwrap_or(0)
    }
    let mut order: Vec<&'static str> = allowed.keys().copied().collect();
    order.sort_by_key(|m| (depth(m, allowed), *m));
    order
}

/// The layer table as docs/architecture.md shows it.
fn layer_table() -> String {
    let allowed = allowed();
    let mut out = String::from("| module | source | may import |\n|---|---|---|\n");
    for m in layer_order(&allowed) {
        let may = &allowed[m];
        let listed = if may.is_empty() {
            "(nothing)".to_string()
        } else {
            let mut names: Vec<&str> = layer_order(&allowed)
                .into_iter()
                .filter(|x| may.contains(x))
                .collect();
            names.dedup();
            names
                .iter()
                .map(|n| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let file = if src.join(format!("{m}.rs")).is_file() {
            format!("`src/{m}.rs`")
        } else {
            format!("`src/{m}/`")
        };
        out.push_str(&format!("| {m} | {file} | {listed} |\n"));
    }
    out
}

#[test]
fn the_architecture_page_shows_this_table() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/architecture.md");
    let text = std::fs::read_to_string(&path).expect("docs/architecture.md");
    let (begin, end) = ("<!-- layers:begin -->\n", "<!-- layers:end -->");
    let start = text.find(begin).expect("layers:begin marker") + begin.len();
    let stop = text[start..].find(end).expect("layers:end marker") + start;
    let want = layer_table();
    assert!(
        text[start..stop] == want,
        "docs/architecture.md's layer table differs from tests/layers.rs; it should read:\n{want}"
    );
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
        if module == "lib" {
            continue;
        }
        // The binary reaches the library by its crate name.
        let prefix = if module == "main" {
            "hwcpipe::"
        } else {
            "crate::"
        };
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
            while let Some(i) = rest.find(prefix) {
                let after = &rest[i + prefix.len()..];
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

/// Files a user reads or runs, and the tests: none may reach beside the repository.
fn repository_files(exts: &[&str]) -> Vec<std::path::PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("README.md"), root.join(".ci/run")];
    for dir in [
        "src",
        "tests",
        "scripts",
        "pipelines",
        "docs",
        "motions",
        "robots",
    ] {
        for entry in walkdir::WalkDir::new(root.join(dir)).into_iter().flatten() {
            let p = entry.path();
            if p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| exts.contains(&e))
            {
                files.push(p.to_path_buf());
            }
        }
    }
    files
}

#[test]
fn nothing_reads_beside_the_repository() {
    // Built from parts so this file does not match itself.
    let needle = ["..", "/shared"].concat();
    let mut found = Vec::new();
    for f in repository_files(&["rs", "toml", "md", "py", "sh"]) {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            if line.contains(&needle) {
                found.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(
        found.is_empty(),
        "the repository must run with nothing beside it (data lives in data/):\n{}",
        found.join("\n")
    );
}

#[test]
fn no_internal_issue_numbers_where_a_user_reads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut found = Vec::new();
    let readable = repository_files(&["md", "toml"])
        .into_iter()
        .filter(|f| !f.starts_with(root.join("src")) && !f.starts_with(root.join("tests")));
    for f in readable {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        for (n, line) in text.lines().enumerate() {
            let lower = line.to_lowercase();
            let mut rest = lower.as_str();
            while let Some(i) = rest.find("issue") {
                let after = rest[i + "issue".len()..].trim_start_matches([' ', '#']);
                if after.starts_with(|c: char| c.is_ascii_digit()) {
                    found.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
                    break;
                }
                rest = &rest[i + "issue".len()..];
            }
        }
    }
    assert!(
        found.is_empty(),
        "internal issue numbers mean nothing to a reader:\n{}",
        found.join("\n")
    );
}

#[test]
fn no_import_circle_inside_a_module() {
    // The graph build.rs reads for the code fingerprints: the files each file imports.
    let graph: BTreeMap<&str, Vec<&str>> = hwcpipe::stages::SOURCE_IMPORTS
        .iter()
        .map(|(f, deps)| (*f, deps.to_vec()))
        .collect();
    assert!(graph.len() > 50, "import graph of {} files", graph.len());
    let module = |f: &str| f.split('/').next().unwrap_or(f).to_string();
    let mut circles = Vec::new();
    for (&a, deps) in &graph {
        for &b in deps {
            if module(a) != module(b) {
                continue;
            }
            // A path back from b to a inside the module closes a circle.
            let mut seen = std::collections::BTreeSet::new();
            let mut todo = vec![vec![b]];
            while let Some(path) = todo.pop() {
                let last = *path.last().expect("non-empty");
                if last == a {
                    let mut shown = vec![a];
                    shown.extend(&path);
                    circles.push(shown.join(" -> "));
                    break;
                }
                if !seen.insert(last) {
                    continue;
                }
                for &next in graph.get(last).into_iter().flatten() {
                    if module(next) == module(a) {
                        let mut p = path.clone();
                        p.push(next);
                        todo.push(p);
                    }
                }
            }
        }
    }
    assert!(
        circles.is_empty(),
        "import circles (move what both files need into a file of its own):\n{}",
        circles.join("\n")
    );
}

/// The slow checks the fast tier leaves out: `file: test (reason)` for each
/// `#[ignore = "slow: ..."]` in tests/.
fn slow_tests() -> String {
    let tests = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let mut files: Vec<_> = std::fs::read_dir(&tests)
        .expect("tests/")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "rs"))
        .collect();
    files.sort();
    let mut out = String::new();
    for f in files {
        let text = std::fs::read_to_string(&f).expect("read");
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let Some(why) = line
                .trim()
                .strip_prefix("#[ignore = \"slow: ")
                .and_then(|r| r.strip_suffix("\"]"))
            else {
                continue;
            };
            let name = lines[i + 1..]
                .iter()
                .find_map(|l| l.trim().strip_prefix("fn "))
                .and_then(|l| l.split('(').next())
                .unwrap_or("?");
            let file = f.file_name().and_then(|n| n.to_str()).unwrap_or("?");
            out.push_str(&format!("- `tests/{file}`, `{name}`: {why}\n"));
        }
    }
    out
}

#[test]
fn the_testing_page_lists_every_slow_check() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/testing.md");
    let text = std::fs::read_to_string(&path).expect("docs/testing.md");
    let (begin, end) = ("<!-- slow:begin -->\n", "<!-- slow:end -->");
    let start = text.find(begin).expect("slow:begin marker") + begin.len();
    let stop = text[start..].find(end).expect("slow:end marker") + start;
    let want = slow_tests();
    assert!(
        want.lines().count() >= 5,
        "the slow tier lost its checks:\n{want}"
    );
    assert!(
        text[start..stop] == want,
        "docs/testing.md's list of slow checks differs from the #[ignore]s in tests/; it should read:\n{want}"
    );
}
