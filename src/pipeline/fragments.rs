//! Named, stackable fragments: `[fragments.<name>]` tables of stage keys, and a stage key
//! `use = ["a", "b"]` that merges them under the stage before anything else sees it.
//!
//! Precedence, lowest first: `[defaults.<kind>]`, then the fragments in the order `use`
//! lists them (a later one wins), then the stage's own keys. Merging is the loader's deep
//! merge: tables merge key by key, anything else (arrays included) is replaced. A fragment
//! may `use` others (they go under it, in the same way); a cycle is an error. `use` itself
//! is removed, so a stage written with fragments has exactly the parameters (and the
//! cache key) of the same stage written out.
//!
//! Fragments are expanded before the matrix and `${...}`: a fragment may set any stage
//! key, `kind` and `matrix` included, and its strings are templates of the stage that
//! uses it.

use std::collections::BTreeMap;

use crate::core::diag::{Diagnostic, Origin, Sources};
use crate::core::value::{Node, SVal};

/// The pipeline's `[fragments]`, each with its own `use` expanded, and the errors found.
pub struct Fragments<'a> {
    /// As written.
    raw: BTreeMap<String, SVal>,
    /// Expanded; `None` for a fragment with an error (reported once, at the fragment).
    done: BTreeMap<String, Option<SVal>>,
    sources: &'a Sources,
    pub errors: Vec<Diagnostic>,
}

impl<'a> Fragments<'a> {
    /// Expands every fragment (in name order, so errors come in a stable order), each once.
    pub fn new(raw: BTreeMap<String, SVal>, sources: &'a Sources) -> Self {
        let names: Vec<String> = raw.keys().cloned().collect();
        let mut f = Fragments {
            raw,
            done: BTreeMap::new(),
            sources,
            errors: Vec::new(),
        };
        for name in names {
            f.resolve(&name, &mut Vec::new());
        }
        f
    }

    /// Replaces `use` in the table `v` (written at `key`, e.g. `stages.train`) by the
    /// fragments it names, merged under the table's own keys. Errors go to `errors`.
    pub fn apply(&mut self, v: &mut SVal, key: &str) {
        if v.get("use").is_none() {
            return;
        }
        if let Some(merged) = self.merge_uses(v.clone(), key, &mut Vec::new()) {
            *v = merged;
        }
    }

    /// The fragment `name` expanded, from `done` when it already is. `chain`: the
    /// fragments being expanded around it.
    fn resolve(&mut self, name: &str, chain: &mut Vec<String>) -> Option<SVal> {
        if let Some(done) = self.done.get(name) {
            return done.clone();
        }
        let raw = self.raw.get(name)?.clone();
        let key = format!("fragments.{name}");
        let expanded = if raw.as_table().is_none() {
            self.errors.push(Diagnostic::at(
                self.sources,
                &raw.origin,
                &key,
                format!("expected a table of stage keys, found {}", raw.type_name()),
            ));
            None
        } else {
            chain.push(name.to_string());
            let v = self.merge_uses(raw, &key, chain);
            chain.pop();
            v
        };
        self.done.insert(name.to_string(), expanded.clone());
        expanded
    }

    /// The table `v` with its `use` replaced by the fragments it names, merged under its
    /// own keys; `None` after an error.
    fn merge_uses(&mut self, mut v: SVal, key: &str, chain: &mut Vec<String>) -> Option<SVal> {
        let Some(uses) = v.as_table_mut().and_then(|t| t.remove("use")) else {
            return Some(v);
        };
        let names = self.names(&uses.value, &format!("{key}.use"))?;
        let mut under: Option<SVal> = None;
        let mut failed = false;
        for (i, (name, origin)) in names.into_iter().enumerate() {
            let item_key = format!("{key}.use[{i}]");
            if !self.known(&name, &origin, &item_key, chain) {
                failed = true;
                continue;
            }
            match (self.resolve(&name, chain), &mut under) {
                (None, _) => failed = true,
                (Some(f), None) => under = Some(f),
                (Some(f), Some(u)) => u.merge(f),
            }
        }
        if failed {
            return None;
        }
        let Some(mut merged) = under else {
            return Some(v);
        };
        // The table keeps its own origin: errors about the whole stage point at it.
        merged.origin = v.origin.clone();
        merged.merge(v);
        Some(merged)
    }

    /// Whether `use` may name `name` here: a fragment of the pipeline, not one being
    /// expanded around this one (a cycle). Reports why not at the name.
    fn known(&mut self, name: &str, origin: &Origin, key: &str, chain: &[String]) -> bool {
        if chain.iter().any(|c| c == name) {
            let cycle: Vec<&str> = chain
                .iter()
                .map(String::as_str)
                .skip_while(|c| *c != name)
                .chain(std::iter::once(name))
                .collect();
            self.errors.push(Diagnostic::at(
                self.sources,
                origin,
                key,
                format!("fragment cycle: {}", cycle.join(" -> ")),
            ));
            return false;
        }
        if self.raw.contains_key(name) {
            return true;
        }
        let known: Vec<&str> = self.raw.keys().map(String::as_str).collect();
        self.errors.push(
            Diagnostic::at(
                self.sources,
                origin,
                key,
                format!("unknown fragment `{name}`"),
            )
            .note(if known.is_empty() {
                "no [fragments.<name>] tables are defined here".to_string()
            } else {
                format!("fragments in this pipeline: {}", known.join(", "))
            }),
        );
        false
    }

    /// The names a `use` value lists, each with where it was written.
    fn names(&mut self, uses: &SVal, key: &str) -> Option<Vec<(String, Origin)>> {
        let Node::Array(items) = &uses.node else {
            self.errors.push(Diagnostic::at(
                self.sources,
                &uses.origin,
                key,
                format!(
                    "expected an array of fragment names, found {}",
                    uses.type_name()
                ),
            ));
            return None;
        };
        let mut names = Vec::new();
        for (i, item) in items.iter().enumerate() {
            match item.as_str() {
                Some(s) => names.push((s.to_string(), item.origin.clone())),
                None => self.errors.push(Diagnostic::at(
                    self.sources,
                    &item.origin,
                    &format!("{key}[{i}]"),
                    format!(
                        "expected a fragment name (string), found {}",
                        item.type_name()
                    ),
                )),
            }
        }
        (names.len() == items.len()).then_some(names)
    }
}
