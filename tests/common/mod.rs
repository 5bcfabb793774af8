//! A temporary workspace driven through the real `hwcpipe` binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub struct Ws {
    pub dir: tempfile::TempDir,
}

/// The longest a single `hwcpipe` command of a test may take: far above the slowest (a
/// short training, about a minute on 2 cores), far below CI's limit.
pub const HW_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(900);

pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

impl From<Output> for Run {
    fn from(out: Output) -> Run {
        Run {
            code: out.status.code().unwrap_or(-1),
            stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        }
    }
}

impl Run {
    /// (status, stage) of each `hwcpipe run` line.
    pub fn lines(&self) -> Vec<(String, String)> {
        self.stdout
            .lines()
            .filter_map(|l| {
                let mut it = l.split_whitespace();
                Some((it.next()?.to_string(), it.next()?.to_string()))
            })
            .collect()
    }

    pub fn status_of(&self, stage: &str) -> Option<String> {
        self.lines()
            .into_iter()
            .find(|(_, s)| s == stage)
            .map(|(st, _)| st)
    }

    /// Stages with the given status, sorted.
    pub fn with_status(&self, status: &str) -> Vec<String> {
        let mut v: Vec<String> = self
            .lines()
            .into_iter()
            .filter(|(st, _)| st == status)
            .map(|(_, s)| s)
            .collect();
        v.sort();
        v
    }
}

/// This repository's root.
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The CMU clips the repository ships, in CMU's layout (`subjects/NN/...`).
pub fn cmu_data() -> PathBuf {
    repo().join("data/cmu")
}

/// A Unitree reference file the repository ships (`data/unitree/<rel>`).
pub fn unitree_data(rel: &str) -> PathBuf {
    repo().join("data/unitree").join(rel)
}

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_hwcpipe")
}

/// Whether `python3` can import `module`. Where it cannot, a test that needs it skips with
/// a message, unless the variable `require` is set (CI sets it): then that is a failure.
pub fn python_has(module: &str, require: &str) -> bool {
    let available = Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !available {
        assert!(
            std::env::var_os(require).is_none_or(|v| v != "1"),
            "{require}=1 but python3 cannot import {module} (pip install {module})"
        );
        eprintln!("skipping the {module} check: pip install {module}");
    }
    available
}

impl Ws {
    pub fn new() -> Ws {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir_all(dir.path().join("pipelines")).expect("mkdir");
        Ws { dir }
    }

    pub fn root(&self) -> &Path {
        self.dir.path()
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.root().join(rel)
    }

    pub fn write(&self, rel: &str, text: &str) {
        let p = self.path(rel);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).expect("mkdir");
        }
        std::fs::write(p, text).expect("write");
    }

    pub fn read(&self, rel: &str) -> String {
        std::fs::read_to_string(self.path(rel)).unwrap_or_default()
    }

    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(bin());
        c.current_dir(self.root())
            .args(args)
            .env_remove("HWCPIPE_STORE");
        c
    }

    /// Runs `hwcpipe`, bounded: a command that hangs fails its test after
    /// [`HW_TIMEOUT`] instead of holding the suite (and CI) until its own limit.
    pub fn hw(&self, args: &[&str]) -> Run {
        let mut child = self
            .cmd(args)
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("run hwcpipe");
        let drain = |pipe: Option<Box<dyn std::io::Read + Send>>| {
            std::thread::spawn(move || {
                let mut buf = Vec::new();
                if let Some(mut p) = pipe {
                    let _ = p.read_to_end(&mut buf);
                }
                buf
            })
        };
        let out = drain(child.stdout.take().map(|p| Box::new(p) as _));
        let err = drain(child.stderr.take().map(|p| Box::new(p) as _));
        let started = std::time::Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().expect("wait for hwcpipe") {
                break status;
            }
            if started.elapsed() > HW_TIMEOUT {
                let _ = child.kill();
                let _ = child.wait();
                panic!("hwcpipe {args:?} did not finish within {HW_TIMEOUT:?}");
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        Run::from(Output {
            status,
            stdout: out.join().unwrap_or_default(),
            stderr: err.join().unwrap_or_default(),
        })
    }

    /// Copies these directories of the repository (robots, motions, terrains) into the
    /// workspace.
    pub fn copy_from_repo(&self, dirs: &[&str]) {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        for dir in dirs {
            for entry in walkdir::WalkDir::new(repo.join(dir)).into_iter().flatten() {
                let rel = entry.path().strip_prefix(repo).expect("inside");
                if entry.file_type().is_dir() {
                    std::fs::create_dir_all(self.root().join(rel)).expect("mkdir");
                } else {
                    std::fs::copy(entry.path(), self.root().join(rel)).expect("copy");
                }
            }
        }
    }

    /// `hwcpipe run`, asserting success.
    pub fn run_ok(&self, args: &[&str]) -> Run {
        let mut full = vec!["run"];
        full.extend_from_slice(args);
        let r = self.hw(&full);
        assert_eq!(r.code, 0, "hwcpipe run failed:\n{}\n{}", r.stdout, r.stderr);
        r
    }
}

/// The diamond a -> {b, c} -> d of `command` stages, reading one project file.
pub const DIAMOND: &str = r#"
[pipeline]
name = "diamond"
seed = 7

[stages.a]
kind = "command"
run = "cat $HWCPIPE_IN_DATA > a.txt; echo $HWCPIPE_PARAM_SCALE >> a.txt"
inputs = { data = "data/input.txt" }
params = { scale = 2 }

[stages.b]
kind = "command"
run = "cat $HWCPIPE_IN_A > b.txt; echo '{\"loss\": 0.25, \"eval\": {\"ok\": true}}' > metrics.json"
inputs = { a = "@a/a.txt" }

[stages.c]
kind = "command"
run = "wc -c < $HWCPIPE_IN_A/a.txt > c.txt; echo $HWCPIPE_PARAM_LABEL >> c.txt; echo $HWCPIPE_SEED > seed.txt"
inputs = { a = "@a" }
params = { label = "c" }

[stages.d]
kind = "command"
run = "cat $HWCPIPE_IN_B $HWCPIPE_IN_C > d.txt"
inputs = { b = "@b/b.txt", c = "@c/c.txt" }
"#;

pub fn diamond() -> Ws {
    let ws = Ws::new();
    ws.write("data/input.txt", "input v1\n");
    ws.write("pipelines/diamond.toml", DIAMOND);
    ws
}
