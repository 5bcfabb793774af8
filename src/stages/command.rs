//! `kind = "command"`: a user's own program as a stage, like a DVC stage.
//!
//! ```toml
//! [stages.plot]
//! kind = "command"
//! run = "python3 $HWCPIPE_IN_SCRIPT $HWCPIPE_IN_METRICS > curve.svg"
//! inputs = { metrics = "@evaluate/metrics.json", script = "scripts/plot.py" }
//! params = { smoothing = 0.9 }
//! ```
//! The command runs under `bash -c` in the fresh output directory, in a process group led
//! by a guard (`hwcpipe stage-guard`). On an interrupt the group gets SIGTERM and `grace`
//! to save its checkpoint, then SIGKILL; when the command exits, what it left running is
//! killed; when hwcpipe dies, the guard kills the group.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, Write};
use std::os::fd::AsRawFd;
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use schemars::JsonSchema;
use serde::Deserialize;

use crate::core::cancel::Interrupted;
use crate::core::diag::Diagnostic;
use crate::core::value::Seg;
use crate::pipeline::stage::{InputDecl, InputKind, Params, Stage, StageCtx, StageKind};

pub struct CommandKind;

#[derive(Deserialize, JsonSchema)]
struct CommandParams {
    run: String,
    #[serde(default)]
    inputs: BTreeMap<String, String>,
    #[serde(default)]
    #[schemars(with = "BTreeMap<String, serde_json::Value>")]
    params: BTreeMap<String, toml::Value>,
}

struct CommandStage {
    run: String,
    inputs: BTreeMap<String, String>,
    params: BTreeMap<String, String>,
}

/// Names become environment variables, so they must be identifier-like.
fn valid_env_name(name: &str) -> bool {
    let mut chars = name.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// A parameter as the command sees it: strings verbatim, everything else in TOML syntax.
fn env_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl StageKind for CommandKind {
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
        generator.subschema_for::<CommandParams>()
    }

    fn name(&self) -> &'static str {
        "command"
    }

    fn summary(&self) -> &'static str {
        "runs a shell command (bash -c) in the output directory"
    }

    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>> {
        let p: CommandParams = params.decode()?;
        let mut errors = Vec::new();
        if p.run.trim().is_empty() {
            errors.push(params.error(&[Seg::Key("run".into())], "the command is empty"));
        }
        for (table, names) in [
            ("inputs", p.inputs.keys().collect::<Vec<_>>()),
            ("params", p.params.keys().collect()),
        ] {
            for name in names {
                if !valid_env_name(name) {
                    errors.push(params.error(
                        &[Seg::Key(table.into()), Seg::Key(name.clone())],
                        "names must be letters, digits and `_` (they become environment variables)",
                    ));
                }
            }
        }
        if !errors.is_empty() {
            return Err(errors);
        }
        Ok(Box::new(CommandStage {
            run: p.run,
            inputs: p.inputs,
            params: p
                .params
                .iter()
                .map(|(k, v)| (k.clone(), env_value(v)))
                .collect(),
        }))
    }
}

impl Stage for CommandStage {
    fn inputs(&self) -> Vec<InputDecl> {
        self.inputs
            .iter()
            .map(|(name, spec)| InputDecl {
                name: name.clone(),
                spec: spec.clone(),
                key: vec![Seg::Key("inputs".into()), Seg::Key(name.clone())],
                kind: InputKind::Path,
                from: &[],
            })
            .collect()
    }

