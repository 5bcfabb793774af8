//! The training and evaluation stages through the real binary: a goal-tracking policy
//! with the motion prior trains on retargeted CMU clips, a run killed mid-training
//! resumes from its checkpoint to the same lock as a straight run (with a different
//! thread count), and the evaluation reports the scripted stand controller as the
//! acceptance asks.

// The end-to-end scenarios read top to bottom, as a user runs them.
#![allow(clippy::too_many_lines)]

mod common;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Ws;

const PIPELINE: &str = r#"
[pipeline]
name = "tiny"
seed = 3

[stages.motions]
kind = "fetch_motions"
manifest = "cmu_locomotion"

[stages.expert]
kind = "retarget"
robot = "h1"
motions = "@motions"
labels = ["walk"]
record = 1

[stages.walk]
kind = "train_policy"
role = "goal_tracking"
robot = "h1"
terrain = "flat"
expert = "@expert"
envs = 4
iterations = 6
checkpoint_every = 2

[stages.walk.ppo]
steps_per_env = 8
epochs = 2
minibatches = 2
critic_hidden = [32]
policy = { family = "gaussian", hidden = [32], init_std = 0.5 }
estimator = { hidden = [32], latent = 4 }

[stages.walk.discriminator]
hidden = [32]
batch_size = 64
expert_fetch = 64

[stages.uncertainty]
kind = "uncertainty_set"
robot = "h1"
policy = "@walk"
envs = 4
seconds = 2

[stages.recovery]
kind = "train_policy"
role = "recovery"
robot = "h1"
terrain = "flat"
expert = "@expert"
uncertainty = "@uncertainty"
envs = 4
iterations = 2
checkpoint_every = 2

[stages.recovery.ppo]
steps_per_env = 8
epochs = 1
minibatches = 1
critic_hidden = [32]
policy = { family = "gaussian", hidden = [32], init_std = 0.5 }

[stages.recovery.discriminator]
hidden = [32]
batch_size = 64
expert_fetch = 64

[stages.selector]
kind = "train_selector"
robot = "h1"
goal_tracking = "@walk"
recovery = "@recovery"
envs = 4
steps = 150
checkpoint_every = 50
dqn = { batch_size = 32, epsilon = 0.5 }

[stages.eval]
kind = "evaluate"
robot = "h1"
expert = "@expert"
envs = 4
seconds = 3
seeds = 2
terrains = ["flat"]
speeds = ["stand", "forward"]
pushes = ["front", "spin"]
perturbations = ["latency", "weak_motors"]
hold_heading = true
dynamics = "nominal"

[stages.eval.controllers]
stand = "stand"
walk = "@walk"
hwcloco = "@selector"

[stages.report]
kind = "report"
title = "tiny"
sources = ["@expert", "@walk", "@uncertainty", "@recovery", "@selector", "@eval"]

[[stages.report.compare]]
title = "walker against recovery"
groups.walker = ["@walk"]
groups.recovery = ["@recovery"]
"#;

/// A workspace with this repository's robots, terrains and motion sets.
fn workspace(pipeline: &str) -> Ws {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions", "terrains"]);
    ws.write("pipelines/tiny.toml", pipeline);
    ws
}

fn run(ws: &Ws, extra: &[&str]) -> common::Run {
    let mut args = vec!["run", "pipelines/tiny.toml"];
    args.extend_from_slice(extra);
    let r = common::Run::from(
        ws.cmd(&args)
            .env("HWCPIPE_MOCAP_MIRROR", common::cmu_data())
            .output()
            .expect("run"),
    );
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    r
}

fn output(ws: &Ws, stage: &str) -> PathBuf {
    let show = ws.hw(&["show", "pipelines/tiny.toml", stage, "--json"]);
    let v: serde_json::Value = serde_json::from_str(&show.stdout).expect("show json");
    PathBuf::from(v["path"].as_str().expect("path"))
}

