//! Loading a pipeline: parse the file, follow `extends` and `include`, apply `--set`,
//! check the schema, let each stage kind check its own parameters, and resolve every input.
//!
//! Every problem found is reported with file, line, column and key path; loading never
//! panics and collects as many errors as it can in one pass.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

pub use super::resources::Resources;
use super::stage::{InputDecl, InputKind, Params, Registered, Registry, Stage};
use super::validate::RangeCheck;
use crate::core::diag::{Diagnostic, Diagnostics, Origin, Sources};
use crate::core::value::{Node, SVal, Seg, parse_document, path_string};

/// A pipeline ready to plan: validated stages with resolved inputs.
pub struct Pipeline {
    pub name: String,
    pub seed: u64,
    pub description: Option<String>,
    /// The pipeline file, absolute.
    pub file: PathBuf,
    /// Workspace root that relative paths resolve against.
    pub root: PathBuf,
    pub stages: BTreeMap<String, StageDef>,
    pub sources: Sources,
}

pub struct StageDef {
    pub id: String,
    pub kind: String,
    /// Fingerprint of the code the kind runs (see build.rs).
    pub code: String,
    /// The stage's own `seed`, when written (a matrix's seed axis); otherwise the seed
    /// is derived from the pipeline seed and the stage id.
    pub seed: Option<u64>,
    /// Explicit `needs`, with where each was written.
    pub needs: Vec<Dep>,
    /// The stage table without `kind`, `needs` and the kind's key-exempt parameters:
    /// what the cache key hashes.
    pub params: toml::Value,
    pub inputs: Vec<ResolvedInput>,
    pub stage: Box<dyn Stage>,
    /// What a cluster job of the stage asks for (`[stages.<id>.resources]` over
    /// `[pipeline.resources]`); where and how it runs, so outside the key.
    pub resources: Resources,
}

#[derive(Clone, Debug)]
pub struct ResolvedInput {
    pub name: String,
    /// Full key path, e.g. `stages.plot.inputs.metrics`.
    pub key: String,
    pub spec: String,
    pub origin: Origin,
    pub source: InputSource,
    /// The kinds an upstream stage may be of (any, when empty).
    pub from: &'static [&'static str],
}

#[derive(Clone, Debug)]
pub enum InputSource {
    /// `@stage` (whole output) or `@stage/sub/path`.
    Upstream { stage: String, sub: Option<String> },
    /// A project file or directory (absolute path; `display` is as the user knows it),
    /// plus companion files whose content counts too (a robot's URDF kept elsewhere).
    Project {
        path: PathBuf,
        display: String,
        companions: Vec<PathBuf>,
    },
}

/// A dependency on another stage, and where it was written.
#[derive(Clone, Debug)]
pub struct Dep {
    pub stage: String,
    pub origin: Origin,
    pub key: String,
}

impl StageDef {
    /// Every stage this one depends on (`needs` and `@` inputs).
    pub fn deps(&self) -> Vec<Dep> {
        let mut out = self.needs.clone();
        for input in &self.inputs {
            if let InputSource::Upstream { stage, .. } = &input.source {
                out.push(Dep {
                    stage: stage.clone(),
                    origin: input.origin.clone(),
                    key: input.key.clone(),
                });
            }
        }
        out
    }

    /// The ids of the stages this one depends on, sorted and unique.
    pub fn dep_ids(&self) -> Vec<String> {
        let mut v: Vec<String> = self.deps().into_iter().map(|d| d.stage).collect();
        v.sort();
        v.dedup();
        v
    }
}

#[derive(Deserialize)]
struct PipelineHeader {
    name: Option<String>,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    description: Option<String>,
    /// Every stage's cluster resources, unless the stage sets them.
    #[serde(default)]
    resources: Resources,
}

pub struct LoadOptions<'a> {
    pub root: &'a Path,
    pub sets: &'a [String],
    /// The stage kinds the pipeline may use.
    pub registry: &'a Registry,
}

pub fn load(file: &Path, opts: &LoadOptions<'_>) -> Result<Pipeline, Diagnostics> {
    let mut sources = Sources::default();
    let file = absolute(file);
    let mut doc = load_with_extends(&file, opts.root, &mut sources, &mut Vec::new())?;
    for (i, set) in opts.sets.iter().enumerate() {
        doc.merge(parse_set(set, i, &mut sources)?);
    }
    build(doc, file, opts.root, sources, opts.registry)
}

fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

/// How a path is shown to the user: relative to the root when it lies below it.
pub fn display_path(root: &Path, path: &Path) -> String {
    let root = absolute(root);
    let path = absolute(path);
    match path.strip_prefix(&root) {
        Ok(rel) if !rel.as_os_str().is_empty() => rel.display().to_string(),
        _ => path.display().to_string(),
    }
}

fn load_with_extends(
    file: &Path,
    root: &Path,
    sources: &mut Sources,
    chain: &mut Vec<PathBuf>,
) -> Result<SVal, Diagnostics> {
    let shown = display_path(root, file);
    let text = std::fs::read_to_string(file)
        .map_err(|e| Diagnostic::new(format!("cannot read pipeline {shown}: {e}")))?;
    let id = sources.add(shown, text.clone());
    let mut doc = parse_document(sources, id, &text)?;
    chain.push(canonical(file));
    include_fragments(&mut doc, file, root, sources)?;

    let extends = doc
        .as_table_mut()
        .and_then(|t| t.get_mut("pipeline"))
        .and_then(|p| p.value.as_table_mut())
        .and_then(|p| p.remove("extends"));
    let Some(extends) = extends else {
        return Ok(doc);
    };
    let Some(base_name) = extends.value.as_str() else {
        return Err(Diagnostic::at(
            sources,
            &extends.value.origin,
            "pipeline.extends",
            format!(
                "expected a file name (string), found {}",
                extends.value.type_name()
            ),
        )
        .into());
    };
    // `extends` is relative to the file that says it, like an include.
    let base_path = file.parent().unwrap_or(Path::new(".")).join(base_name);
    if !base_path.is_file() {
        return Err(Diagnostic::at(
            sources,
            &extends.value.origin,
            "pipeline.extends",
            format!("file not found: {}", display_path(root, &base_path)),
        )
        .into());
    }
    if chain.contains(&canonical(&base_path)) {
        let names: Vec<String> = chain
            .iter()
            .chain(std::iter::once(&canonical(&base_path)))
            .map(|p| display_path(root, p))
            .collect();
        return Err(Diagnostic::at(
            sources,
            &extends.value.origin,
            "pipeline.extends",
            format!("extends cycle: {}", names.join(" -> ")),
        )
        .into());
    }
    let mut base = load_with_extends(&base_path, root, sources, chain)?;
    base.merge(doc);
    Ok(base)
}

/// `[pipeline] include = ["fragments/walking.toml"]`: files of `[fragments.<name>]`
/// tables (relative to the file that names them, like `extends`), merged under this file
/// in the order listed, so that this file's own fragments win.
fn include_fragments(
    doc: &mut SVal,
    file: &Path,
    root: &Path,
    sources: &mut Sources,
) -> Result<(), Diagnostics> {
    let include = doc
        .as_table_mut()
        .and_then(|t| t.get_mut("pipeline"))
        .and_then(|p| p.value.as_table_mut())
        .and_then(|p| p.remove("include"));
    let Some(include) = include else {
        return Ok(());
    };
    let Node::Array(items) = &include.value.node else {
        return Err(Diagnostic::at(
            sources,
            &include.value.origin,
            "pipeline.include",
            format!(
                "expected an array of file names, found {}",
                include.value.type_name()
            ),
        )
        .into());
    };
    let mut under: Option<SVal> = None;
    for (i, item) in items.iter().enumerate() {
        let key = format!("pipeline.include[{i}]");
        let fragments = read_fragment_file(item, &key, file, root, sources)?;
        match &mut under {
            None => under = Some(fragments),
            Some(u) => u.merge(fragments),
        }
    }
    if let Some(mut merged) = under {
        merged.origin = doc.origin.clone();
        merged.merge(doc.clone());
        *doc = merged;
    }
    Ok(())
}

