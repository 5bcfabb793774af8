//! The contract between the engine and a stage kind.
//!
//! A kind turns its TOML parameters into a prepared [`Stage`] that declares its inputs
//! (so the engine can hash them and draw the DAG) and later runs inside a [`StageCtx`].
//! Stages know nothing about caching, locks or the store.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::ProgressBar;

use crate::core::diag::{Diagnostic, Sources};
use crate::core::value::{SVal, Seg};

/// How the engine resolves an input's plain (non-`@`) value.
#[derive(Clone, Copy, Debug)]
pub enum InputKind {
    /// A file or directory relative to the workspace root.
    Path,
    /// A name resolved in a conventional folder (declared by the stage kinds, e.g. a robot
    /// name as `robots/<name>/`), or a path.
    Named(&'static NamedInput),
}

/// A kind of project input that may be given by name.
#[derive(Debug)]
pub struct NamedInput {
    /// What it is, for messages ("robot").
    pub what: &'static str,
    /// `<folder>/<name><suffix>` under the workspace root.
    pub folder: &'static str,
    pub suffix: &'static str,
    /// Files outside the resolved path whose content counts too (a robot's URDF kept
    /// elsewhere): editing them must invalidate the stage.
    pub companions: fn(&Path) -> Vec<PathBuf>,
}

/// One input a stage reads: `@stage`, `@stage/path` or a project path.
#[derive(Clone, Debug)]
pub struct InputDecl {
    /// Name the stage uses to look the resolved path up (also `HWCPIPE_IN_<NAME>`).
    pub name: String,
    /// The value as written.
    pub spec: String,
    /// Where it was written, relative to the stage table (for error messages).
    pub key: Vec<Seg>,
    pub kind: InputKind,
    /// The stage kinds whose output an `@stage` value may name (any, when empty): a wrong
    /// upstream is refused where it is written, not found missing a file at run time.
    pub from: &'static [&'static str],
}

impl InputDecl {
    /// The input a top-level parameter names, under the parameter's own name.
    pub fn param(name: &str, spec: &str, kind: InputKind) -> InputDecl {
        InputDecl {
            name: name.into(),
            spec: spec.into(),
            key: vec![Seg::Key(name.into())],
            kind,
            from: &[],
        }
    }

    /// Only the output of a stage of one of these kinds may be named with `@`.
    pub fn from(self, kinds: &'static [&'static str]) -> InputDecl {
        InputDecl {
            from: kinds,
            ..self
        }
    }
}

/// The parameters of one stage, with what is needed to report errors precisely.
pub struct Params<'a> {
    pub value: &'a SVal,
    pub sources: &'a Sources,
    pub prefix: Vec<Seg>,
    /// Workspace root, for parameters that name local places rather than inputs.
    pub root: &'a Path,
}

impl Params<'_> {
    /// Deserializes the stage table (minus `kind` and `needs`) into the kind's own type.
    pub fn decode<T: serde::de::DeserializeOwned>(&self) -> Result<T, Vec<Diagnostic>> {
        self.value.decode(self.sources, &self.prefix)
    }

    /// Decodes the table at `key` as overrides of `base` (a preset): keys it sets win,
    /// the rest keep the preset's values; keys in `replace_whole` (tagged variants, say)
    /// replace the preset's entry rather than merging into it. Errors point at the text.
    pub fn decode_over<T: serde::Serialize + serde::de::DeserializeOwned>(
        &self,
        key: &str,
        base: &T,
        replace_whole: &[&str],
    ) -> Result<T, Vec<Diagnostic>> {
        let k = [Seg::Key(key.into())];
        let mut base_v = toml::Value::try_from(base)
            .map_err(|e| vec![self.error(&k, format!("cannot apply the preset: {e}"))])?;
        let user = self.value.get(key).map(|e| &e.value);
        if let (Some(u), toml::Value::Table(t)) = (user.and_then(SVal::as_table), &mut base_v) {
            for r in replace_whole {
                if u.contains_key(*r) {
                    t.remove(*r);
                }
            }
        }
        let origin = user.map_or(&self.value.origin, |u| &u.origin);
        let mut merged = SVal::from_toml(&base_v, origin);
        if let Some(u) = user {
            merged.merge(u.clone());
        }
        let mut prefix = self.prefix.clone();
        prefix.extend_from_slice(&k);
        merged.decode(self.sources, &prefix)
    }

    /// An error located at `key` (a path inside the stage table).
    pub fn error(&self, key: &[Seg], message: impl Into<String>) -> Diagnostic {
        let mut full = self.prefix.clone();
        full.extend_from_slice(key);
        Diagnostic::at(
            self.sources,
            self.value.origin_of(key, false),
            &crate::core::value::path_string(&full),
            message,
        )
    }
}