fn find_file(dir: &Path, name: &str) -> Option<PathBuf> {
    walkdir::WalkDir::new(dir)
        .into_iter()
        .flatten()
        .find(|e| e.file_name() == name)
        .map(|e| e.into_path())
}

/// Runs the tiny pipeline and kills its process group (-9) as soon as a checkpoint holding
/// `marker` appears in the store's work area.
fn kill_at_checkpoint(ws: &Ws, threads: &str, marker: &str) {
    let mut child = ws
        .cmd(&["run", "pipelines/tiny.toml", "--threads", threads])
        .env("HWCPIPE_MOCAP_MIRROR", common::cmu_data())
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let t = Instant::now();
    while find_file(&ws.path(".hwcpipe/work"), marker).is_none() {
        assert!(
            t.elapsed() < Duration::from_secs(900),
            "no {marker} checkpoint appeared"
        );
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the run ended before a {marker} checkpoint was seen: {status}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: signalling the process group we just created.
    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    let _ = child.wait();
}

#[test]
#[ignore = "slow: trains, kills and resumes a policy through the binary (~1 min)"]
fn training_killed_mid_stage_resumes_to_the_same_lock_and_evaluation_reports_the_controllers() {
    let ws = workspace(PIPELINE);
    // Killed -9 at the first policy checkpoint (iteration 2 of 6 of `walk`).
    kill_at_checkpoint(&ws, "2", "trainer.json");
    let resumed = run(&ws, &["--threads", "2"]);
    assert_eq!(
        resumed.status_of("walk").as_deref(),
        Some("resumed"),
        "{}",
        resumed.stdout
    );

    // The other workspace trains the policies straight and kills the selector at its
    // first checkpoint (step 50 of 150): both resumes must land on the same artifacts.
    let straight = workspace(PIPELINE);
    kill_at_checkpoint(&straight, "1", "selector.json");
    let again = run(&straight, &["--threads", "1"]);
    assert_eq!(
        again.status_of("selector").as_deref(),
        Some("resumed"),
        "{}",
        again.stdout
    );
    assert_eq!(
        ws.read("pipelines/tiny.lock"),
        straight.read("pipelines/tiny.lock"),
        "the resumed run (2 threads) and the straight run (1 thread) differ"
    );

    // The training outputs.
    let walk = output(&ws, "walk");
    for f in [
        "policy/state.json",
        "policy/weights.safetensors",
        "actor.onnx",
        "discriminator/weights.safetensors",
        "env.toml",
        "curves.csv",
    ] {
        assert!(walk.join(f).is_file(), "missing {f}");
    }
    let curves = std::fs::read_to_string(walk.join("curves.csv")).expect("curves");
    let mut lines = curves.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert!(header.contains(&"task_reward") && header.contains(&"wasserstein"));
    assert_eq!(lines.count(), 6, "one row per iteration");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(walk.join("metrics.json")).expect("metrics"))
            .expect("json");
    assert_eq!(m["iterations"], 6);
    assert_eq!(m["nan_trips"], 0);
    assert_eq!(m["actor_obs"], 68 * 5);
    assert!(m["final_disc_grad_norm"].as_f64().expect("grad norm") > 0.0);
    // The 4.3 estimator trains beside PPO (velocity and ZMP features from the history).
    assert!(header.contains(&"estimator_mse"));
    let (e0, e1) = (
        m["first_estimator_mse"].as_f64().expect("estimator"),
        m["final_estimator_mse"].as_f64().expect("estimator"),
    );
    assert!(e1.is_finite() && e1 < e0, "estimator MSE {e0} -> {e1}");

    // The uncertainty set: states before falls and near-falls, against normal ones, and
    // the recovery trained under its perturbation model.
    let unc = output(&ws, "uncertainty");
    let u: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(unc.join("metrics.json")).expect("metrics"))
            .expect("json");
    let extreme = u["extreme_states"].as_u64().expect("extreme");
    assert!(
        extreme > 0 && u["normal_states"].as_u64().expect("normal") > 0,
        "{u}"
    );
    assert!(u["falls"].as_u64().expect("falls") > 0, "{u}");
    let bytes = std::fs::read(unc.join("states.safetensors")).expect("states");
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    assert_eq!(
        st.tensor("extreme").expect("extreme").shape(),
        [extreme as usize, 9 + 2 * 19]
    );
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(unc.join("stats.json")).expect("stats"))
            .expect("json");
    let pitch = stats["columns"]
        .as_array()
        .expect("columns")
        .iter()
        .find(|c| c["name"] == "pitch")
        .expect("pitch");
    let hist: u64 = pitch["extreme"]["histogram"]
        .as_array()
        .expect("histogram")
        .iter()
        .map(|v| v.as_u64().expect("count"))
        .sum();
    assert_eq!(hist, extreme);
    let rec_env = std::fs::read_to_string(output(&ws, "recovery").join("env.toml")).expect("env");
    let rec_env: toml::Value = toml::from_str(&rec_env).expect("toml");
    assert_eq!(rec_env["disturbances"]["enabled"].as_bool(), Some(true));

    // The evaluation: stand holds on flat ground and does not survive every push.
    let eval = output(&ws, "eval");
    let e: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("metrics.json")).expect("metrics"))
            .expect("json");
    assert_eq!(e["stand"]["flat_stand"]["success_rate"], 1.0, "{e}");
    let push_min = ["push_front", "push_spin"]
        .iter()
        .map(|p| e["stand"][p]["success_rate"].as_f64().expect("push"))
        .fold(f64::INFINITY, f64::min);
    assert!(push_min < 1.0, "stand survived every push: {e}");
    // The perturbed walks are scenarios of their own; drift is only reported where the
    // robots walked (a stand controller does not).
    for ctl in ["stand", "walk", "hwcloco"] {
        for sc in ["flat_forward_latency", "flat_forward_weak_motors"] {
            let s = e[ctl][sc]["success_rate"].as_f64().expect(sc);
            assert!((0.0..=1.0).contains(&s), "{ctl} {sc}: {s}");
        }
    }
    assert!(
        e["stand"]["flat_forward"]["lateral_drift_per_10m"].is_null(),
        "{e}"
    );
    for ctl in ["stand", "walk"] {
        let h = e[ctl]["flat_forward"]["human_likeness_mse"]
            .as_f64()
            .expect("human-likeness");
        assert!(h.is_finite() && h > 0.0);
        assert!(e[ctl]["flat_forward"]["vx_abs_error"].as_f64().expect("vx") >= 0.0);
    }
    // The hierarchical controller reports how often the recovery policy acted.
    let rf = e["hwcloco"]["push_front"]["recovery_fraction"]
        .as_f64()
        .expect("recovery fraction");
    assert!((0.0..=1.0).contains(&rf), "{rf}");
    // ... and in the second after each push; a walk without pushes has no such share.
    let after = e["hwcloco"]["push_front"]["recovery_fraction_after_push"]
        .as_f64()
        .expect("recovery share after the push");
    assert!((0.0..=1.0).contains(&after), "{after}");
    assert!(
        e["hwcloco"]["flat_forward"]["recovery_fraction_after_push"].is_null(),
        "{e}"
    );
    let sel = output(&ws, "selector");
    for f in [
        "controller.json",
        "selector.onnx",
        "selector/weights.safetensors",
        "goal_tracking/policy/weights.safetensors",
        "recovery/env.toml",
        "curves.csv",
    ] {
        assert!(sel.join(f).is_file(), "missing {f}");
    }
    let rec = eval.join("recordings/hwcloco_push_front.mcap");
    let bytes = std::fs::read(&rec).expect("recording");
    let names: std::collections::BTreeSet<String> = mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == "/controller/active_policy")
        .map(|m| {
            let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
            v["policy"].as_str().expect("name").to_string()
        })
        .collect();
    assert!(
        !names.is_empty()
            && names
                .iter()
                .all(|n| n == "goal_tracking" || n == "recovery"),
        "{names:?}"
    );
    // The tables hold the numbers of metrics.json.
    let md = std::fs::read_to_string(eval.join("tables.md")).expect("tables");
    assert!(
        md.contains("| stand | flat_stand | 100.00 ± 0.00 |"),
        "{md}"
    );
    let csv = std::fs::read_to_string(eval.join("tables.csv")).expect("csv");
    assert!(csv.contains("walk,flat_forward,success_rate,"));
    // Recordings read back and carry the active policy.
    let rec = eval.join("recordings/walk_flat_stand.mcap");
    let bytes = std::fs::read(&rec).expect("recording");
    let mut active = 0;
    for msg in mcap::MessageStream::new(&bytes).expect("mcap") {
        let msg = msg.expect("message");
        if msg.channel.topic == "/controller/active_policy" {
            let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("json");
            assert_eq!(v["policy"], "policy");
            active += 1;
        }
    }
    assert_eq!(active, 300, "one active-policy message per control step");

    check_report(&ws, &e);

    // The curves as TensorBoard reads them: in the outputs, and live beside the logs
    // (the killed attempt's file and the resumed one's).
    check_tensorboard(&walk, &walk.join("curves.csv"), "iteration", true);
    check_tensorboard(&sel, &sel.join("curves.csv"), "step", true);
    let live = std::fs::read_dir(ws.path(".hwcpipe/logs"))
        .expect("logs")
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.is_dir()
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("walk-"))
        })
        .expect("a live TensorBoard directory for walk");
    let files = std::fs::read_dir(&live).expect("live").count();
    assert!(files >= 2, "one event file per attempt: {files}");
    check_tensorboard(&live, &walk.join("curves.csv"), "iteration", false);
}