    fn run(&self, ctx: &StageCtx<'_>) -> Result<()> {
        let log = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&ctx.log_path)
            .with_context(|| format!("cannot open {}", ctx.log_path.display()))?;
        let mut cmd = self.command(ctx, &log)?;
        own_process_group(&mut cmd, ctx);
        let mut child = cmd
            .spawn()
            .context("cannot start the command's guard (the hwcpipe binary) and bash")?;
        let pid = child.id() as libc::pid_t;
        // The group to stop if a later run finds the lock still held.
        let mut holder = ctx.writer;
        let _ = holder.set_len(0).and_then(|()| write!(holder, "{pid}"));
        let stderr = StderrTail::follow(child.stderr.take(), log);
        let status = wait_or_stop(child, pid, ctx);
        // What the command left running in the background ends with it: nothing writes
        // into the output after it is committed, and no child keeps its stderr open.
        // SAFETY: kill(2) on the command's own process group has no memory effects.
        unsafe { libc::kill(-pid, libc::SIGKILL) };
        let status = status?;
        let tail = stderr.finish();
        if status.success() {
            return Ok(());
        }
        if ctx.cancelled() {
            return Err(Interrupted.into());
        }
        Err(failure(status, tail, &ctx.log_path))
    }
}

impl CommandStage {
    /// `bash -c <run>` in the output directory, stdout to the log, with the stage's
    /// context, inputs and parameters as `HWCPIPE_*` environment variables.
    fn command(&self, ctx: &StageCtx<'_>, log: &std::fs::File) -> Result<Command> {
        let mut cmd = guarded(&["bash", "-c", &self.run])?;
        cmd.current_dir(&ctx.out_dir)
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone()?))
            .stderr(Stdio::piped())
            .env("HWCPIPE_OUT", &ctx.out_dir)
            .env("HWCPIPE_CHECKPOINT", &ctx.checkpoint_dir)
            .env("HWCPIPE_SEED", ctx.seed.to_string())
            .env("HWCPIPE_STAGE", ctx.id)
            .env("HWCPIPE_RESUMED", if ctx.resumed { "1" } else { "0" });
        for (name, path) in &ctx.inputs {
            cmd.env(format!("HWCPIPE_IN_{}", name.to_uppercase()), path);
        }
        for (name, value) in &self.params {
            cmd.env(format!("HWCPIPE_PARAM_{}", name.to_uppercase()), value);
        }
        Ok(cmd)
    }
}

/// The hidden subcommand that runs a command stage's program under its guard.
pub const GUARD_COMMAND: &str = "stage-guard";

/// `program` run by its guard: `hwcpipe stage-guard <hwcpipe's pid> -- program...`.
fn guarded(program: &[&str]) -> Result<Command> {
    let exe = std::env::current_exe().context("cannot find the hwcpipe binary")?;
    let mut cmd = Command::new(exe);
    cmd.arg(GUARD_COMMAND)
        .arg(std::process::id().to_string())
        .arg("--")
        .args(program);
    Ok(cmd)
}

/// The guard leads the command's process group, so a terminal's Ctrl-C reaches only
/// hwcpipe, which stops the group with SIGTERM and the grace period (one path for both
/// interrupts). When the thread that started it ends (a kill -9 of hwcpipe included) the
/// guard gets SIGUSR1 and kills the whole group, grandchildren too: a parent-death signal
/// reaches only a direct child. The group holds the checkpoint's writer lock.
fn own_process_group(cmd: &mut Command, ctx: &StageCtx<'_>) {
    let parent = std::process::id();
    let writer = ctx.writer.as_raw_fd();
    cmd.process_group(0);
    // SAFETY: the hook only makes async-signal-safe calls (prctl, getppid, fcntl).
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGUSR1) != 0
                || libc::fcntl(writer, libc::F_SETFD, 0) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() as u32 != parent {
                // hwcpipe died between fork and prctl.
                return Err(std::io::Error::other("hwcpipe exited"));
            }
            Ok(())
        });
    }
}

/// stderr goes to the log and a short tail is kept for the error message.
struct StderrTail {
    reader: std::thread::JoinHandle<()>,
    tail: Arc<Mutex<VecDeque<String>>>,
}

impl StderrTail {
    /// Copies the command's stderr, line by line, to the log on a thread of its own,
    /// keeping the last 20 lines.
    fn follow(stderr: Option<std::process::ChildStderr>, mut log: std::fs::File) -> StderrTail {
        let tail = Arc::new(Mutex::new(VecDeque::<String>::new()));
        let tail_writer = Arc::clone(&tail);
        let reader = std::thread::spawn(move || {
            let Some(stderr) = stderr else { return };
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = writeln!(log, "{line}");
                if let Ok(mut t) = tail_writer.lock() {
                    t.push_back(line);
                    if t.len() > 20 {
                        t.pop_front();
                    }
                }
            }
        });
        StderrTail { reader, tail }
    }

    /// The kept lines, once the command's stderr has closed.
    fn finish(self) -> String {
        let _ = self.reader.join();
        self.tail
            .lock()
            .map(|t| t.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default()
    }
}

