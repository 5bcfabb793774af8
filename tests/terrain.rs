//! Terrains: generation, determinism, the rapier heightfield matching the height grid,
//! and located errors for bad terrain files.

use hwcpipe::sim::terrain::{self, Terrain};

fn root() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn build(name: &str, seed: u64) -> Terrain {
    terrain::load(&root(), name, seed).expect("terrain")
}

#[test]
fn heightfield_matches_the_grid_at_every_type() {
    for name in ["rough", "slopes", "stairs", "obstacles", "curriculum"] {
        let t = build(name, 3);
        let g = t.grid.as_ref().expect("grid");
        let hf = t
            .shape
            .as_ref()
            .and_then(|s| s.as_heightfield())
            .expect("a heightfield");
        let pose = terrain::heightfield_pose(g);
        let (mut worst, mut spread, mut checked) = (0.0f64, 0.0f64, 0);
        // Every vertex of the collider's triangles, mapped to the world, lies on the grid:
        // orientation, row order and scale agree.
        for k in 0..2000 {
            let i = (k * 37) % hf.nrows();
            let j = (k * 91) % hf.ncols();
            let (a, b) = hf.triangles_at(i, j);
            for tri in [a, b].into_iter().flatten() {
                for v in [tri.a, tri.b, tri.c] {
                    let w = pose * v;
                    let h = t.height_at(w.x as f64, w.y as f64);
                    worst = worst.max((w.z as f64 - h).abs());
                    spread = spread.max(h.abs());
                    checked += 1;
                }
            }
        }
        assert!(checked > 1000, "{name}: {checked} vertices");
        assert!(
            worst < 1e-4,
            "{name}: heightfield and grid differ by {worst} m"
        );
        assert!(spread > 0.01, "{name}: the terrain is flat ({spread} m)");
    }
}

#[test]
fn terrains_are_deterministic_from_their_seed() {
    let a = build("curriculum", 5);
    let b = build("curriculum", 5);
    let c = build("curriculum", 6);
    let (ga, gb, gc) = (a.grid.unwrap(), b.grid.unwrap(), c.grid.unwrap());
    assert_eq!(ga.heights, gb.heights);
    assert_ne!(ga.heights, gc.heights);
}

#[test]
fn the_curriculum_grid_has_every_type_and_harder_levels_further_out() {
    let t = build("curriculum", 1);
    assert_eq!((t.levels, t.columns), (10, 10));
    for kind in terrain::TYPES {
        assert!(t.tiles.iter().any(|x| x.kind == kind), "no {kind} column");
    }
    // The roughest point of a stairs column grows with the level.
    let col = t.tiles.iter().find(|x| x.kind == "stairs").unwrap().column;
    let relief = |level: usize| {
        let o = t.tile_origin(level, col);
        (0..80)
            .map(|i| t.height_at(o.x - 4.0 + i as f64 * 0.1, o.y).abs())
            .fold(0.0, f64::max)
    };
    assert!(
        relief(9) > relief(1) + 0.1,
        "{} vs {}",
        relief(9),
        relief(1)
    );
    // Robots spawn on a flat platform at each tile centre (rough tiles are bumpy all over).
    for tile in t.tiles.iter().filter(|x| x.kind != "rough") {
        let o = t.tile_origin(tile.level, tile.column);
        let dh = (t.height_at(o.x + 0.5, o.y + 0.5) - o.z).abs();
        assert!(dh < 1e-3, "{tile:?}: platform not flat ({dh} m)");
    }
}

/// The official grid: 20 levels x 12 columns (of 8 m tiles here), two columns per official type
/// (stairs raised and sunken), 0.10 m steps at level 0 and 0.20 m at level 19, slopes of
/// 8.53 degrees (a rise over run of 0.15) at the top.
#[test]
fn the_hwcloco_grid_is_the_official_one_within_this_generator() {
    let t = build("hwcloco", 1);
    assert_eq!((t.levels, t.columns, t.tile_size), (20, 12, 8.0));
    let columns = |kind: &str| {
        t.tiles
            .iter()
            .filter(|x| x.level == 0 && x.kind == kind)
            .count()
    };
    let counts: Vec<usize> = terrain::TYPES.iter().map(|k| columns(k)).collect();
    assert_eq!(counts.iter().sum::<usize>(), 12);
    assert_eq!(columns("stairs"), 4, "{counts:?}");
    for kind in ["flat", "rough", "slopes", "obstacles"] {
        assert_eq!(columns(kind), 2, "{kind}: {counts:?}");
    }
    let stairs = t
        .tiles
        .iter()
        .find(|x| x.kind == "stairs" && x.sign > 0.0)
        .unwrap();
    let rise = |level: usize| {
        let o = t.tile_origin(level, stairs.column);
        // The top riser: five steps of 0.45 m down from the tile's edge, 4 - 2.25 m out.
        t.height_at(o.x + 1.6, o.y) - t.height_at(o.x + 1.9, o.y)
    };
    assert!((rise(0) - 0.10).abs() < 0.011, "level 0 step {}", rise(0));
    assert!(
        (rise(19) - 0.20).abs() < 0.011,
        "level 19 step {}",
        rise(19)
    );
    let slope = t
        .tiles
        .iter()
        .find(|x| x.kind == "slopes" && x.level == 19)
        .unwrap();
    let o = t.tile_origin(19, slope.column);
    let grade = (t.height_at(o.x + 1.5, o.y) - t.height_at(o.x + 2.5, o.y)).abs();
    assert!((grade - 0.15).abs() < 0.01, "grade {grade}");
}