/// Reads the event files in `dir` with the Python `tensorboard` package's reader (required
/// where `HWCPIPE_REQUIRE_TENSORBOARD=1`, as in CI) and checks each scalar series
/// against the CSV's column (as f32): all of them, or (`whole` false, a live directory
/// whose attempts overlap) the last value at each step.
fn check_tensorboard(dir: &Path, csv: &Path, step_column: &str, whole: bool) {
    let script = r#"
import csv, json, sys, math
from tensorboard.backend.event_processing import event_accumulator as ea
acc = ea.EventAccumulator(sys.argv[1], size_guidance={ea.SCALARS: 0})
acc.Reload()
out = {}
for tag in acc.Tags()["scalars"]:
    out[tag] = [[e.step, e.value] for e in acc.Scalars(tag)]
print(json.dumps(out))
"#;
    if !common::python_has("tensorboard", "HWCPIPE_REQUIRE_TENSORBOARD") {
        return;
    }
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(dir)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "tensorboard reader: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let series: std::collections::BTreeMap<String, Vec<(u64, f64)>> =
        serde_json::from_slice(&out.stdout).expect("json");
    let mut reader = csv::Reader::from_path(csv).expect("csv");
    let header: Vec<String> = reader
        .headers()
        .expect("header")
        .iter()
        .map(String::from)
        .collect();
    let rows: Vec<csv::StringRecord> = reader.records().map(|r| r.expect("row")).collect();
    let col = |name: &str| header.iter().position(|h| h == name).expect("column");
    let step = col(step_column);
    let mut checked = 0;
    for (tag, points) in &series {
        let name = tag.rsplit('/').next().expect("tag");
        let c = col(name);
        // The CSV's defined cells, as TensorBoard stores them (f32).
        let want: Vec<(u64, f64)> = rows
            .iter()
            .filter(|r| !r[c].is_empty())
            .map(|r| {
                let v: f64 = r[c].parse().expect("number");
                (r[step].parse().expect("step"), v as f32 as f64)
            })
            .collect();
        let got: Vec<(u64, f64)> = if whole {
            points.clone()
        } else {
            let last: std::collections::BTreeMap<u64, f64> = points.iter().copied().collect();
            last.into_iter().collect()
        };
        let same = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
        assert!(
            got.len() == want.len()
                && got
                    .iter()
                    .zip(&want)
                    .all(|(g, w)| g.0 == w.0 && same(g.1, w.1)),
            "{}: {tag}: TensorBoard {got:?} vs CSV {want:?}",
            dir.display()
        );
        checked += 1;
    }
    // Every column but the step, where it has a value.
    let defined = (0..header.len())
        .filter(|&c| c != step && rows.iter().any(|r| !r[c].is_empty()))
        .count();
    assert_eq!(
        checked,
        defined,
        "{}: tags {:?}",
        dir.display(),
        series.keys()
    );
}