/// One included file: a document of `[fragments.<name>]` tables and nothing else (it is
/// not a pipeline: it has no stages, and includes nothing itself).
fn read_fragment_file(
    item: &SVal,
    key: &str,
    file: &Path,
    root: &Path,
    sources: &mut Sources,
) -> Result<SVal, Diagnostics> {
    let Some(name) = item.as_str() else {
        return Err(Diagnostic::at(
            sources,
            &item.origin,
            key,
            format!("expected a file name (string), found {}", item.type_name()),
        )
        .into());
    };
    let path = file.parent().unwrap_or(Path::new(".")).join(name);
    let shown = display_path(root, &path);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Err(Diagnostic::at(
            sources,
            &item.origin,
            key,
            format!("file not found: {shown}"),
        )
        .into());
    };
    let id = sources.add(shown.clone(), text.clone());
    let included = parse_document(sources, id, &text)?;
    let errors: Vec<Diagnostic> = included
        .as_table()
        .into_iter()
        .flatten()
        .filter(|(k, _)| *k != "fragments")
        .map(|(k, e)| {
            Diagnostic::at(
                sources,
                &e.key_origin,
                k,
                format!(
                    "an included file holds only [fragments.<name>] tables ({shown} is included by {})",
                    display_path(root, file)
                ),
            )
        })
        .collect();
    if errors.is_empty() {
        Ok(included)
    } else {
        Err(Diagnostics(errors))
    }
}

fn canonical(p: &Path) -> PathBuf {
    std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf())
}

/// `--set stages.ID.key=value`: the value uses TOML syntax, so it is parsed as the
/// one-line document `stages.ID.key = value` (dotted and quoted keys work as in TOML).
fn parse_set(set: &str, index: usize, sources: &mut Sources) -> Result<SVal, Diagnostics> {
    let Some((key, value)) = set.split_once('=') else {
        return Err(Diagnostic::new(format!(
            "--set {set:?}: expected KEY=VALUE, e.g. --set stages.train.lr=0.001"
        ))
        .into());
    };
    let text = format!("{} = {}", key.trim(), value.trim());
    let id = sources.add(format!("--set #{}", index + 1), text.clone());
    parse_document(sources, id, &text).map_err(|d| {
        d.note("values use TOML syntax: quote strings, e.g. --set 'stages.a.msg=\"hi\"'")
            .into()
    })
}

fn build(
    doc: SVal,
    file: PathBuf,
    root: &Path,
    sources: Sources,
    registry: &Registry,
) -> Result<Pipeline, Diagnostics> {
    let mut doc = doc;
    let ranges = RangeCheck::new(registry)?;
    check_default_kinds(&doc, &sources, (registry, &ranges))?;
    super::expand::expand(&mut doc, &sources).map_err(Diagnostics)?;
    let table = doc.as_table().cloned().unwrap_or_default();
    let mut errors = unknown_top_level_keys(&table, &sources);

    let header = match table.get("pipeline") {
        Some(e) => match e
            .value
            .decode::<PipelineHeader>(&sources, &[Seg::Key("pipeline".into())])
        {
            Ok(h) => Some(h),
            Err(mut d) => {
                errors.append(&mut d);
                None
            }
        },
        None => Some(PipelineHeader {
            name: None,
            seed: 0,
            description: None,
            resources: Resources::default(),
        }),
    };
    let base_resources = header
        .as_ref()
        .map(|h| h.resources.clone())
        .unwrap_or_default();

    let mut stages = BTreeMap::new();
    match table.get("stages") {
        None => errors.push(Diagnostic::new(format!(
            "{}: the pipeline has no [stages.<id>] tables",
            display_path(root, &file)
        ))),
        Some(entry) => match entry.value.as_table() {
            None => errors.push(Diagnostic::at(
                &sources,
                &entry.value.origin,
                "stages",
                "expected a table of stages",
            )),
            Some(st) => {
                for (id, e) in st {
                    match build_stage(id, e, root, &sources, (registry, &ranges), &base_resources) {
                        Ok(def) => {
                            stages.insert(id.clone(), def);
                        }
                        Err(mut d) => errors.append(&mut d),
                    }
                }
            }
        },
    }

    errors.extend(reference_errors(&stages, &table, &sources));

    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }
    let header = header.unwrap_or(PipelineHeader {
        name: None,
        seed: 0,
        description: None,
        resources: Resources::default(),
    });
    let name = header.name.unwrap_or_else(|| {
        file.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "pipeline".into())
    });
    Ok(Pipeline {
        name,
        seed: header.seed,
        description: header.description,
        file,
        root: absolute(root),
        stages,
        sources,
    })
}

