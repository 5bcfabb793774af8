//! `hwcpipe`: the command line. Flags are parsed here; the work is in `hwcpipe::commands`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use clap::{Args, Parser, Subcommand};
use hwcpipe::core::cancel::CANCEL;

use hwcpipe::commands::{
    self, BenchEnvArgs, ConfigError, EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, ExecutorChoice,
    Physics, RolloutArgs, RunArgs, Workspace,
};

#[derive(Parser)]
#[command(
    name = "hwcpipe",
    version,
    about = "Declarative, cached, resumable pipelines for robust humanoid locomotion"
)]
struct Cli {
    /// Workspace root: relative paths in pipelines resolve against it.
    #[arg(long, global = true, value_name = "DIR")]
    root: Option<PathBuf>,
    /// Artifact store (default: <root>/.hwcpipe).
    #[arg(long, global = true, value_name = "DIR", env = "HWCPIPE_STORE")]
    store: Option<PathBuf>,
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a pipeline: reuse cached stages, run what changed, write the lock file.
    Run(RunFlags),
    /// Runs one stage of a pipeline into DIR for `hwcpipe run --executor slurm` (the job
    /// script calls it; not for direct use).
    #[command(hide = true)]
    StageJob(StageJobFlags),
    /// Runs a command stage's program as the leader of its process group, and kills the
    /// group when hwcpipe dies (the command stage starts it; not for direct use).
    #[command(hide = true, name = "stage-guard")]
    StageGuard {
        /// The pid of the hwcpipe that started it.
        runner: u32,
        #[arg(last = true, required = true)]
        program: Vec<String>,
    },
    /// Per stage: up-to-date, never run, or stale and why.
    Status {
        pipeline: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// The pipeline's report (its `report` stage's page with the run's stage keys, cache
    /// status and run times added): writes it under the store and prints its path.
    Report {
        pipeline: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Also open it with the desktop's viewer (xdg-open).
        #[arg(long)]
        open: bool,
    },
    /// The stage graph (text, Graphviz with --dot, or JSON).
    Dag {
        pipeline: Option<PathBuf>,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        #[arg(long)]
        dot: bool,
        #[arg(long)]
        json: bool,
    },
    /// Compare two lock files: stages, output hashes, files, metric deltas.
    Diff {
        a: PathBuf,
        b: PathBuf,
        /// Exit with status 1 when they differ.
        #[arg(long)]
        exit_code: bool,
        #[arg(long)]
        json: bool,
    },
    /// Where a stage's outputs are, their files and metrics.
    Show {
        pipeline: PathBuf,
        stage: String,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Copies a trained controller's acting files (weights, env settings, ONNX actor; not
    /// its curves, metrics or discriminator) out of the store into DIR, with a
    /// provenance.toml naming the stage and the lock whose hashes vouch for them.
    Export {
        pipeline: PathBuf,
        stage: String,
        /// A new or empty folder (e.g. models/quickstart/hwcloco).
        dir: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Re-hash every stored object; fail naming any that is corrupted.
    Verify {
        #[arg(long)]
        json: bool,
    },
    /// Delete objects that no given pipeline's lock file references.
    Gc {
        #[arg(required = true)]
        pipelines: Vec<PathBuf>,
        #[arg(long)]
        dry_run: bool,
        /// Delete even when a lock lists fewer stages than its pipeline has, or when most
        /// of the store would go.
        #[arg(long)]
        yes: bool,
        #[arg(long)]
        json: bool,
    },
    /// The JSON Schema of the pipeline format (every stage kind's parameters, their types,
    /// defaults and doc text), for editors: see the README.
    Schema,
    /// The stage kinds this build knows.
    Kinds {
        #[arg(long)]
        json: bool,
    },
    /// Check that this build's learning code learns (small problems, a few minutes).
    Selftest {
        /// Checks to run (default: all); see --list.
        names: Vec<String>,
        #[arg(long)]
        list: bool,
        #[arg(long)]
        json: bool,
    },
    /// Roll out a scripted controller on many envs: falls, base height, state hash.
    Rollout(RolloutFlags),
    /// Robot descriptions.
    Robot {
        #[command(subcommand)]
        what: RobotCmd,
    },
    /// Human motion files.
    Motion {
        #[command(subcommand)]
        what: MotionCmd,
    },
    /// Benchmarks (figures only; nothing is asserted).
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
}

#[derive(Subcommand)]
enum RobotCmd {
    /// DoF, joints with limits and gains, total mass, feet, keypoints.
    Show {
        /// A name under robots/, a robot.toml, or a URDF.
        robot: String,
        #[arg(long)]
        json: bool,
    },
    /// Writes the robot in another simulator's format (MJCF: MuJoCo).
    Export {
        /// A name under robots/ or a robot.toml.
        robot: String,
        /// The MJCF file to write (bodies, inertials, colliders, joints, limits, PD
        /// actuators, floor, a `stand` keyframe).
        #[arg(long)]
        mjcf: std::path::PathBuf,
        /// Actuator gains of the scripted stand controller (robot.toml `[stand]`) instead
        /// of the walking gains a policy drives.
        #[arg(long)]
        stand_gains: bool,
    },
}

#[derive(Subcommand)]
enum MotionCmd {
    /// Frames, rate, duration, bones and root speed of an AMC clip.
    Inspect {
        amc: PathBuf,
        /// The subject's skeleton (default: NN.asf beside NN_MM.amc).
        #[arg(long)]
        asf: Option<PathBuf>,
        /// Frame rate of the capture (CMU: 120).
        #[arg(long, default_value_t = 120.0)]
        rate: f64,
        /// Write the skeleton's motion as MCAP for Foxglove.
        #[arg(long, value_name = "OUT.mcap")]
        record: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BenchCmd {
    /// PPO update throughput (samples/s) and actor inference latency.
    Learn {
        /// Minibatch size.
        #[arg(long, default_value_t = 8192)]
        batch: usize,
        /// Timed minibatch updates per configuration.
        #[arg(long, default_value_t = 5)]
        repeat: usize,
        /// Only the configurations whose name contains this (`gaussian`, `flow`).
        #[arg(long)]
        only: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Training throughput on a pipeline's own recipe: one train_policy stage for a few
    /// iterations in a temporary store; samples/s and where the time went.
    Train {
        #[arg(default_value = "pipelines/quickstart.toml")]
        pipeline: PathBuf,
        #[arg(long, default_value = "goal_tracking")]
        stage: String,
        #[arg(long, default_value_t = 12, value_parser = clap::value_parser!(u64).range(1..))]
        iterations: u64,
        /// Worker threads (default: one per core).
        #[arg(long, default_value_t = 0, value_parser = thread_count)]
        threads: usize,
        #[arg(long)]
        json: bool,
    },
    /// Simulation throughput: env steps/s and physics steps/s of the stand controller.
    Env(BenchEnvFlags),
    /// Wall time of a fully cached `hwcpipe run`.
    Engine {
        #[arg(long, default_value_t = 50)]
        stages: usize,
        #[arg(long, default_value_t = 20)]
        repeat: usize,
        #[arg(long)]
        json: bool,
    },
}

// The flags of the larger subcommands, one struct each so `dispatch` stays one line per
// subcommand. No doc comments on the structs: the help text is the variant's.

#[derive(Args)]
struct RunFlags {
    /// Pipeline file (default: pipelines/quickstart.toml).
    pipeline: Option<PathBuf>,
    /// Run only these stages (and what they need).
    #[arg(long, value_name = "ID")]
    only: Vec<String>,
    /// Run these stages afresh even when cached, discarding any checkpoint they left.
    #[arg(long, value_name = "ID")]
    force: Vec<String>,
    /// Stages run in parallel at most (default: number of cores; with Slurm, 256).
    #[arg(long, short = 'j', value_name = "N", value_parser = at_least_one)]
    jobs: Option<usize>,
    /// Override a value: --set stages.ID.key=VALUE (TOML syntax).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Show what would run without running it.
    #[arg(long)]
    dry_run: bool,
    /// Wait for another run on the same store instead of refusing.
    #[arg(long)]
    wait: bool,
    /// Seconds a stage may take to checkpoint after Ctrl-C before it is killed.
    #[arg(long, default_value_t = 30.0, value_name = "SECONDS", value_parser = non_negative)]
    grace: f64,
    /// Threads each stage may use (default: one per core); outputs do not depend on it.
    #[arg(long, default_value_t = 0, value_name = "N", value_parser = thread_count)]
    threads: usize,
    /// Where stages run: here, or as Slurm batch jobs on the shared store (each with
    /// its `resources`; see the README). The lock is the same either way.
    #[arg(long, value_enum, default_value_t = ExecutorArg::Local)]
    executor: ExecutorArg,
    /// Slurm: submit a failed job again this many times (it resumes from its
    /// checkpoint); jobs are then also submitted with --requeue.
    #[arg(long, default_value_t = 0, value_name = "N")]
    slurm_retries: u32,
    /// Slurm: the longest wait between two polls of a job's state (seconds).
    #[arg(long, default_value_t = 30.0, value_name = "SECONDS", value_parser = non_negative)]
    slurm_poll_max: f64,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct StageJobFlags {
    pipeline: PathBuf,
    #[arg(long)]
    stage: String,
    #[arg(long)]
    key: String,
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    #[arg(long, default_value_t = 0, value_parser = thread_count)]
    threads: usize,
    #[arg(long, default_value_t = 30.0, value_parser = non_negative)]
    grace: f64,
}

#[derive(Args)]
struct RolloutFlags {
    #[arg(long)]
    robot: String,
    /// A terrain under terrains/ (flat, rough, slopes, stairs, obstacles, curriculum)
    /// or a path to a terrain TOML.
    #[arg(long, default_value = "flat")]
    terrain: String,
    /// Env settings (TOML, the keys of `env::config::EnvConfig`); default: no noise,
    /// no randomization.
    #[arg(long, value_name = "ENV.toml")]
    env: Option<PathBuf>,
    /// stand (PD to the standing pose, stand gains), hold (PD to the default pose with
    /// the walking gains: a policy that outputs zero), zero (no joint torque), or a
    /// trained controller's folder: a train_policy or train_selector output (such as
    /// models/quickstart/hwcloco) or a checkpoint.
    #[arg(long, default_value = "stand")]
    controller: String,
    #[arg(long, default_value_t = 10.0, value_parser = positive)]
    seconds: f64,
    #[arg(long, default_value_t = 64, value_parser = env_count)]
    envs: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: one per core); results do not depend on it.
    #[arg(long, default_value_t = 0, value_parser = thread_count)]
    threads: usize,
    /// A continuous random force on the base (not an impulse): each component uniform
    /// in +- FORCE_N, resampled every second. 0 (the default) pushes nothing.
    #[arg(long, default_value_t = 0.0, value_name = "FORCE_N", value_parser = push_force)]
    push: f64,
    #[command(flatten)]
    solver: SolverFlags,
    /// The simulator (tree or rapier); default: the env's `physics` key (for a trained
    /// policy, the backend it trained on). The other one is the sim2sim check.
    #[arg(long)]
    physics: Option<Physics>,
    /// Record env 0 as MCAP (Foxglove).
    #[arg(long, value_name = "OUT.mcap")]
    record: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// The physics solver's effort, shared by `rollout` and `bench env`.
#[derive(Args)]
struct SolverFlags {
    /// Solver iterations per physics step (each rebuilds the multibody mass matrix).
    #[arg(long, default_value_t = 1, value_parser = at_least_one)]
    solver_iterations: usize,
    /// Gauss-Seidel passes: per solver iteration on rapier (default 4), per physics
    /// step on tree (default 30).
    #[arg(long, value_parser = at_least_one)]
    pgs_iterations: Option<usize>,
}

#[derive(Args)]
struct BenchEnvFlags {
    #[arg(long, default_value = "h1")]
    robot: String,
    #[arg(long, default_value = "flat")]
    terrain: String,
    #[arg(long, default_value_t = 64, value_parser = env_count)]
    envs: usize,
    /// Control steps per env.
    #[arg(long, default_value_t = 200)]
    steps: u64,
    #[arg(long, default_value_t = 0, value_parser = thread_count)]
    threads: usize,
    #[command(flatten)]
    solver: SolverFlags,
    /// The simulator: tree or rapier (default: the default backend).
    #[arg(long)]
    physics: Option<Physics>,
    /// Physics only, as MuJoCo's rollout measures it: the worlds stepped under PD to
    /// the standing pose, without the env's observations, rewards and resets.
    #[arg(long)]
    bare: bool,
    #[arg(long)]
    json: bool,
}

impl RunFlags {
    /// The run as `commands::run` takes it: `--jobs` defaulted by the executor, and the
    /// executor with its options.
    fn args(&self) -> RunArgs<'_> {
        // Locally a stage per core; on Slurm every ready stage (the cluster queues them).
        let jobs = self.jobs.unwrap_or_else(|| match self.executor {
            ExecutorArg::Local => std::thread::available_parallelism().map_or(1, |n| n.get()),
            ExecutorArg::Slurm => 256,
        });
        RunArgs {
            pipeline: self.pipeline.as_deref(),
            sets: &self.sets,
            only: self.only.clone(),
            force: self.force.clone(),
            jobs,
            dry_run: self.dry_run,
            wait: self.wait,
            json: self.json,
            grace: Duration::from_secs_f64(self.grace),
            threads: self.threads,
            executor: match self.executor {
                ExecutorArg::Local => ExecutorChoice::Local,
                ExecutorArg::Slurm => ExecutorChoice::Slurm {
                    retries: self.slurm_retries,
                    poll_max: Duration::from_secs_f64(self.slurm_poll_max.max(0.5)),
                },
            },
        }
    }
}

impl From<RolloutFlags> for RolloutArgs {
    fn from(f: RolloutFlags) -> RolloutArgs {
        RolloutArgs {
            robot: f.robot,
            terrain: f.terrain,
            env: f.env,
            controller: f.controller,
            seconds: f.seconds,
            envs: f.envs,
            seed: f.seed,
            threads: f.threads,
            push: f.push,
            solver_iterations: f.solver.solver_iterations,
            pgs_iterations: f.solver.pgs_iterations,
            physics: f.physics,
            record: f.record,
            json: f.json,
        }
    }
}

impl From<BenchEnvFlags> for BenchEnvArgs {
    fn from(f: BenchEnvFlags) -> BenchEnvArgs {
        BenchEnvArgs {
            robot: f.robot,
            terrain: f.terrain,
            envs: f.envs,
            steps: f.steps,
            threads: f.threads,
            solver_iterations: f.solver.solver_iterations,
            pgs_iterations: f.solver.pgs_iterations,
            physics: f.physics,
            bare: f.bare,
            json: f.json,
        }
    }
}

static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// Flag values: numbers that are finite and in range, or a clear error naming the value.
fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

fn non_negative(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` is negative (must be >= 0)"))
    }
}

/// A push force (N): up to 10 kN, fifty times HWC-LoCo's strongest; beyond that the
/// solver only produces NaN resets.
fn push_force(s: &str) -> Result<f64, String> {
    let v = non_negative(s)?;
    if v <= 1.0e4 {
        Ok(v)
    } else {
        Err(format!("`{s}` N is more than 10000 N"))
    }
}

fn positive(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("`{s}` must be positive"))
    }
}

/// A worker-thread count: 0 (one per core) up to four per core (at least 1024); more is a
/// typo, and spawning that many threads fails only after seconds, naming no flag.
fn thread_count(s: &str) -> Result<usize, String> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let max = (4 * cores).max(1024);
    match s.trim().parse::<usize>() {
        Ok(n) if n <= max => Ok(n),
        Ok(n) => Err(format!(
            "{n} threads is more than {max} (four per core of this machine's {cores}, at least 1024)"
        )),
        Err(_) => Err(format!("`{s}` is not a whole number")),
    }
}

/// An env count: 1 up to `commands::MAX_ENVS`.
fn env_count(s: &str) -> Result<usize, String> {
    let n = at_least_one(s)?;
    if n > commands::MAX_ENVS {
        return Err(format!(
            "{n} envs is more than {} (about 150 KB each)",
            commands::MAX_ENVS
        ));
    }
    Ok(n)
}

fn at_least_one(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("`{s}` is not a whole number")),
    }
}

fn main() {
    // Die quietly on a closed pipe (`hwcpipe dag X | head`), like other Unix tools.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    init_tracing(cli.verbose);
    let code = match dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            if let Some(c) = e.downcast_ref::<ConfigError>() {
                eprintln!("{c}");
                EXIT_CONFIG
            } else if let Some(d) = e.downcast_ref::<hwcpipe::core::diag::Diagnostics>() {
                eprintln!("{d}");
                EXIT_CONFIG
            } else {
                eprintln!("error: {e:#}");
                EXIT_FAILED
            }
        }
    };
    std::process::exit(code);
}

fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum ExecutorArg {
    Local,
    Slurm,
}

/// First Ctrl-C / SIGTERM: let running stages checkpoint. Second: leave now.
fn on_interrupt_checkpoint() {
    let _ = ctrlc::set_handler(|| {
        if SIGNALS.fetch_add(1, Ordering::SeqCst) == 0 {
            CANCEL.store(true, Ordering::SeqCst);
            eprintln!(
                "\ninterrupt: stopping running stages so they can checkpoint (again to abort)"
            );
        } else {
            std::process::exit(EXIT_INTERRUPTED);
        }
    });
}

fn dispatch(cli: Cli) -> anyhow::Result<i32> {
    let ws = || Workspace::new(cli.root.clone(), cli.store.clone());
    match cli.command {
        Cmd::Run(ref f) => {
            on_interrupt_checkpoint();
            commands::run(&ws()?, f.args(), &CANCEL)
        }
        Cmd::StageJob(ref f) => {
            on_interrupt_checkpoint();
            commands::stage_job(
                &ws()?,
                &f.pipeline,
                &f.sets,
                &f.stage,
                &f.key,
                &f.out,
                (f.threads, Duration::from_secs_f64(f.grace)),
                &CANCEL,
            )
        }
        Cmd::StageGuard {
            runner,
            ref program,
        } => commands::stage_guard(runner, program),
        Cmd::Status {
            ref pipeline,
            ref sets,
            json,
        } => commands::status(&ws()?, pipeline.as_deref(), sets, json),
        Cmd::Report {
            ref pipeline,
            ref sets,
            open,
        } => commands::report(&ws()?, pipeline.as_deref(), sets, open),
        Cmd::Dag {
            ref pipeline,
            ref sets,
            dot,
            json,
        } => commands::dag(&ws()?, pipeline.as_deref(), sets, dot, json),
        Cmd::Diff {
            ref a,
            ref b,
            exit_code,
            json,
        } => commands::diff(a, b, exit_code, json),
        Cmd::Show {
            ref pipeline,
            ref stage,
            ref sets,
            json,
        } => commands::show(&ws()?, Some(pipeline), sets, stage, json),
        Cmd::Export {
            ref pipeline,
            ref stage,
            ref dir,
            ref sets,
        } => commands::export(&ws()?, pipeline, sets, stage, dir),
        Cmd::Verify { json } => commands::verify(&ws()?, json),
        Cmd::Gc {
            ref pipelines,
            dry_run,
            yes,
            json,
        } => commands::gc(&ws()?, pipelines, (dry_run, yes), json),
        Cmd::Schema => commands::schema(),
        Cmd::Kinds { json } => commands::kinds(json),
        Cmd::Selftest { names, list, json } => commands::selftest(&names, list, json),
        Cmd::Rollout(f) => commands::rollout(&ws()?, &f.into()),
        Cmd::Robot { what } => robot(what, &ws()?),
        Cmd::Motion { what } => motion(what),
        Cmd::Bench { what } => bench(what, ws),
    }
}

/// `hwcpipe robot show|export`.
fn robot(what: RobotCmd, ws: &Workspace) -> anyhow::Result<i32> {
    match what {
        RobotCmd::Show { robot, json } => commands::robot_show(ws, &robot, json),
        RobotCmd::Export {
            robot,
            mjcf,
            stand_gains,
        } => commands::robot_export(ws, &robot, &mjcf, stand_gains),
    }
}

/// `hwcpipe motion inspect`.
fn motion(what: MotionCmd) -> anyhow::Result<i32> {
    match what {
        MotionCmd::Inspect {
            amc,
            asf,
            rate,
            record,
            json,
        } => commands::motion_inspect(&amc, asf.as_deref(), rate, record.as_deref(), json),
    }
}

/// `hwcpipe bench ...`: `bench env` and `bench train` read the workspace; the others run
/// anywhere.
fn bench(what: BenchCmd, ws: impl Fn() -> anyhow::Result<Workspace>) -> anyhow::Result<i32> {
    match what {
        BenchCmd::Engine {
            stages,
            repeat,
            json,
        } => commands::bench_engine(stages, repeat, json),
        BenchCmd::Learn {
            batch,
            repeat,
            only,
            json,
        } => commands::bench_learn(batch, repeat, only.as_deref(), json),
        BenchCmd::Train {
            pipeline,
            stage,
            iterations,
            threads,
            json,
        } => commands::bench_train(&ws()?, &pipeline, &stage, iterations, threads, json),
        BenchCmd::Env(f) => commands::bench_env(&ws()?, &f.into()),
    }
}
