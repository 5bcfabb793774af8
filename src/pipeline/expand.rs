//! Pipelines that compose: `[vars]`, `[fragments.<name>]` with a stage's `use`,
//! `[defaults.<kind>]` and per-stage `matrix`, expanded into plain stages before any stage
//! kind sees its parameters.
//!
//! - `[vars]`: named values. `"${name}"` as a whole string is replaced by the value itself
//!   (any type, tables included); inside a longer string by its text. `${name.key}` reaches
//!   into a table value.
//! - `[defaults.<kind>]`: a table merged under every stage of that kind (the stage wins),
//!   so shared blocks (a PPO configuration, a discriminator) are written once.
//! - `[fragments.<name>]` and `use = ["a", "b"]` in a stage (or in `[defaults.<kind>]`):
//!   named tables of stage keys merged under the stage, over its kind's defaults, in the
//!   order listed (see `fragments.rs`).
//! - `matrix = { robot = ["h1", "g1"], seed = [1, 2, 3] }` in a stage: one stage per
//!   combination (DVC's `matrix`), named `<id>_<value>_<value>` in the order the keys are
//!   written; matrix values are variables inside that stage. A table value names itself
//!   with its `name` key. A `[stages.<expanded id>]` table (from `--set`, say) is merged
//!   over that one instance.
//!
//! Substituted values keep the origin of the `${...}` that asked for them, so an error in
//! an expanded stage points at the template line.

use std::collections::BTreeMap;

use super::fragments::Fragments;
use crate::core::diag::{Diagnostic, Origin, Sources};
use crate::core::value::{Entry, Node, SVal};

/// Expands the document's stages in place and removes `vars`, `fragments` and `defaults`.
pub fn expand(doc: &mut SVal, sources: &Sources) -> Result<(), Vec<Diagnostic>> {
    let mut errors = Vec::new();
    let Some(table) = doc.as_table_mut() else {
        return Ok(());
    };
    let vars = resolve_vars(
        take_table(table, "vars", sources, &mut errors),
        sources,
        &mut errors,
    );
    let mut fragments = Fragments::new(
        take_table(table, "fragments", sources, &mut errors),
        sources,
    );
    let mut defaults = take_table(table, "defaults", sources, &mut errors);
    for (kind, d) in &mut defaults {
        fragments.apply(d, &format!("defaults.{kind}"));
    }
    let Some(stages_entry) = table.get_mut("stages") else {
        errors.append(&mut fragments.errors);
        return finish(errors);
    };
    let Some(stages) = stages_entry.value.as_table_mut() else {
        errors.append(&mut fragments.errors);
        return finish(errors);
    };
    let mut templates = std::mem::take(stages);
    // Fragments first: they may bring `kind` and `matrix`, and their strings are templates.
    for (id, entry) in &mut templates {
        fragments.apply(&mut entry.value, &format!("stages.{id}"));
    }
    errors.append(&mut fragments.errors);
    let (instances, mut overrides) = instances(templates, sources, &mut errors);
    let mut out = instantiate(
        instances,
        &mut overrides,
        &defaults,
        &vars,
        sources,
        &mut errors,
    );
    // Partial tables that match no instance are left for the loader, which reports the
    // missing `kind` at their line.
    out.extend(overrides);
    *stages = out;
    finish(errors)
}

/// The most stages a pipeline may expand to: far past any experiment (a 10 x 10 x 10
/// sweep of 10-stage pipelines), and small enough that planning stays interactive.
pub const MAX_STAGES: usize = 10_000;

/// A stage to make: its id, its template and its matrix values.
type Made = (String, Entry, BTreeMap<String, SVal>);

