//! The bits do not depend on the CPU: `pipelines/determinism.toml` (short training runs of
//! the Gaussian with estimator and motion prior, and of NFPO's flow) must reproduce the
//! committed `pipelines/determinism.lock` byte for byte, stage keys aside (they hash the
//! code too, so any source edit changes them)
//! - natively, on whatever CPU runs the tests (CI's may differ from the one that wrote it);
//! - with the CPU's caches reported as another model's (gemm derived its depth blocking,
//!   and so its summation order, from them), where a mount namespace can be made;
//! - on an emulated AVX2-only CPU (`qemu-x86_64 -cpu Haswell`: AVX2 + FMA, no AVX-512),
//!   where qemu-user is installed. `HWCPIPE_REQUIRE_QEMU=1` (set by .ci/run) makes the
//!   last two mandatory instead of skipped with a message.
//!
//! After an intended change of the numerics, regenerate the lock with
//! `hwcpipe run pipelines/determinism.toml` and say so in the commit.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{Run, Ws, bin};

const PIPELINE: &str = "pipelines/determinism.toml";
const LOCK: &str = "pipelines/determinism.lock";

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn require_all() -> bool {
    std::env::var("HWCPIPE_REQUIRE_QEMU").is_ok_and(|v| v == "1")
}

fn cpu_summary() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = info
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .map(|m| m.trim_start_matches([' ', '\t', ':']).to_string())
        .unwrap_or_else(|| "unknown CPU".into());
    let flags: Vec<&str> = info
        .lines()
        .find_map(|l| l.strip_prefix("flags"))
        .map(|f| {
            f.split_whitespace()
                .filter(|f| ["avx2", "fma", "avx512f"].contains(f))
                .collect()
        })
        .unwrap_or_default();
    format!("{model} [{}]", flags.join(" "))
}

/// A workspace holding the check pipeline and what it reads.
fn workspace() -> Ws {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions", "terrains"]);
    let text = std::fs::read_to_string(repo().join(PIPELINE)).expect("pipeline");
    ws.write(PIPELINE, &text);
    ws
}

/// Runs the check pipeline through `wrap` (a command line that takes the hwcpipe binary
/// and its arguments) with `extra` arguments, and returns the lock it wrote.
fn lock_via(ws: &Ws, wrap: &[&str], extra: &[&str]) -> (Run, String) {
    let mirror = common::cmu_data();
    let mut cmd = match wrap.split_first() {
        None => Command::new(bin()),
        Some((program, rest)) => {
            let mut c = Command::new(program);
            c.args(rest).arg(bin());
            c
        }
    };
    cmd.current_dir(ws.root())
        .args(["run", PIPELINE, "--threads", "2"])
        .args(extra)
        .env_remove("HWCPIPE_STORE")
        .env("HWCPIPE_MOCAP_MIRROR", &mirror);
    let run = Run::from(cmd.output().expect("start hwcpipe"));
    let lock = ws.read(LOCK);
    (run, lock)
}

fn assert_same_lock(how: &str, run: &Run, lock: &str, committed: &str) {
    assert_eq!(
        run.code, 0,
        "{how}: hwcpipe run failed\n{}\n{}",
        run.stdout, run.stderr
    );
    // Keys hash the code as well (build.rs): any source edit changes them. The outputs,
    // their files and the metrics are what a CPU must not change.
    let without_keys = |l: &str| -> String {
        l.lines()
            .filter(|l| !l.starts_with("key = "))
            .collect::<Vec<_>>()
            .join("\n")
    };
    if without_keys(lock) != without_keys(committed) {
        let outputs = |l: &str| -> Vec<String> {
            l.lines()
                .filter(|l| {
                    l.starts_with("[stages.") && !l.contains(".files") || l.starts_with("output")
                })
                .map(str::to_string)
                .collect()
        };
        panic!(
            "{how} on {}: the lock differs from the committed {LOCK}.\n\
             stage outputs here:\n{}\ncommitted:\n{}\n\
             (after an intended change of the numerics, regenerate it with `hwcpipe run {PIPELINE}`)",
            cpu_summary(),
            outputs(lock).join("\n"),
            outputs(committed).join("\n")
        );
    }
    eprintln!(
        "{how} on {}: outputs and metrics identical to {LOCK}",
        cpu_summary()
    );
}

