//! Values the loader must refuse where they are written: each bad setting below, given to
//! the quickstart pipeline, fails `--dry-run` with exit 2 at its key with a clear
//! message (the ranges declared on the parameter types, finiteness, the relations between
//! settings), and the real run refuses it the same way before anything runs.

mod common;

use common::{Run, Ws};

fn workspace() -> Ws {
    let ws = Ws::new();
    ws.copy_from_repo(&["robots", "motions", "terrains", "pipelines", "presets"]);
    ws
}

/// `--set` overrides of the quickstart (several separated by a space), the key the error
/// must name, and a word of its message.
const BAD_SETTINGS: &[(&str, &str, &str)] = &[
    (
        "stages.goal_tracking.ppo.policy.init_std=-1.0",
        "ppo.policy.init_std",
        "greater than 0",
    ),
    (
        "stages.goal_tracking.ppo.policy.init_std=nan",
        "ppo.policy.init_std",
        "not a finite number",
    ),
    (
        "stages.goal_tracking.ppo.critic_hidden=[0]",
        "ppo.critic_hidden[0]",
        "at least 1",
    ),
    (
        "stages.goal_tracking.ppo.policy.hidden=[0]",
        "ppo.policy.hidden[0]",
        "at least 1",
    ),
    (
        "stages.goal_tracking.ppo.policy.hidden=[]",
        "ppo.policy.hidden",
        "at least 1 item",
    ),
    (
        "stages.recovery.constraint.cost_limit=nan",
        "constraint.cost_limit",
        "not a finite number",
    ),
    (
        "stages.goal_tracking.ppo.minibatches=100000",
        "ppo.minibatches",
        "samples per update",
    ),
    (
        "stages.goal_tracking.ppo.slices=100000",
        "ppo.slices",
        "samples per update",
    ),
    (
        "stages.goal_tracking.env.obs_scales.dof_vel=nan",
        "env.obs_scales.dof_vel",
        "finite",
    ),
    (
        "stages.goal_tracking.env.obs_scales.dof_vel=-1.0",
        "env.obs_scales.dof_vel",
        "at least 0",
    ),
    (
        "stages.goal_tracking.env.terminations.max_roll=-1.0",
        "env.terminations.max_roll",
        "greater than 0",
    ),
    (
        "stages.goal_tracking.env.curriculum.up=nan",
        "env.curriculum.up",
        "finite",
    ),
    (
        "stages.goal_tracking.env.curriculum.up=2.0",
        "env.curriculum.up",
        "at most 1",
    ),
    (
        "stages.goal_tracking.env.noise.scale=-1.0",
        "env.noise.scale",
        "at least 0",
    ),
    (
        "stages.goal_tracking.env.disturbances={enabled=true,hz=0.0}",
        "env.disturbances.hz",
        "greater than 0",
    ),
    (
        "stages.goal_tracking.env.disturbances.force_n=inf",
        "env.disturbances.force_n",
        "finite",
    ),
    (
        "stages.goal_tracking.ppo.history={frames=0,encoder=[64],merger=[32]}",
        "ppo.history.frames",
        "at least 1",
    ),
    (
        "stages.goal_tracking.ppo.history={frames=5,encoder=[],merger=[32]}",
        "ppo.history.encoder",
        "at least 1 item",
    ),
    (
        "stages.goal_tracking.ppo.steps_per_env=0",
        "ppo.steps_per_env",
        "at least 1",
    ),
    (
        "stages.goal_tracking.envs=2000000000",
        "stages.goal_tracking.envs",
        "at most 1048576",
    ),
    (
        "stages.goal_tracking.ppo.critic_hidden=[1000000000]",
        "ppo.critic_hidden[0]",
        "at most 65536",
    ),
    (
        "stages.goal_tracking.discriminator.hidden=[0]",
        "discriminator.hidden[0]",
        "at least 1",
    ),
    (
        "stages.selector.recovery=\"@expert\"",
        "stages.selector.recovery",
        "`expert` is a retarget stage; `recovery` takes the output of a train_policy stage",
    ),
    (
        "stages.goal_tracking.env.control_hz=33.0",
        "env.control_hz",
        "33 Hz does not divide robot h1_lower's physics_hz (200 Hz)",
    ),
    (
        "stages.report.sources=[\"README.md\"]",
        "stages.report.sources[0]",
        "is not a stage output",
    ),
    (
        "stages.goal_tracking.env.commands.curriculum={enabled=true,start_vx=[0.0,3.0]}",
        "env.commands.curriculum.start_vx",
        "within the command's own range",
    ),
    (
        "stages.report.compare=[{title=\"x\",groups={ppo=[]}}]",
        "stages.report.compare[0].groups.ppo",
        "name at least one run",
    ),
    (
        "stages.report.compare=[{title=\"x\",groups={ppo=[\"README.md\"]}}]",
        "stages.report.compare[0].groups.ppo[0]",
        "is not a stage output",
    ),
    (
        "stages.report.compare=[{title=\"x\",groups={ppo=[\"@expert\"]}}]",
        "stages.report.compare[0].groups.ppo[0]",
        "`expert` is a retarget stage",
    ),
    (
        "stages.eval.terrains=[] stages.eval.pushes=[] stages.eval.perturbations=[]",
        "stages.eval.terrains",
        "no scenario",
    ),
];