#[test]
fn slopes_reach_twenty_degrees_at_full_difficulty() {
    let t = build("slopes", 1);
    let tile = t.tiles.iter().find(|x| x.difficulty == 1.0).unwrap();
    let o = t.tile_origin(tile.level, tile.column);
    let (a, b) = (t.height_at(o.x + 2.0, o.y), t.height_at(o.x + 3.0, o.y));
    let angle = (a - b).abs().atan().to_degrees();
    assert!((angle - 20.0).abs() < 0.5, "{angle} degrees");
}

#[test]
fn a_bad_terrain_file_names_file_line_and_key() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("bad.toml");
    std::fs::write(
        &p,
        "[terrain]\nname = \"bad\"\nlevels = 0\ntypes = { lava = 1.0 }\n",
    )
    .expect("write");
    let msg = format!("{:#}", terrain::load_file(&p).expect_err("an error"));
    assert!(
        msg.contains("bad.toml:3:") && msg.contains("terrain.levels"),
        "{msg}"
    );
    assert!(
        msg.contains("bad.toml:4:") && msg.contains("unknown terrain type"),
        "{msg}"
    );
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(
        &unknown,
        "[terrain]\nname = \"x\"\ntypes = { flat = 1.0 }\nsize = 3\n",
    )
    .expect("write");
    let msg = format!("{:#}", terrain::load_file(&unknown).expect_err("an error"));
    assert!(
        msg.contains("unknown.toml:4:") && msg.contains("terrain.size: unknown field `size`"),
        "{msg}"
    );
    let missing = terrain::load(&root(), "lava", 0).expect_err("an error");
    assert!(
        format!("{missing:#}").contains("curriculum, flat"),
        "{missing:#}"
    );
}

#[test]
fn the_stand_controller_holds_on_the_centre_platform_of_stairs() {
    use hwcpipe::env::config::EnvConfig;
    use hwcpipe::eval::Agent;
    use hwcpipe::eval::rollout::{RolloutOptions, rollout};
    let robot = hwcpipe::robot::spec::load(&root(), "h1").expect("h1");
    let mut env = EnvConfig::nominal();
    env.init.position = 0.3;
    let r = rollout(
        &robot,
        Agent::stand(),
        &RolloutOptions {
            envs: 4,
            seconds: 3.0,
            seed: 1,
            threads: 2,
            push_n: 0.0,
            sim: Default::default(),
            terrain: build("stairs", 1),
            env: Some(env),
            record: None,
        },
    )
    .expect("rollout");
    assert_eq!(r.fell_fraction, 0.0, "{r:?}");
    assert!((r.base_height_mean - 1.02).abs() < 0.05, "{r:?}");
}

#[test]
fn feet_on_a_flat_heightfield_carry_exactly_the_robot_weight() {
    use hwcpipe::env::config::EnvConfig;
    use hwcpipe::eval::Agent;
    use hwcpipe::eval::rollout::{RolloutOptions, rollout};
    // A heightfield with zero relief: contact forces must read as on the plane (rapier's
    // contact clustering once made this 1.33 x weight).
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("level.toml");
    std::fs::write(
        &p,
        "[terrain]\nname = \"level\"\ntypes = { rough = 1.0 }\n[rough]\nheight = [0.0, 0.0]\n",
    )
    .expect("write");
    let level = Terrain::build(&terrain::load_file(&p).expect("file"), 0).expect("terrain");
    assert!(level.grid.is_some());
    let robot = hwcpipe::robot::spec::load(&root(), "h1").expect("h1");
    let r = rollout(
        &robot,
        Agent::stand(),
        &RolloutOptions {
            envs: 2,
            seconds: 1.0,
            seed: 0,
            threads: 1,
            push_n: 0.0,
            sim: Default::default(),
            terrain: level,
            env: Some(EnvConfig::nominal()),
            record: None,
        },
    )
    .expect("rollout");
    assert!(
        (r.foot_force_over_weight - 1.0).abs() < 0.03,
        "{}",
        r.foot_force_over_weight
    );
}