/// The command's exit status. On an interrupt its group gets SIGTERM, and SIGKILL once
/// `grace` has passed.
fn wait_or_stop(
    mut child: std::process::Child,
    pid: libc::pid_t,
    ctx: &StageCtx<'_>,
) -> Result<std::process::ExitStatus> {
    // Wait in a helper thread so this one can watch for interrupts without polling
    // delays on the common path.
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait());
    });
    let mut signalled: Option<Instant> = None;
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(status) => return status.context("cannot wait for the command"),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if ctx.cancelled() {
                    match signalled {
                        None => {
                            // SAFETY: kill(2) on our child's process group has no
                            // memory effects.
                            unsafe { libc::kill(-pid, libc::SIGTERM) };
                            signalled = Some(Instant::now());
                        }
                        Some(t) if t.elapsed() > ctx.grace => {
                            // SAFETY: as above.
                            unsafe { libc::kill(-pid, libc::SIGKILL) };
                        }
                        Some(_) => {}
                    }
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("lost track of the command"),
        }
    }
}

/// The error of a command that failed: how it ended, the last lines of its stderr, and
/// where the full log is.
fn failure(
    status: std::process::ExitStatus,
    tail: String,
    log_path: &std::path::Path,
) -> anyhow::Error {
    let how = match status.code() {
        Some(code) => format!("exited with status {code}"),
        None => {
            use std::os::unix::process::ExitStatusExt;
            format!("was killed by signal {}", status.signal().unwrap_or(0))
        }
    };
    let shown_tail = if tail.is_empty() {
        String::from("(no output on stderr)")
    } else {
        tail
    };
    anyhow::anyhow!(
        "the command {how}\n--- last lines of stderr ---\n{shown_tail}\n--- full log: {} ---",
        log_path.display()
    )
}

/// The guard's side (`hwcpipe stage-guard PID -- program...`): runs `program` in this
/// process group and exits as it did. SIGTERM and SIGINT reach the whole group from
/// hwcpipe; the guard outlives them to report the program's status. SIGUSR1 (hwcpipe's
/// death) or a parent other than `runner` kills the whole group.
pub fn guard(runner: u32, program: &[String]) -> Result<i32> {
    extern "C" fn kill_group(_: libc::c_int) {
        // SAFETY: kill(2) is async-signal-safe; 0 is this process group.
        unsafe { libc::kill(0, libc::SIGKILL) };
    }
    extern "C" fn outlive(_: libc::c_int) {}
    // SAFETY: installing handlers that only call async-signal-safe functions. Handlers
    // (unlike ignored signals) are reset in the program that is executed next.
    unsafe {
        libc::signal(libc::SIGUSR1, kill_group as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, outlive as *const () as libc::sighandler_t);
        libc::signal(libc::SIGINT, outlive as *const () as libc::sighandler_t);
        if libc::getppid() as u32 != runner {
            // hwcpipe died before the handler was in place.
            libc::kill(0, libc::SIGKILL);
        }
    }
    let Some((first, rest)) = program.split_first() else {
        bail!("stage-guard: no program to run");
    };
    let status = Command::new(first)
        .args(rest)
        .status()
        .with_context(|| format!("cannot start {first} (is it installed?)"))?;
    use std::os::unix::process::ExitStatusExt;
    if let Some(sig) = status.signal() {
        // Die of the same signal, so hwcpipe reports it as the command's.
        // SAFETY: restoring the default action and signalling this process.
        unsafe {
            libc::signal(sig, libc::SIG_DFL);
            libc::kill(libc::getpid(), sig);
        }
    }
    Ok(status.code().unwrap_or(1))
}