#[test]
fn bad_settings_fail_the_dry_run_at_their_key() {
    let ws = workspace();
    for (set, key, words) in BAD_SETTINGS {
        for dry in [true, false] {
            let mut args = vec!["run", "pipelines/quickstart.toml"];
            for one in set.split(' ') {
                args.extend(["--set", one]);
            }
            if dry {
                args.push("--dry-run");
            } else {
                // The real run must refuse before it runs anything (no store is made).
                args.extend(["--only", "motions"]);
            }
            let r = ws.hw(&args);
            assert_eq!(
                r.code, 2,
                "{set} (dry run {dry}): exit {}\n{}",
                r.code, r.stderr
            );
            assert!(
                r.stderr.contains("--set #1:1:")
                    && r.stderr.contains(key)
                    && r.stderr.contains(words),
                "{set}: expected `{key}` and `{words}` at its location in:\n{}",
                r.stderr
            );
            assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
        }
    }
    assert!(
        !ws.path(".hwcpipe/objects").exists()
            || std::fs::read_dir(ws.path(".hwcpipe/objects")).map_or(0, |d| d.count()) == 0,
        "a refused setting ran a stage"
    );
}

#[test]
fn a_misspelt_defaults_kind_is_an_error() {
    let ws = workspace();
    ws.write(
        "pipelines/bad.toml",
        "[defaults.train_polcy]\nenvs = 8\n[stages.a]\nkind = \"command\"\nrun = \"true\"\n",
    );
    let r = ws.hw(&["run", "pipelines/bad.toml", "--dry-run"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("pipelines/bad.toml:1:")
            && r.stderr.contains("defaults.train_polcy")
            && r.stderr.contains("unknown stage kind"),
        "{}",
        r.stderr
    );
}

#[test]
fn a_pipe_or_device_is_no_stage_input() {
    let ws = workspace();
    let fifo = ws.path("data/fifo");
    std::fs::create_dir_all(ws.path("data")).expect("mkdir");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success());
    assert!(made, "mkfifo");
    for input in ["data/fifo", "/dev/zero"] {
        ws.write(
            "pipelines/dev.toml",
            &format!(
                "[stages.a]\nkind = \"command\"\nrun = \"true\"\ninputs = {{ x = \"{input}\" }}\n"
            ),
        );
        let r = ws.hw(&["run", "pipelines/dev.toml", "--dry-run"]);
        assert_eq!(r.code, 2, "{input}: {}", r.stderr);
        assert!(
            r.stderr.contains("stages.a.inputs.x") && r.stderr.contains("not a regular file"),
            "{input}: {}",
            r.stderr
        );
    }
}

