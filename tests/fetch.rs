//! The `fetch_motions` stage against the offline mirror and a real HTTP server on
//! 127.0.0.1 that serves the mirror with one corrupted file and one missing file.

mod common;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use common::Ws;

fn sha_of(rel: &str) -> String {
    let sums = std::fs::read_to_string(common::cmu_data().join("SHA256SUMS")).expect("SHA256SUMS");
    sums.lines()
        .find_map(|l| {
            l.split_once("  ")
                .filter(|(_, p)| *p == rel)
                .map(|(h, _)| h.to_string())
        })
        .unwrap_or_else(|| panic!("{rel} not in SHA256SUMS"))
}

fn manifest(trials: &[&str]) -> String {
    let mut s = format!(
        "[motion_set]\nname = \"mini\"\n\n[[skeleton]]\nsubject = \"35\"\nsha256 = \"{}\"\n",
        sha_of("subjects/35/35.asf")
    );
    for t in trials {
        s.push_str(&format!(
            "\n[[clip]]\nsubject = \"35\"\ntrial = \"{t}\"\nlabel = \"walk\"\nsha256 = \"{}\"\n",
            sha_of(&format!("subjects/35/35_{t}.amc"))
        ));
    }
    s
}

/// Serves the mirror; `corrupt` gets one byte changed, `missing` answers 404.
struct Server {
    port: u16,
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    fn start(corrupt: &'static str, missing: &'static str) -> Server {
        let server = tiny_http::Server::http("127.0.0.1:0").expect("bind 127.0.0.1");
        let port = server.server_addr().to_ip().expect("ip").port();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let handle = std::thread::spawn(move || {
            while !flag.load(Ordering::SeqCst) {
                let Ok(Some(rq)) = server.recv_timeout(std::time::Duration::from_millis(50)) else {
                    continue;
                };
                let rel = rq.url().trim_start_matches('/').to_string();
                let path = common::cmu_data().join(&rel);
                let resp = if rel == missing || rel.contains("..") || !path.is_file() {
                    tiny_http::Response::from_data(b"not found".to_vec()).with_status_code(404)
                } else {
                    let mut bytes = std::fs::read(&path).unwrap_or_default();
                    if rel == corrupt && !bytes.is_empty() {
                        let mid = bytes.len() / 2;
                        bytes[mid] ^= 0x20;
                    }
                    tiny_http::Response::from_data(bytes)
                };
                let _ = rq.respond(resp);
            }
        });
        Server {
            port,
            stop,
            handle: Some(handle),
        }
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

fn ws_with(trials: &[&str], stage_extra: &str) -> Ws {
    let ws = Ws::new();
    ws.write("motions/mini.toml", &manifest(trials));
    ws.write(
        "pipelines/fetch.toml",
        &format!("[stages.motions]\nkind = \"fetch_motions\"\nmanifest = \"mini\"\nretries = 1\ntimeout_s = 10\n{stage_extra}"),
    );
    ws
}

fn run(ws: &Ws, mirror_env: Option<&PathBuf>) -> common::Run {
    let mut c = ws.cmd(&["run", "pipelines/fetch.toml"]);
    c.env_remove("HWCPIPE_MOCAP_MIRROR");
    if let Some(m) = mirror_env {
        c.env("HWCPIPE_MOCAP_MIRROR", m);
    }
    common::Run::from(c.output().expect("run"))
}

#[test]
fn http_fetch_verifies_checksums_and_reports_corruption_and_404() {
    let server = Server::start("subjects/35/35_02.amc", "subjects/35/35_03.amc");
    let base = format!("base_url = \"{}\"\n", server.url());

    let good = ws_with(&["01"], &base);
    let r = run(&good, None);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.status_of("motions").as_deref(), Some("ran"));
    let lock = good.read("pipelines/fetch.lock");
    assert!(
        lock.contains("subjects/35/35_01.amc") && lock.contains("clips = 1.0"),
        "{lock}"
    );

    let corrupt = ws_with(&["01", "02"], &base);
    let r = run(&corrupt, None);
    assert_eq!(r.code, 1);
    let want = sha_of("subjects/35/35_02.amc");
    assert!(
        r.stderr
            .contains("subjects/35/35_02.amc: checksum mismatch"),
        "{}",
        r.stderr
    );
    // The expected hash and the manifest line that pins it.
    let text = corrupt.read("motions/mini.toml");
    let line = text
        .lines()
        .position(|l| l.contains(&want))
        .expect("pinned")
        + 1;
    assert!(
        r.stderr
            .contains(&format!("expected sha256 {want} (pinned at "))
            && r.stderr.contains(&format!("mini.toml:{line}), got ")),
        "{}",
        r.stderr
    );
    assert!(
        !corrupt.path("pipelines/fetch.lock").exists()
            || !corrupt
                .read("pipelines/fetch.lock")
                .contains("[stages.motions]")
    );

    let missing = ws_with(&["03"], &base);
    let r = run(&missing, None);
    assert_eq!(r.code, 1);
    assert!(
        r.stderr.contains("subjects/35/35_03.amc") && r.stderr.contains("HTTP 404"),
        "{}",
        r.stderr
    );
}

#[test]
fn without_network_or_mirror_the_error_says_what_to_set() {
    // Nothing listens on port 9 of loopback (discard is not run here).
    let ws = ws_with(&["01"], "base_url = \"http://127.0.0.1:9\"\n");
    let r = run(&ws, None);
    assert_eq!(r.code, 1);
    assert!(r.stderr.contains("HWCPIPE_MOCAP_MIRROR="), "{}", r.stderr);
    assert!(r.stderr.contains("`mirror` parameter"), "{}", r.stderr);
}

#[test]
fn mirror_from_env_or_param_gives_the_same_key_and_output() {
    let ws = ws_with(&["01", "02"], "");
    let r = run(&ws, Some(&common::cmu_data()));
    assert_eq!(r.code, 0, "{}", r.stderr);
    let lock_env = ws.read("pipelines/fetch.lock");

    let other = ws_with(
        &["01", "02"],
        &format!("mirror = \"{}\"\n", common::cmu_data().display()),
    );
    let r = run(&other, None);
    assert_eq!(r.code, 0, "{}", r.stderr);
    // Where the bytes came from is not part of the key: same lock, byte for byte.
    assert_eq!(lock_env, other.read("pipelines/fetch.lock"));
    assert!(lock_env.contains("frames = 764.0"), "{lock_env}");
}

#[test]
fn the_shipped_manifest_covers_the_whole_index() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let set = hwcpipe::motion::manifest::load(
        &root.join("motions/cmu_locomotion.toml"),
        "cmu_locomotion.toml",
    )
    .expect("manifest loads");
    let index: toml::Table = toml::from_str(
        &std::fs::read_to_string(common::cmu_data().join("INDEX.toml")).expect("index"),
    )
    .expect("toml");
    let clips = index["clip"].as_array().expect("clips");
    assert_eq!(set.clips.len(), clips.len());
    for c in clips {
        let name = format!(
            "{}_{}",
            c["subject"].as_str().unwrap_or(""),
            c["trial"].as_str().unwrap_or("")
        );
        let spec = set
            .clips
            .iter()
            .find(|s| s.name() == name)
            .unwrap_or_else(|| panic!("{name} missing"));
        assert_eq!(spec.sha256, c["sha256"].as_str().unwrap_or(""));
        assert_eq!(spec.label.as_str(), c["label"].as_str().unwrap_or(""));
    }
}