/// Another CPU model's caches, as Linux lists them under /sys/devices/system/cpu.
fn fake_cpu_caches(dir: &Path) -> PathBuf {
    let root = dir.join("cpu");
    // An AMD EPYC-like core: 32 KiB 8-way L1d, 512 KiB L2, 16 MiB L3 (this test's host
    // may be anything; what matters is that the blocking gemm would derive differs).
    let levels = [
        (1, "Data", "32K", 8),
        (1, "Instruction", "32K", 8),
        (2, "Unified", "512K", 8),
        (3, "Unified", "16384K", 16),
    ];
    for cpu in 0..2 {
        for (i, (level, kind, size, ways)) in levels.iter().enumerate() {
            let d = root.join(format!("cpu{cpu}/cache/index{i}"));
            std::fs::create_dir_all(&d).expect("mkdir");
            for (name, value) in [
                ("level", level.to_string()),
                ("type", kind.to_string()),
                ("size", size.to_string()),
                ("ways_of_associativity", ways.to_string()),
                ("coherency_line_size", "64".into()),
                ("shared_cpu_list", cpu.to_string()),
            ] {
                std::fs::write(d.join(name), format!("{value}\n")).expect("write");
            }
        }
    }
    root
}

fn have(program: &str, probe: &[&str]) -> bool {
    Command::new(program)
        .args(probe)
        .output()
        .is_ok_and(|o| o.status.success())
}

fn skip(what: &str, why: &str) {
    assert!(
        !require_all(),
        "{what}: {why} (HWCPIPE_REQUIRE_QEMU=1 makes this check mandatory)"
    );
    eprintln!("skipped {what}: {why}");
}

#[test]
fn short_training_gives_the_committed_bits_on_any_x86_64_v3_or_v4_cpu() {
    let committed = std::fs::read_to_string(repo().join(LOCK)).expect("committed lock");

    let native = workspace();
    let (run, lock) = lock_via(&native, &[], &[]);
    assert_same_lock("native run", &run, &lock, &committed);

    // Other cache sizes: bind another model's cache listing over /sys in a private mount
    // namespace (root, or an unprivileged user namespace where the kernel allows one).
    let fake = tempfile::tempdir().expect("tempdir");
    let caches = fake_cpu_caches(fake.path());
    let mount = format!(
        "mount --bind {} /sys/devices/system/cpu && exec \"$0\" \"$@\"",
        caches.display()
    );
    // As root a plain mount namespace; otherwise an unprivileged user namespace.
    let namespace = [&["unshare", "-m"][..], &["unshare", "-m", "-r"][..]]
        .into_iter()
        .find(|ns| {
            let mut probe: Vec<&str> = ns[1..].to_vec();
            probe.extend(["sh", "-c", mount.as_str(), "true"]);
            have(ns[0], &probe)
        });
    match namespace {
        Some(ns) => {
            let mut wrap = ns.to_vec();
            wrap.extend(["sh", "-c", mount.as_str()]);
            let (run, lock) = lock_via(&workspace(), &wrap, &[]);
            assert_same_lock(
                "run with a 32 KiB 8-way L1 reported",
                &run,
                &lock,
                &committed,
            );
        }
        None => skip(
            "the other-caches run",
            "cannot make a mount namespace here (`unshare -m` failed)",
        ),
    }
}

#[test]
#[ignore = "slow: replays the training on an emulated CPU (~150x slower)"]
fn short_training_gives_the_committed_bits_on_an_emulated_avx2_only_cpu() {
    let committed = std::fs::read_to_string(repo().join(LOCK)).expect("committed lock");
    if !cfg!(target_arch = "x86_64") {
        return skip("the AVX2-only run", "not an x86-64 host");
    }
    if have("qemu-x86_64", &["-version"]) {
        // Emulation is ~150x slower: the mocap stages (no SIMD dispatch) stay cached from
        // a native run; the training stages run again on the emulated CPU.
        let native = workspace();
        let (run, lock) = lock_via(&native, &[], &[]);
        assert_same_lock("native run", &run, &lock, &committed);
        let (run, lock) = lock_via(
            &native,
            &["qemu-x86_64", "-cpu", "Haswell"],
            &["--force", "gaussian", "--force", "flow"],
        );
        assert_eq!(
            run.with_status("ran"),
            ["flow", "gaussian"],
            "{}\n{}",
            run.stdout,
            run.stderr
        );
        assert_same_lock(
            "run on an emulated Haswell (AVX2 + FMA, no AVX-512)",
            &run,
            &lock,
            &committed,
        );
    } else {
        skip(
            "the AVX2-only run",
            "qemu-x86_64 is not installed (apt-get install qemu-user)",
        );
    }
}