#[test]
fn a_thread_count_past_the_machine_is_refused_by_name() {
    let ws = workspace();
    let r = ws.hw(&[
        "run",
        "pipelines/quickstart.toml",
        "--dry-run",
        "--threads",
        "1000000",
    ]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("--threads") && r.stderr.contains("1000000 threads is more than"),
        "{}",
        r.stderr
    );
}

/// Env counts past the bound, or past this machine's free memory, are refused by name
/// before anything is allocated (an allocation failure would abort).
#[test]
fn an_env_count_past_memory_is_refused_before_allocating() {
    let ws = workspace();
    let r = ws.hw(&["rollout", "--robot", "h1", "--envs", "100000000"]);
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(
        r.stderr.contains("--envs") && r.stderr.contains("more than 1048576"),
        "{}",
        r.stderr
    );
    let free_gb = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find_map(|l| l.strip_prefix("MemAvailable:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1e6);
    // 1048576 envs need about 160 GB: past any machine this suite runs on.
    if free_gb < 150.0 {
        let r = ws.hw(&[
            "rollout",
            "--robot",
            "h1",
            "--envs",
            "1048576",
            "--seconds",
            "0.1",
        ]);
        assert_ne!(r.code, 0, "{}", r.stdout);
        assert!(
            r.stderr.contains("envs = 1048576 needs about") && r.stderr.contains("available"),
            "{}",
            r.stderr
        );
    }
}

/// NaN and infinities are refused wherever a project TOML file is read: a terrain file, a
/// robot.toml, an env file, at their line and key.
#[test]
fn non_finite_numbers_are_refused_in_every_project_file() {
    let ws = workspace();
    ws.write(
        "terrains/bad.toml",
        "[terrain]\nname = \"bad\"\ncolumns = 4\ndifficulty = [0.5, nan]\ntypes = { rough = 1.0 }\n",
    );
    let r = rollout_on_bad_terrain(&ws);
    assert_ne!(r.code, 0);
    assert!(
        r.stderr
            .contains("terrains/bad.toml:4:20: terrain.difficulty[1]: NaN is not a finite number"),
        "{}",
        r.stderr
    );
    let spec = ws.read("robots/h1_lower/robot.toml");
    let (before, after) = spec.split_once("action_scale = ").expect("action_scale");
    let rest = after.split_once('\n').map_or("", |(_, r)| r);
    ws.write(
        "robots/h1_lower/robot.toml",
        &format!("{before}action_scale = inf\n{rest}"),
    );
    let r = ws.hw(&["robot", "show", "h1_lower"]);
    refused(
        &r,
        None,
        &["robot.action_scale: inf is not a finite number"],
    );
    ws.write("env.toml", "[noise]\nscale = -inf\n");
    let r = ws.hw(&[
        "rollout", "--robot", "h1", "--env", "env.toml", "--envs", "1",
    ]);
    refused(&r, None, &["noise.scale: -inf is not a finite number"]);
}

/// Finite but impossible shapes are refused where they are written: terrain heights and
/// platforms, a robot's default pose outside its joint limits, its sole and keypoints, and
/// a URDF's inertias, origins and masses.
#[test]
fn impossible_shapes_are_refused_in_terrain_robot_and_urdf_files() {
    let ws = workspace();
    let terrain_errors = [
        ("[rough]\nheight = [1e6, 1e6]\n", "rough.height"),
        ("[rough]\ncell = 0.0\n", "rough.cell"),
        (
            "[stairs]\nstep_height = [100.0, 100.0]\n",
            "stairs.step_height",
        ),
        ("[obstacles]\nplatform = 100.0\n", "obstacles.platform"),
    ];
    for (table, key) in terrain_errors {
        ws.write(
            "terrains/bad.toml",
            &format!(
                "[terrain]\nname = \"bad\"\ncolumns = 4\n\
                 types = {{ rough = 0.5, stairs = 0.25, obstacles = 0.25 }}\n{table}"
            ),
        );
        let r = rollout_on_bad_terrain(&ws);
        refused(&r, None, &["terrains/bad.toml:6:", &format!(": {key}: ")]);
    }

    // A border wide enough to outgrow memory, though every tile is small.
    ws.write(
        "terrains/bad.toml",
        "[terrain]\nname = \"bad\"\nborder = 1e7\ntypes = { rough = 1.0 }\n",
    );
    let r = rollout_on_bad_terrain(&ws);
    refused(
        &r,
        None,
        &[
            "terrains/bad.toml:1:",
            "the heightfield (tiles and border) would exceed",
        ],
    );

    let spec = ws.read("robots/h1/robot.toml");
    let robot_errors = [
        (
            "left_knee_joint = 0.3",
            "left_knee_joint = 100.0",
            "default_angles.left_knee_joint: must lie within the joint's URDF limits",
        ),
        (
            "sole = { length = 0.28,",
            "sole = { length = -1.0,",
            "feet.sole.length: must be a length in (0, 1] m",
        ),
        (
            "link = \"left_hip_pitch_link\"\n",
            "link = \"left_hip_pitch_link\"\noffset = [1e3, 0.0, 0.0]\n",
            "keypoints[0].offset: an offset within +-2 m",
        ),
    ];
    for (from, to, message) in robot_errors {
        assert!(spec.contains(from), "{from}");
        ws.write("robots/h1/robot.toml", &spec.replacen(from, to, 1));
        let r = ws.hw(&["robot", "show", "h1"]);
        refused(&r, None, &["robots/h1/robot.toml:", message]);
    }
    ws.write("robots/h1/robot.toml", &spec);

    let urdf = ws.read("robots/h1/h1.urdf");
    let urdf_errors = [
        (
            urdf.replacen("ixx=\"0.0434765\"", "ixx=\"-1\"", 1),
            "inertia is not positive semi-definite",
        ),
        (
            urdf.replacen("<origin xyz=\"-0.0004 ", "<origin xyz=\"nan ", 1),
            "origin xyz and rpy must be numbers",
        ),
        (masses_set_to_zero(&urdf), "every link's mass is 0"),
    ];
    for (text, message) in urdf_errors {
        ws.write("robots/h1/h1.urdf", &text);
        let r = ws.hw(&["robot", "show", "h1"]);
        refused(&r, None, &["h1.urdf", message]);
    }
}

/// The URDF with every `<mass value="...">` set to 0.
fn masses_set_to_zero(urdf: &str) -> String {
    let mut out = String::new();
    let mut rest = urdf;
    while let Some(i) = rest.find("<mass value=\"") {
        let start = i + "<mass value=\"".len();
        out.push_str(&rest[..start]);
        let end = rest[start..].find('"').map_or(rest.len(), |e| start + e);
        out.push('0');
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

/// Mistakes the expansion used to pass along: vars that name each other in a cycle (they
/// reached bash as literal `${b}`), a `[defaults.<kind>]` value of the wrong type that every
/// stage overrides, and a rollout push no solver survives.
#[test]
fn cyclic_vars_mistyped_defaults_and_absurd_pushes_are_refused() {
    let ws = workspace();
    ws.write(
        "pipelines/cycle.toml",
        "[pipeline]\nname = \"cycle\"\n[vars]\na = \"${b}\"\nb = \"${a}\"\n\
         [stages.c]\nkind = \"command\"\nrun = \"echo ${a}\"\n",
    );
    let r = ws.hw(&["run", "pipelines/cycle.toml", "--dry-run"]);
    refused(
        &r,
        Some(2),
        &[
            "pipelines/cycle.toml:4:",
            "vars.a: the vars refer to one another in a cycle",
        ],
    );
    ws.write(
        "pipelines/chain.toml",
        "[pipeline]\nname = \"chain\"\n[vars]\na = \"${b}\"\nb = \"x\"\n\
         [stages.c]\nkind = \"command\"\nrun = \"test ${a} = x\"\n",
    );
    let r = ws.hw(&["run", "pipelines/chain.toml"]);
    assert_eq!(r.code, 0, "a chain of vars resolves: {}", r.stderr);

    ws.write(
        "pipelines/defaults.toml",
        "[pipeline]\nname = \"defaults\"\n[defaults.command]\nrun = 5\n\
         [stages.c]\nkind = \"command\"\nrun = \"echo hi\"\n",
    );
    let r = ws.hw(&["run", "pipelines/defaults.toml", "--dry-run"]);
    refused(
        &r,
        Some(2),
        &["pipelines/defaults.toml:4:7: defaults.command.run: wrong type"],
    );

    let r = ws.hw(&["rollout", "--robot", "h1", "--envs", "1", "--push", "1e308"]);
    refused(&r, Some(2), &["more than 10000 N"]);
}

/// A one-env rollout of H1 on `terrains/bad.toml`, which loads and checks the terrain.
fn rollout_on_bad_terrain(ws: &Ws) -> Run {
    ws.hw(&[
        "rollout",
        "--robot",
        "h1",
        "--terrain",
        "bad",
        "--envs",
        "1",
    ])
}

/// `r` failed (with `code` where given) and its stderr says every one of `needles`.
fn refused(r: &Run, code: Option<i32>, needles: &[&str]) {
    match code {
        Some(c) => assert_eq!(r.code, c, "{}", r.stderr),
        None => assert_ne!(r.code, 0, "{}", r.stderr),
    }
    for n in needles {
        assert!(r.stderr.contains(n), "no `{n}` in:\n{}", r.stderr);
    }
}

/// Pipelines too big to plan are refused before they expand: a stage id past what a file
/// name holds, and a matrix of a million stages (which took minutes and ignored SIGTERM).
#[test]
fn an_overlong_stage_id_and_a_huge_matrix_are_refused_at_once() {
    let ws = workspace();
    let long = "s".repeat(300);
    ws.write(
        "pipelines/long.toml",
        &format!(
            "[pipeline]\nname = \"long\"\n[stages.{long}]\nkind = \"command\"\nrun = \"true\"\n"
        ),
    );
    let r = ws.hw(&["run", "pipelines/long.toml", "--dry-run"]);
    refused(
        &r,
        Some(2),
        &["pipelines/long.toml:3:", "at most 128 of them"],
    );

    let axis: Vec<String> = (0..1000).map(|i| i.to_string()).collect();
    let axis = axis.join(", ");
    ws.write(
        "pipelines/huge.toml",
        &format!(
            "[pipeline]\nname = \"huge\"\n[stages.s]\nkind = \"command\"\nrun = \"true\"\n\
             matrix = {{ a = [{axis}], b = [{axis}] }}\n"
        ),
    );
    let started = std::time::Instant::now();
    let r = ws.hw(&["run", "pipelines/huge.toml", "--dry-run"]);
    refused(
        &r,
        Some(2),
        &[
            "pipelines/huge.toml:6:",
            "stages.s.matrix.b: the matrix makes 1000000 stages or more",
        ],
    );
    assert!(started.elapsed().as_secs() < 30, "{:?}", started.elapsed());
}

/// A motion set's mistakes fail `--dry-run` at their line in the manifest, as they fail
/// the run (the dry run used to pass them).
#[test]
fn a_bad_motion_manifest_fails_the_dry_run_at_its_line() {
    let ws = workspace();
    let good = ws.read("motions/cmu_locomotion.toml");
    let cases = [
        (
            good.replacen(
                "sha256 = \"f1fbd8abcd9073d24189d5f33b7220974b0ac4b5223fabbb0cc07799ec7a93b3\"",
                "sha256 = \"not-a-hash\"",
                1,
            ),
            "motions/cmu_locomotion.toml:13:",
        ),
        (
            good.replacen("frame_rate_hz = 120", "frame_rate_hz = 0", 1),
            "frame_rate_hz must be positive",
        ),
    ];
    for (text, needle) in cases {
        assert_ne!(text, good);
        ws.write("motions/cmu_locomotion.toml", &text);
        let r = ws.hw(&["run", "pipelines/quickstart.toml", "--dry-run"]);
        refused(&r, Some(2), &[needle]);
    }
}