#[test]
fn a_bad_manifest_is_reported_with_line_and_key() {
    let ws = ws_with(&["01"], "");
    ws.write(
        "motions/mini.toml",
        &manifest(&["01"]).replace("label = \"walk\"", "label = \"dance\""),
    );
    let r = run(&ws, Some(&common::cmu_data()));
    // Refused as the pipeline loads (exit 2), before anything is fetched.
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("motions/mini.toml:11:"), "{}", r.stderr);
    assert!(r.stderr.contains("unknown variant `dance`"), "{}", r.stderr);
}

/// Copies these files of the repository's `data/cmu` into the workspace's own copy.
fn ship(ws: &Ws, rels: &[&str]) {
    for rel in rels {
        let to = ws.path(&format!("data/cmu/{rel}"));
        std::fs::create_dir_all(to.parent().expect("parent")).expect("mkdir");
        std::fs::copy(common::cmu_data().join(rel), to).expect("copy");
    }
}

#[test]
fn the_workspace_copy_comes_first_and_only_what_it_lacks_is_downloaded() {
    // The server has no 35_01: it must come from data/cmu; 35_02 is not there, so it is
    // downloaded (verified as always).
    let server = Server::start("", "subjects/35/35_01.amc");
    let ws = ws_with(&["01", "02"], &format!("base_url = \"{}\"\n", server.url()));
    ship(&ws, &["subjects/35/35.asf", "subjects/35/35_01.amc"]);
    let r = run(&ws, None);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);

    // The same key and output as a run that takes everything from a mirror.
    let mirrored = ws_with(&["01", "02"], "");
    assert_eq!(run(&mirrored, Some(&common::cmu_data())).code, 0);
    assert_eq!(
        ws.read("pipelines/fetch.lock"),
        mirrored.read("pipelines/fetch.lock")
    );
}

#[test]
fn offline_with_the_shipped_copy_needs_no_variable() {
    // Nothing listens on port 9 of loopback: every byte must come from data/cmu.
    let ws = ws_with(&["01", "02"], "base_url = \"http://127.0.0.1:9\"\n");
    ship(
        &ws,
        &[
            "subjects/35/35.asf",
            "subjects/35/35_01.amc",
            "subjects/35/35_02.amc",
        ],
    );
    let r = run(&ws, None);
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert_eq!(r.status_of("motions").as_deref(), Some("ran"));
}

#[test]
fn a_changed_shipped_file_is_an_error_naming_it() {
    let ws = ws_with(&["01"], "base_url = \"http://127.0.0.1:9\"\n");
    ship(&ws, &["subjects/35/35.asf", "subjects/35/35_01.amc"]);
    let clip = ws.path("data/cmu/subjects/35/35_01.amc");
    let mut bytes = std::fs::read(&clip).expect("clip");
    bytes[100] ^= 0x20;
    std::fs::write(&clip, bytes).expect("write");
    let r = run(&ws, None);
    assert_eq!(r.code, 1);
    assert!(
        r.stderr.contains("data/cmu/subjects/35/35_01.amc: sha256 ")
            && r.stderr.contains("but the manifest pins ")
            && r.stderr.contains("mini.toml:"),
        "{}",
        r.stderr
    );

    // An explicit `local` that does not exist is a located error.
    let ws = ws_with(&["01"], "local = \"no/such/dir\"\n");
    let r = run(&ws, None);
    assert_eq!(r.code, 2, "a config error");
    assert!(
        r.stderr.contains("fetch.toml:") && r.stderr.contains("local copy not found"),
        "{}",
        r.stderr
    );
}