/// `@stage` references to stages that do not exist, or to a stage of a kind whose output
/// the input cannot be.
fn reference_errors(
    stages: &BTreeMap<String, StageDef>,
    table: &BTreeMap<String, crate::core::value::Entry>,
    sources: &Sources,
) -> Vec<Diagnostic> {
    let mut errors = Vec::new();
    // Upstreams of a kind whose output the input cannot be.
    for def in stages.values() {
        for input in &def.inputs {
            if let InputSource::Upstream { stage, .. } = &input.source
                && let Some(up) = stages.get(stage)
                && !input.from.is_empty()
                && !input.from.contains(&up.kind.as_str())
            {
                errors.push(Diagnostic::at(
                    sources,
                    &input.origin,
                    &input.key,
                    format!(
                        "`{stage}` is a {} stage; `{}` takes the output of a {} stage",
                        up.kind,
                        input.name,
                        input.from.join(" or ")
                    ),
                ));
            }
        }
    }

    // References to stages that do not exist.
    for def in stages.values() {
        for dep in def.deps() {
            if !table_has_stage(table, &dep.stage) {
                let known: Vec<&str> = stages.keys().map(String::as_str).collect();
                errors.push(
                    Diagnostic::at(
                        sources,
                        &dep.origin,
                        &dep.key,
                        format!("no stage named `{}`", dep.stage),
                    )
                    .note(format!("stages in this pipeline: {}", known.join(", "))),
                );
            }
        }
    }

    errors
}

fn table_has_stage(table: &BTreeMap<String, crate::core::value::Entry>, id: &str) -> bool {
    table.get("stages").and_then(|s| s.value.get(id)).is_some()
}

/// The longest stage id: it names log files and directories, which a file system caps
/// at 255 bytes.
const MAX_ID_LEN: usize = 128;

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= MAX_ID_LEN
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// After expansion only `[pipeline]` and `[stages.<id>]` are left; anything else is a typo.
fn unknown_top_level_keys(
    table: &BTreeMap<String, crate::core::value::Entry>,
    sources: &Sources,
) -> Vec<Diagnostic> {
    table
        .iter()
        .filter(|(key, _)| *key != "pipeline" && *key != "stages")
        .map(|(key, entry)| {
            Diagnostic::at(
                sources,
                &entry.key_origin,
                key,
                "unknown key (a pipeline has [pipeline], [vars], [fragments.<name>], [defaults.<kind>] and [stages.<id>] tables)",
            )
        })
        .collect()
}

/// `[defaults.<kind>]` names a kind this build knows (a misspelt one would apply to none).
fn check_default_kinds(
    doc: &SVal,
    sources: &Sources,
    (registry, ranges): (&Registry, &RangeCheck),
) -> Result<(), Diagnostics> {
    let defaults = doc
        .as_table()
        .and_then(|t| t.get("defaults"))
        .and_then(|d| d.value.as_table());
    let mut type_errors = Vec::new();
    for (kind, e) in defaults.into_iter().flatten() {
        if registry.find(kind).is_some() {
            let prefix = [Seg::Key("defaults".into()), Seg::Key(kind.clone())];
            type_errors.extend(ranges.check_default_types(kind, &e.value, &prefix, sources));
        }
    }
    let mut errors: Vec<Diagnostic> = defaults
        .into_iter()
        .flatten()
        .filter(|(kind, _)| registry.find(kind).is_none())
        .map(|(kind, e)| {
            Diagnostic::at(
                sources,
                &e.key_origin,
                &format!("defaults.{kind}"),
                format!(
                    "unknown stage kind `{kind}` (known: {})",
                    registry.names().join(", ")
                ),
            )
        })
        .collect();
    errors.append(&mut type_errors);
    if errors.is_empty() {
        Ok(())
    } else {
        Err(Diagnostics(errors))
    }
}

