//! The project-file loaders on arbitrary input: pipelines (with fragments, defaults,
//! matrices and every stage kind's checks), robot.toml, terrain files and motion-set
//! manifests. Errors are fine; a panic, an abort, a hang or a runaway allocation is a bug.
//! The first byte picks the loader, the rest is the file.
//! Run: `cargo +nightly fuzz run loaders fuzz/seeds/loaders -- -max_total_time=600`
//! (`fuzz/seeds/make_loader_seeds.sh` writes the seed corpus from the repository's own
//! files).
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

use hwcpipe::motion::manifest;
use hwcpipe::pipeline::config::{LoadOptions, load};
use hwcpipe::robot::spec;
use hwcpipe::sim::terrain;

/// A scratch workspace with the repository's robots, terrains, motions and fragments,
/// made once per process (in memory where /dev/shm exists).
fn root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let base = if Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        let root = base.join(format!("hwcpipe-fuzz-{}", std::process::id()));
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        for dir in ["robots", "terrains", "motions", "pipelines/fragments", "presets"] {
            copy_dir(&repo.join(dir), &root.join(dir));
        }
        std::fs::create_dir_all(root.join("robots/fuzz")).expect("scratch robot dir");
        root
    })
}

/// Heightfield cells of a terrain (tiles and border).
fn cells(t: &terrain::TerrainSection) -> f64 {
    let side = |tiles: usize| (tiles as f64 * t.tile_size + 2.0 * t.border) / t.resolution;
    side(t.levels) * side(t.columns)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("scratch dir");
    for e in std::fs::read_dir(from).expect("repository dir").flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).expect("copy");
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    let root = root();
    match which % 4 {
        0 => {
            let file = root.join("pipelines/fuzz.toml");
            std::fs::write(&file, text.as_bytes()).expect("write");
            static REGISTRY: OnceLock<hwcpipe::pipeline::stage::Registry> = OnceLock::new();
            let opts = LoadOptions {
                root,
                sets: &[],
                registry: REGISTRY.get_or_init(hwcpipe::stages::registry),
            };
            if let Ok(p) = load(&file, &opts) {
                let _ = hwcpipe::pipeline::graph::Dag::build(&p);
            }
        }
        1 => {
            // robots/fuzz/robot.toml reaches the H1 URDF as `../h1/h1.urdf`.
            let file = root.join("robots/fuzz/robot.toml");
            std::fs::write(&file, text.as_bytes()).expect("write");
            let _ = spec::load_spec(&file);
        }
        2 => {
            let file = root.join("terrains/fuzz.toml");
            std::fs::write(&file, text.as_bytes()).expect("write");
            // The loader bounds the grid at 20 M cells; building one that large takes
            // seconds, so only small ones are built here.
            if let Ok(t) = terrain::load_file(&file)
                && cells(&t.terrain) <= 1.0e6
            {
                let _ = terrain::Terrain::build(&t, 1);
            }
        }
        _ => {
            let _ = manifest::parse("fuzz.toml", &text);
        }
    }
});