/// Headless Chromium's screenshot of `page` at `window` ("width,height") into `png`.
fn screenshot(chromium: &str, page: &Path, png: &Path, window: &str) -> std::process::Output {
    Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
        ])
        .arg(format!("--window-size={window}"))
        .arg(format!("--screenshot={}", png.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium")
}

fn summary_of(report: &Path) -> String {
    std::fs::read_to_string(report.join("summary.md")).expect("summary")
}

/// The report: every source has its section, plots have data, the tables hold the
/// evaluation's numbers, `hwcpipe report` adds the run facts, and the page renders in
/// headless Chromium (required where `HWCPIPE_REQUIRE_CHROMIUM` is set, as in CI).
fn check_report(ws: &Ws, eval: &serde_json::Value) {
    let dir = output(ws, "report");
    let html = std::fs::read_to_string(dir.join("report.html")).expect("report");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).expect("metrics"))
            .expect("json");
    assert_eq!(m["empty_plots"], 0, "{m}");
    let plots = m["plots"].as_u64().expect("plots");
    assert!(plots >= 20, "{m}");
    assert_eq!(html.matches("<svg").count() as u64, plots);
    for fetch in ["<script", "<link", "src=\"http", "href=\"http", "url(http"] {
        assert!(
            !html.contains(fetch),
            "the page would fetch something: {fetch}"
        );
    }
    // The headline comes first: whether each controller walks, and the budget.
    let first = html.find("<h2>").map(|i| &html[i..]);
    assert!(
        first.is_some_and(|h| h.starts_with("<h2>Headline</h2>\n<h3>")),
        "the page opens on the headline"
    );
    assert!(html.contains("<h3>eval: does it walk?</h3>") && html.contains("<h3>Budget</h3>"));
    // Tables 2 and 3 as the paper lays them out, each beside the paper's rows.
    for table in [
        "<h3>eval: Table 2, terrains x speeds</h3>",
        "<h3>eval: Table 3, pushes while standing</h3>",
    ] {
        assert!(html.contains(table), "no {table} in the headline");
    }
    assert!(
        html.contains("<td>HWC-LoCo (paper)</td><td>99.13</td>"),
        "Table 3 lacks the paper's row"
    );
    let walks = if eval["stand"]["flat_forward"]["success_rate"].as_f64() >= Some(0.9)
        && eval["stand"]["flat_forward"]["vx_abs_error"].as_f64() <= Some(0.25)
    {
        "yes"
    } else {
        "no"
    };
    assert!(
        html.contains(&format!(
            "<tr><td>stand</td><td>forward</td><td><b>{walks}</b></td>"
        )),
        "the headline's verdict for stand is {walks}"
    );
    // A filmstrip per recorded episode, and one of the retargeted clip beside the human.
    assert!(
        html.contains("first recorded clip: the robot"),
        "no clip filmstrip"
    );
    assert!(
        html.contains("walk_flat_stand: filmstrip"),
        "no episode filmstrip"
    );
    // The families side by side: their curves as bands, their final figures as a table.
    assert!(
        html.contains("walker against recovery: families compared")
            && html.contains("walker against recovery: task reward r_T (per step)")
            && html.contains("<td>walker</td><td>1</td>")
            && html.contains("<td>recovery</td><td>1</td>"),
        "no comparison section"
    );
    assert!(summary_of(&dir).contains("| walker | 1 |"));
    for section in [
        "expert: retargeting quality",
        "walk: training curves",
        "uncertainty: uncertainty set",
        "recovery: training curves",
        "selector: training curves",
        "eval: evaluation",
        "Figure 8",
    ] {
        assert!(html.contains(section), "no {section} in the report");
    }
    let stand = eval["stand"]["flat_stand"]["success_rate"]
        .as_f64()
        .expect("rate");
    let cell = format!(
        "<td>stand</td><td>flat_stand</td><td>{:.2} ± 0.00</td>",
        stand * 100.0
    );
    assert!(html.contains(&cell), "the table lacks {cell}");
    let summary = summary_of(&dir);
    assert!(summary.starts_with("# tiny") && summary.contains("| stand | flat_stand |"));
    assert!(
        !summary.contains("per_clip."),
        "per-clip rows stay out of the summary"
    );

    let r = ws.hw(&["report", "pipelines/tiny.toml"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let page = PathBuf::from(r.stdout.trim());
    let full = std::fs::read_to_string(&page).expect("page");
    assert!(
        full.contains("<h2>Pipeline</h2>") && full.contains("up to date (cached)"),
        "{full}"
    );
    assert!(
        full.contains("<td>uncertainty</td><td>uncertainty_set</td><td>walk</td>"),
        "{full}"
    );
    assert!(
        full.contains("Stage run times (when each last ran") && !full.contains("<!--run-times-->"),
        "the headline gets the run times"
    );

    let chromium = ["chromium", "chromium-browser"].into_iter().find(|c| {
        Command::new(c)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    });
    let Some(chromium) = chromium else {
        assert!(
            std::env::var_os("HWCPIPE_REQUIRE_CHROMIUM").is_none(),
            "HWCPIPE_REQUIRE_CHROMIUM is set and no chromium was found"
        );
        eprintln!("no chromium: the screenshot check is left to CI");
        return;
    };
    let shot = ws.path("report.png");
    let out = screenshot(chromium, &page, &shot, "1280,4000");
    assert!(
        shot.is_file(),
        "no screenshot: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A blank page compresses to a few kB; plots and tables do not.
    let size = std::fs::metadata(&shot).expect("png").len();
    assert!(
        size > 60_000,
        "screenshot of {size} bytes: the page did not render"
    );

    // The filmstrip is drawn: alone on a page it renders to much more than the same strip
    // with its stick figures taken out (frame lines and labels only).
    let start = html.find("<svg class=\"filmstrip\"").expect("a filmstrip");
    let strip = &html[start..start + html[start..].find("</svg>").expect("svg end") + 6];
    let bare: String = strip
        .split("<path ")
        .enumerate()
        .map(|(i, part)| match i {
            0 => part,
            _ => part.split_once("/>").map_or("", |(_, rest)| rest),
        })
        .collect();
    assert!(
        bare.len() < strip.len() / 2,
        "the strip is mostly its figures"
    );
    let render = |name: &str, svg: &str| {
        let page = ws.path(&format!("{name}.html"));
        std::fs::write(
            &page,
            format!("<html><body style=\"margin:0\">{svg}</body></html>"),
        )
        .expect("page");
        let png = ws.path(&format!("{name}.png"));
        screenshot(chromium, &page, &png, "2000,260");
        std::fs::metadata(&png).map_or(0, |m| m.len())
    };
    let (drawn, empty) = (render("strip", strip), render("bare", &bare));
    assert!(
        empty > 0 && drawn > 2 * empty,
        "filmstrip screenshot {drawn} bytes vs {empty} without its figures: not drawn"
    );
}

#[test]
fn bad_training_settings_are_located_errors() {
    // A dry run of the pipeline fails; its stderr.
    let dry_run_error = |pipeline: &str| {
        let r = workspace(pipeline).hw(&["run", "pipelines/tiny.toml", "--dry-run"]);
        assert_ne!(r.code, 0);
        r.stderr
    };
    let bad = PIPELINE
        .replace(
            "steps_per_env = 8",
            "steps_per_env = 8\nlearning_rat = 1e-3",
        )
        .replace(
            "[stages.walk.ppo]",
            "[stages.walk.env.commands]\nvx = [1.0, 0.0]\n\n[stages.walk.ppo]",
        )
        .replace(
            "[stages.recovery.ppo]",
            "[stages.recovery.env.disturbances]\nhz = 2.0\n\n[stages.recovery.ppo]",
        );
    let err = dry_run_error(&bad);
    assert!(
        err.contains("tiny.toml:") && err.contains("stages.walk.ppo.learning_rat: unknown field"),
        "{err}"
    );
    assert!(err.contains("stages.walk.env.commands.vx"), "{err}");
    assert!(
        err.contains("stages.recovery.env.disturbances: the perturbation model comes from"),
        "{err}"
    );
    // Counts that cannot be zero are located too.
    let err =
        dry_run_error(&PIPELINE.replace("steps_per_env = 8", "steps_per_env = 8\nslices = 0"));
    assert!(
        err.contains("stages.walk.ppo.slices: must be at least 1"),
        "{err}"
    );
    // Estimator settings are checked once the [ppo] table decodes.
    let err = dry_run_error(&PIPELINE.replace(
        "estimator = { hidden = [32], latent = 4 }",
        "estimator = { hidden = [32], latent = 4, fourier_bands = 40 }",
    ));
    assert!(
        err.contains("stages.walk.ppo.estimator.fourier_bands: at most 16 bands"),
        "{err}"
    );
}

/// Out-of-range numbers and unknown reward terms, set from the command line, fail the
/// dry run (and `status`) with the stage key named, before anything runs.
#[test]
fn bad_numbers_and_reward_terms_fail_the_dry_run_with_their_key() {
    let ws = workspace(PIPELINE);
    let cases = [
        (
            "ppo.learning_rate=nan",
            "ppo.learning_rate: NaN is not a finite number",
        ),
        (
            "ppo.learning_rate=inf",
            "ppo.learning_rate: inf is not a finite number",
        ),
        (
            "ppo.learning_rate=-1.0",
            "ppo.learning_rate: must be a positive number",
        ),
        ("ppo.gamma=nan", "ppo.gamma: NaN is not a finite number"),
        ("ppo.gamma=2.0", "ppo.gamma: a discount lies in [0, 1]"),
        ("ppo.lam=-0.5", "ppo.lam: GAE's lambda lies in [0, 1]"),
        ("ppo.clip=-1.0", "ppo.clip: must be a positive number"),
        (
            "ppo.entropy_coef=inf",
            "ppo.entropy_coef: inf is not a finite number",
        ),
        (
            "ppo.max_grad_norm=0.0",
            "ppo.max_grad_norm: must be a positive number",
        ),
        (
            "env.rewards.weights.alive=nan",
            "env.rewards.weights.alive: NaN is not a finite number",
        ),
        (
            "env.rewards.weights.alvie=1.0",
            "env.rewards.weights.alvie: unknown reward term (known: ",
        ),
    ];
    for (set, expect) in cases {
        let set = format!("stages.walk.{set}");
        for cmd in ["run", "status"] {
            let mut args = vec![cmd, "pipelines/tiny.toml", "--set", &set];
            if cmd == "run" {
                args.push("--dry-run");
            }
            let r = ws.hw(&args);
            assert_eq!(
                r.code, 2,
                "{cmd} --set {set}: exit {}\n{}",
                r.code, r.stderr
            );
            assert!(
                r.stderr.contains(&format!("stages.walk.{expect}")),
                "{cmd} --set {set}:\n{}",
                r.stderr
            );
            assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
        }
    }
}