/// Pass 1: every instance (its id, template and matrix values), and the partial tables
/// that override one instance.
fn instances(
    templates: BTreeMap<String, Entry>,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> (Vec<Made>, BTreeMap<String, Entry>) {
    let mut instances: Vec<Made> = Vec::new();
    let mut ids = std::collections::HashSet::new();
    let mut overrides: BTreeMap<String, Entry> = BTreeMap::new();
    for (id, entry) in templates {
        let matrix = entry
            .value
            .as_table()
            .and_then(|t| t.get("matrix"))
            .cloned();
        let made = match matrix {
            None => vec![(id.clone(), BTreeMap::new())],
            Some(m) => match combinations(&id, &m, sources) {
                Ok(v) => v,
                Err(mut e) => {
                    errors.append(&mut e);
                    continue;
                }
            },
        };
        let is_partial = entry
            .value
            .as_table()
            .is_some_and(|t| !t.contains_key("kind") && !t.contains_key("matrix"));
        if is_partial {
            overrides.insert(id, entry);
            continue;
        }
        if instances.len() + made.len() > MAX_STAGES {
            errors.push(Diagnostic::at(
                sources,
                &entry.key_origin,
                &format!("stages.{id}"),
                format!(
                    "the pipeline would have {} stages or more; at most {MAX_STAGES} are allowed",
                    instances.len() + made.len()
                ),
            ));
            break;
        }
        for (inst_id, values) in made {
            if !ids.insert(inst_id.clone()) {
                errors.push(Diagnostic::at(
                    sources,
                    &entry.key_origin,
                    &format!("stages.{id}"),
                    format!("the matrix makes stage `{inst_id}`, which another stage is named"),
                ));
                continue;
            }
            let mut e = entry.clone();
            if let Some(t) = e.value.as_table_mut() {
                t.remove("matrix");
            }
            instances.push((inst_id, e, values));
        }
    }
    (instances, overrides)
}

/// Pass 2: defaults of the kind under the template, the instance's override over it,
/// then every `${...}` with the vars and the instance's matrix values.
fn instantiate(
    instances: Vec<Made>,
    overrides: &mut BTreeMap<String, Entry>,
    defaults: &BTreeMap<String, SVal>,
    vars: &BTreeMap<String, SVal>,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> BTreeMap<String, Entry> {
    let mut out: BTreeMap<String, Entry> = BTreeMap::new();
    for (inst_id, mut e, values) in instances {
        let kind = e
            .value
            .get("kind")
            .and_then(|k| k.value.as_str())
            .map(str::to_string);
        if let Some(d) = kind.and_then(|k| defaults.get(&k)) {
            let mut merged = d.clone();
            merged.merge(e.value);
            e.value = merged;
        }
        if let Some(o) = overrides.remove(&inst_id) {
            e.value.merge(o.value);
        }
        let mut scope = vars.clone();
        scope.extend(values);
        match substitute(&mut e.value, &scope, sources) {
            Ok(()) => {
                out.insert(inst_id, e);
            }
            Err(d) => errors.push(d),
        }
    }
    out
}

/// Vars may name other vars: each pass substitutes the vars into one another, and a
/// chain of n vars settles within n passes; one still holding `${` after that is part of
/// a cycle (it would reach the stage as literal text).
fn resolve_vars(
    mut vars: BTreeMap<String, SVal>,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> BTreeMap<String, SVal> {
    for _ in 0..vars.len() {
        if !vars.values().any(holds_reference) {
            return vars;
        }
        let scope = vars.clone();
        for v in vars.values_mut() {
            if holds_reference(v)
                && let Err(d) = substitute(v, &scope, sources)
            {
                errors.push(d);
                // Reported once, here; the stages that use it see an empty string.
                *v = SVal::from_toml(&toml::Value::String(String::new()), &v.origin);
            }
        }
    }
    for (name, v) in &vars {
        if holds_reference(v) {
            errors.push(Diagnostic::at(
                sources,
                &v.origin,
                &format!("vars.{name}"),
                "the vars refer to one another in a cycle",
            ));
        }
    }
    vars
}

/// Whether a `${` is left anywhere under `v`.
fn holds_reference(v: &SVal) -> bool {
    match &v.node {
        Node::Table(t) => t.values().any(|e| holds_reference(&e.value)),
        Node::Array(items) => items.iter().any(holds_reference),
        Node::Leaf(toml::Value::String(s)) => s.contains("${"),
        Node::Leaf(_) => false,
    }
}

fn finish(errors: Vec<Diagnostic>) -> Result<(), Vec<Diagnostic>> {
    if errors.is_empty() {
        Ok(())
    } else {
        Err(errors)
    }
}

/// Removes the top-level table `key` and returns its entries' values.
fn take_table(
    table: &mut BTreeMap<String, Entry>,
    key: &str,
    sources: &Sources,
    errors: &mut Vec<Diagnostic>,
) -> BTreeMap<String, SVal> {
    let Some(e) = table.remove(key) else {
        return BTreeMap::new();
    };
    match e.value.node {
        Node::Table(t) => t.into_iter().map(|(k, v)| (k, v.value)).collect(),
        _ => {
            errors.push(Diagnostic::at(
                sources,
                &e.value.origin,
                key,
                format!("expected a table, found {}", e.value.type_name()),
            ));
            BTreeMap::new()
        }
    }
}

/// One expanded stage: its id and the matrix values it was made with.
type Instance = (String, BTreeMap<String, SVal>);

/// Every combination of a stage's matrix, in the order its keys were written, with its
/// expanded id.
fn combinations(
    id: &str,
    matrix: &Entry,
    sources: &Sources,
) -> Result<Vec<Instance>, Vec<Diagnostic>> {
    let key = format!("stages.{id}.matrix");
    let Some(t) = matrix.value.as_table() else {
        return Err(vec![Diagnostic::at(
            sources,
            &matrix.value.origin,
            &key,
            "expected a table of arrays, e.g. matrix = { robot = [\"h1\", \"g1\"] }",
        )]);
    };
    // Written order, so ids read as the author laid the matrix out.
    let mut axes: Vec<(&String, &Entry)> = t.iter().collect();
    axes.sort_by_key(|(_, e)| e.key_origin.span.start);
    let mut out = vec![(id.to_string(), BTreeMap::new())];
    for (name, e) in axes {
        let Node::Array(items) = &e.value.node else {
            return Err(vec![Diagnostic::at(
                sources,
                &e.value.origin,
                &format!("{key}.{name}"),
                format!("expected an array, found {}", e.value.type_name()),
            )]);
        };
        if items.is_empty() {
            return Err(vec![Diagnostic::at(
                sources,
                &e.value.origin,
                &format!("{key}.{name}"),
                "an empty matrix axis makes no stages",
            )]);
        }
        let count = out.len().saturating_mul(items.len());
        if count > MAX_STAGES {
            return Err(vec![Diagnostic::at(
                sources,
                &e.value.origin,
                &format!("{key}.{name}"),
                format!(
                    "the matrix makes {count} stages or more; at most {MAX_STAGES} are allowed"
                ),
            )]);
        }
        let mut next = Vec::new();
        for (stem, values) in &out {
            for (i, item) in items.iter().enumerate() {
                let label = id_label(item).ok_or_else(|| {
                    vec![Diagnostic::at(
                        sources,
                        &item.origin,
                        &format!("{key}.{name}[{i}]"),
                        "a table in a matrix needs a `name` (a string) for the stage ids",
                    )]
                })?;
                let mut v = values.clone();
                v.insert(name.clone(), item.clone());
                next.push((format!("{stem}_{label}"), v));
            }
        }
        out = next;
    }
    Ok(out)
}

/// The text a matrix value contributes to a stage id.
fn id_label(v: &SVal) -> Option<String> {
    let text = match &v.node {
        Node::Leaf(toml::Value::String(s)) => s.clone(),
        Node::Leaf(toml::Value::Integer(i)) => i.to_string(),
        Node::Leaf(toml::Value::Boolean(b)) => b.to_string(),
        Node::Leaf(toml::Value::Float(f)) => f.to_string(),
        Node::Table(t) => t.get("name")?.value.as_str()?.to_string(),
        _ => return None,
    };
    Some(
        text.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect(),
    )
}

/// Replaces every `${...}` in the strings under `v`.
fn substitute(
    v: &mut SVal,
    scope: &BTreeMap<String, SVal>,
    sources: &Sources,
) -> Result<(), Diagnostic> {
    match &mut v.node {
        Node::Table(t) => {
            for e in t.values_mut() {
                substitute(&mut e.value, scope, sources)?;
            }
        }
        Node::Array(items) => {
            for item in items {
                substitute(item, scope, sources)?;
            }
        }
        Node::Leaf(toml::Value::String(s)) if s.contains("${") => {
            let s = s.clone();
            let origin = v.origin.clone();
            // The whole string one reference: the value itself, whatever its type.
            if let Some(name) = s.strip_prefix("${").and_then(|r| r.strip_suffix('}'))
                && !name.contains('}')
            {
                let mut value = lookup(name, scope, sources, &origin)?;
                relocate(&mut value, &origin);
                *v = value;
                return Ok(());
            }
            let mut text = String::new();
            let mut rest = s.as_str();
            while let Some(i) = rest.find("${") {
                text.push_str(&rest[..i]);
                let after = &rest[i + 2..];
                let Some(end) = after.find('}') else {
                    return Err(Diagnostic::at(sources, &origin, "", "unclosed `${`"));
                };
                let value = lookup(&after[..end], scope, sources, &origin)?;
                match &value.node {
                    Node::Leaf(toml::Value::String(x)) => text.push_str(x),
                    Node::Leaf(toml::Value::Integer(x)) => text.push_str(&x.to_string()),
                    Node::Leaf(toml::Value::Float(x)) => text.push_str(&x.to_string()),
                    Node::Leaf(toml::Value::Boolean(x)) => text.push_str(&x.to_string()),
                    _ => {
                        return Err(Diagnostic::at(
                            sources,
                            &origin,
                            "",
                            format!(
                                "`${{{}}}` is a {}; only a whole-string reference can insert one",
                                &after[..end],
                                value.type_name()
                            ),
                        ));
                    }
                }
                rest = &after[end + 1..];
            }
            text.push_str(rest);
            v.node = Node::Leaf(toml::Value::String(text));
        }
        Node::Leaf(_) => {}
    }
    Ok(())
}

fn lookup(
    name: &str,
    scope: &BTreeMap<String, SVal>,
    sources: &Sources,
    origin: &Origin,
) -> Result<SVal, Diagnostic> {
    let mut parts = name.split('.');
    let head = parts.next().unwrap_or("");
    let unknown = || {
        let known: Vec<&str> = scope.keys().map(String::as_str).collect();
        Diagnostic::at(
            sources,
            origin,
            "",
            format!("unknown variable `${{{name}}}`"),
        )
        .note(if known.is_empty() {
            "no [vars] or matrix values are defined here".to_string()
        } else {
            format!("defined here: {}", known.join(", "))
        })
    };
    let mut v = scope.get(head).ok_or_else(unknown)?;
    for p in parts {
        v = &v.get(p).ok_or_else(unknown)?.value;
    }
    Ok(v.clone())
}

/// Points every node of a substituted value at the reference that asked for it.
fn relocate(v: &mut SVal, origin: &Origin) {
    v.origin = origin.clone();
    match &mut v.node {
        Node::Table(t) => {
            for e in t.values_mut() {
                e.key_origin = origin.clone();
                relocate(&mut e.value, origin);
            }
        }
        Node::Array(items) => {
            for item in items {
                relocate(item, origin);
            }
        }
        Node::Leaf(_) => {}
    }
}