pub trait StageKind: Send + Sync {
    fn name(&self) -> &'static str;
    fn summary(&self) -> &'static str;
    /// Parameters that say where or how, not what (a mirror location, a retry count):
    /// left out of the cache key, since the outputs do not depend on them.
    fn key_exempt(&self) -> &'static [&'static str] {
        &[]
    }
    fn prepare(&self, params: &Params<'_>) -> Result<Box<dyn Stage>, Vec<Diagnostic>>;
    /// The JSON Schema of the kind's parameters, from the type `prepare` decodes
    /// (`hwcpipe schema` assembles the pipeline's from these).
    fn schema(&self, generator: &mut schemars::SchemaGenerator) -> schemars::Schema;
}

pub trait Stage: Send + Sync {
    fn inputs(&self) -> Vec<InputDecl>;
    /// Writes the outputs into `ctx.out_dir`; a `metrics.json` there becomes the stage's
    /// metrics. Returns [`Interrupted`] (via anyhow) when it stopped on `ctx.cancelled()`.
    fn run(&self, ctx: &StageCtx<'_>) -> anyhow::Result<()>;
}

/// What a running stage gets from the engine.
pub struct StageCtx<'a> {
    pub id: &'a str,
    /// Fresh, empty output directory; becomes the stage's object on success.
    pub out_dir: PathBuf,
    /// Survives crashes and interrupts; handed back to the next run with the same key.
    pub checkpoint_dir: PathBuf,
    /// True when the checkpoint directory held something from an earlier attempt.
    pub resumed: bool,
    /// Absolute paths of the declared inputs, by name.
    pub inputs: BTreeMap<String, PathBuf>,
    pub seed: u64,
    /// Where the stage's full log goes.
    pub log_path: PathBuf,
    pub grace: std::time::Duration,
    /// Worker threads a stage may use (0: one per core). Outputs must not depend on it.
    pub threads: usize,
    pub cancel: &'a AtomicBool,
    pub progress: ProgressBar,
    /// The exclusive lock on `checkpoint_dir` this run holds (`<key>.writer` beside it).
    /// A stage that starts processes lets them inherit it, so a process outliving its
    /// `hwcpipe` keeps the next run from writing the same checkpoint beside it.
    pub writer: &'a std::fs::File,
}

impl StageCtx<'_> {
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }

    /// A thread pool of `threads` workers for the stage's data-parallel work.
    pub fn pool(&self) -> anyhow::Result<rayon::ThreadPool> {
        Ok(rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .build()?)
    }

    pub fn input(&self, name: &str) -> anyhow::Result<&Path> {
        self.inputs
            .get(name)
            .map(PathBuf::as_path)
            .ok_or_else(|| anyhow::anyhow!("stage {} has no input named {name}", self.id))
    }

    /// Appends a line to the stage's log (`hwcpipe show` names it), so a long stage's
    /// progress can be followed with `tail -f` whatever the verbosity. Logging is best
    /// effort: a log that cannot be written never fails the stage.
    pub fn log(&self, line: &str) {
        use std::io::Write;
        tracing::info!("{}: {line}", self.id);
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&self.log_path)
        {
            let _ = writeln!(f, "{line}");
        }
    }

    /// Reports progress (`done` of `total`) to the progress bar of this stage.
    pub fn set_progress(&self, done: u64, total: u64, message: &str) {
        self.progress.set_length(total);
        self.progress.set_position(done);
        self.progress.set_message(format!("{} {message}", self.id));
    }
}

/// A stage kind and the fingerprint of the code it runs (part of every key of the kind).
pub struct Registered {
    pub kind: Box<dyn StageKind>,
    /// blake3 of the source files the kind reaches (and, for science, what they are
    /// built from); made at build time.
    pub code: &'static str,
    /// Those files, relative to `src/`.
    pub files: &'static [&'static str],
}

/// The stage kinds a build knows (`stages::registry` makes it): the engine is handed one
/// and knows no kind by itself.
pub struct Registry(pub Vec<Registered>);

impl Registry {
    pub fn find(&self, name: &str) -> Option<&Registered> {
        self.0.iter().find(|k| k.kind.name() == name)
    }

    pub fn kinds(&self) -> impl Iterator<Item = &Registered> {
        self.0.iter()
    }

    pub fn names(&self) -> Vec<&'static str> {
        self.0.iter().map(|k| k.kind.name()).collect()
    }
}