/// One stage table into a stage: its kind, the keys every stage has (`needs`, `seed`,
/// `resources`), the kind's own parameters and their resolved inputs. Errors of the
/// common keys and the kind's parameters are reported together.
fn build_stage(
    id: &str,
    entry: &crate::core::value::Entry,
    root: &Path,
    sources: &Sources,
    (registry, ranges): (&Registry, &RangeCheck),
    base_resources: &Resources,
) -> Result<StageDef, Vec<Diagnostic>> {
    let key = format!("stages.{}", path_string(&[Seg::Key(id.into())]));
    let (table, registered) = stage_kind(id, entry, &key, sources, registry)?;
    let kind = registered.kind.as_ref();

    let mut errors = Vec::new();
    let needs = read_needs(table, &key, sources, &mut errors);
    let seed = read_seed(table, &key, sources, &mut errors);
    let resources = read_resources(table, id, sources, base_resources, &mut errors);

    let rest = kind_params(&entry.value);
    let params = Params {
        value: &rest,
        sources,
        prefix: vec![Seg::Key("stages".into()), Seg::Key(id.into())],
        root,
    };
    let mut out_of_range = ranges.check(kind.name(), &rest, &params.prefix, sources);
    let stage = match kind.prepare(&params) {
        Ok(s) if out_of_range.is_empty() => s,
        Ok(_) => {
            errors.append(&mut out_of_range);
            return Err(errors);
        }
        Err(mut d) => {
            // The kind's own message for a key wins over the range's.
            out_of_range.retain(|r| !d.iter().any(|e| e.key == r.key));
            errors.append(&mut d);
            errors.append(&mut out_of_range);
            return Err(errors);
        }
    };
    let mut inputs = Vec::new();
    for decl in stage.inputs() {
        match resolve_input(&decl, &params, root) {
            Ok(r) => inputs.push(r),
            Err(d) => errors.push(d),
        }
    }
    if !errors.is_empty() {
        return Err(errors);
    }
    Ok(StageDef {
        id: id.to_string(),
        kind: kind.name().to_string(),
        code: registered.code.to_string(),
        seed,
        needs,
        params: keyed_params(&rest, kind),
        inputs,
        stage,
        resources,
    })
}

/// The stage table and its registered kind, once the id, the table and `kind` check out;
/// without a kind nothing else can be checked, so these errors come alone.
fn stage_kind<'e, 'r>(
    id: &str,
    entry: &'e crate::core::value::Entry,
    key: &str,
    sources: &Sources,
    registry: &'r Registry,
) -> Result<
    (
        &'e BTreeMap<String, crate::core::value::Entry>,
        &'r Registered,
    ),
    Vec<Diagnostic>,
> {
    if !valid_id(id) {
        return Err(vec![Diagnostic::at(
            sources,
            &entry.key_origin,
            key,
            format!(
                "stage ids may use letters, digits, `_` and `-` only, at most {MAX_ID_LEN} of them"
            ),
        )]);
    }
    let Node::Table(table) = &entry.value.node else {
        return Err(vec![Diagnostic::at(
            sources,
            &entry.value.origin,
            key,
            format!("expected a table, found {}", entry.value.type_name()),
        )]);
    };
    let known = || registry.names().join(", ");
    let kind_entry = table.get("kind").ok_or_else(|| {
        vec![
            Diagnostic::at(sources, &entry.key_origin, key, "missing key `kind`")
                .note(format!("known stage kinds: {}", known())),
        ]
    })?;
    let kind_name = kind_entry.value.as_str().ok_or_else(|| {
        vec![Diagnostic::at(
            sources,
            &kind_entry.value.origin,
            &format!("{key}.kind"),
            format!("expected a string, found {}", kind_entry.value.type_name()),
        )]
    })?;
    let registered = registry.find(kind_name).ok_or_else(|| {
        vec![Diagnostic::at(
            sources,
            &kind_entry.value.origin,
            &format!("{key}.kind"),
            format!(
                "unknown stage kind `{kind_name}` (known kinds: {})",
                known()
            ),
        )]
    })?;
    Ok((table, registered))
}

/// `needs`: the stages this one waits for besides its `@` inputs, each with where it was
/// written (a missing stage is reported there).
fn read_needs(
    table: &BTreeMap<String, crate::core::value::Entry>,
    key: &str,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> Vec<Dep> {
    let mut needs = Vec::new();
    let Some(n) = table.get("needs") else {
        return needs;
    };
    let Node::Array(items) = &n.value.node else {
        errors.push(Diagnostic::at(
            sources,
            &n.value.origin,
            &format!("{key}.needs"),
            format!(
                "expected an array of stage ids, found {}",
                n.value.type_name()
            ),
        ));
        return needs;
    };
    for (i, item) in items.iter().enumerate() {
        match item.as_str() {
            Some(s) => needs.push(Dep {
                stage: s.to_string(),
                origin: item.origin.clone(),
                key: format!("{key}.needs[{i}]"),
            }),
            None => errors.push(Diagnostic::at(
                sources,
                &item.origin,
                &format!("{key}.needs[{i}]"),
                format!("expected a stage id (string), found {}", item.type_name()),
            )),
        }
    }
    needs
}

/// The stage's own `seed`, when written.
fn read_seed(
    table: &BTreeMap<String, crate::core::value::Entry>,
    key: &str,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> Option<u64> {
    let n = table.get("seed")?;
    match &n.value.node {
        Node::Leaf(toml::Value::Integer(i)) if *i >= 0 => Some(*i as u64),
        _ => {
            errors.push(Diagnostic::at(
                sources,
                &n.value.origin,
                &format!("{key}.seed"),
                "expected a non-negative integer: the stage's own seed",
            ));
            None
        }
    }
}

/// The stage's `resources` over the pipeline's.
fn read_resources(
    table: &BTreeMap<String, crate::core::value::Entry>,
    id: &str,
    sources: &Sources,
    base_resources: &Resources,
    errors: &mut Vec<Diagnostic>,
) -> Resources {
    let Some(r) = table.get("resources") else {
        return base_resources.clone();
    };
    match r.value.decode::<Resources>(
        sources,
        &[
            Seg::Key("stages".into()),
            Seg::Key(id.into()),
            Seg::Key("resources".into()),
        ],
    ) {
        Ok(own) => own.over(base_resources),
        Err(mut d) => {
            errors.append(&mut d);
            base_resources.clone()
        }
    }
}

/// The stage table without the keys every stage has: what its kind decodes.
fn kind_params(stage: &SVal) -> SVal {
    let mut rest = stage.clone();
    if let Some(t) = rest.as_table_mut() {
        t.remove("kind");
        t.remove("needs");
        t.remove("seed");
        t.remove("resources");
    }
    rest
}

/// The kind's parameters without its key-exempt ones (where or how, not what): what the
/// cache key hashes.
fn keyed_params(rest: &SVal, kind: &dyn super::stage::StageKind) -> toml::Value {
    let mut keyed = rest.to_toml();
    if let Some(t) = keyed.as_table_mut() {
        for k in kind.key_exempt() {
            t.remove(*k);
        }
    }
    keyed
}

fn resolve_input(
    decl: &InputDecl,
    params: &Params<'_>,
    root: &Path,
) -> Result<ResolvedInput, Diagnostic> {
    let origin = params.value.origin_of(&decl.key, false).clone();
    let source = if let Some(reference) = decl.spec.strip_prefix('@') {
        let (stage, sub) = match reference.split_once('/') {
            Some((s, p)) if !p.is_empty() => (s, Some(p.to_string())),
            Some((s, _)) => (s, None),
            None => (reference, None),
        };
        if stage.is_empty() {
            return Err(params.error(
                &decl.key,
                "`@` must be followed by a stage id, e.g. `@train/actor.safetensors`",
            ));
        }
        if let Some(sub) = &sub
            && (sub.split('/').any(|c| c == ".." || c == ".") || sub.starts_with('/'))
        {
            return Err(params.error(
                &decl.key,
                format!("`{sub}` must be a plain path inside the stage's output"),
            ));
        }
        InputSource::Upstream {
            stage: stage.to_string(),
            sub,
        }
    } else {
        let (path, what) = named_path(root, &decl.spec, decl.kind);
        if !path.exists() {
            return Err(params.error(
                &decl.key,
                format!("{what} not found: {}", display_path(root, &path)),
            ));
        }
        // A FIFO blocks in open() and a device never ends: hashing either would hang.
        if !(path.is_file() || path.is_dir()) {
            return Err(params.error(
                &decl.key,
                format!(
                    "{} is not a regular file or a directory (a pipe or device cannot be hashed)",
                    display_path(root, &path)
                ),
            ));
        }
        let companions = match decl.kind {
            InputKind::Named(named) => (named.companions)(&path),
            InputKind::Path => Vec::new(),
        };
        InputSource::Project {
            display: display_path(root, &path),
            path,
            companions,
        }
    };
    let mut full = params.prefix.clone();
    full.extend_from_slice(&decl.key);
    Ok(ResolvedInput {
        name: decl.name.clone(),
        key: path_string(&full),
        spec: decl.spec.clone(),
        origin,
        source,
        from: decl.from,
    })
}

/// Resolves a project input: names (`h1`) map into the conventional folders, anything
/// with a `/` or an extension is a path relative to the workspace root.
pub fn named_path(root: &Path, spec: &str, kind: InputKind) -> (PathBuf, &'static str) {
    let is_name = !spec.contains('/') && !spec.contains('.') && !spec.is_empty();
    match kind {
        InputKind::Named(n) if is_name => (
            root.join(n.folder).join(format!("{spec}{}", n.suffix)),
            n.what,
        ),
        _ => (root.join(spec), "file"),
    }
}
