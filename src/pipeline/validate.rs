//! The ranges declared on the parameter types, enforced where the value was written.
//!
//! A stage kind's parameter types carry their bounds as schemars attributes
//! (`#[schemars(range(min = 1))]`, `extend("exclusiveMinimum" = 0)`, list lengths); the
//! same attributes make `hwcpipe schema`. At load every expanded stage is checked against
//! its kind's schema ([`schema::load_schema`]) by the `jsonschema` crate (every number is
//! already finite: `core::value::parse_document` refuses NaN and infinities), so a bad
//! value fails `--dry-run` at its file, line and key as it would fail the run. In a stage,
//! type mismatches and unknown keys are left to the stage's decoder, whose messages name
//! the expected type and the keys it knows; a `[defaults.<kind>]` table, which no decoder
//! may ever read whole, is checked for types here.

use std::collections::BTreeMap;

use serde_json::Value;

use super::schema;
use super::stage::Registry;
use crate::core::diag::{Diagnostic, Sources};
use crate::core::value::{Node, SVal, Seg, path_string};

/// The per-kind validators, each compiled when a stage of its kind is first checked (a
/// pipeline uses a few of the kinds).
pub struct RangeCheck {
    doc: Value,
    validators: BTreeMap<String, std::cell::OnceCell<Result<jsonschema::Validator, String>>>,
}

impl RangeCheck {
    /// The validators of `registry`'s kinds, from the kinds' own schemas.
    pub fn new(registry: &Registry) -> Result<RangeCheck, Diagnostic> {
        let validators = registry
            .names()
            .into_iter()
            .map(|name| (name.to_string(), std::cell::OnceCell::new()))
            .collect();
        Ok(RangeCheck {
            doc: schema::load_schema(registry),
            validators,
        })
    }

    /// The validator of `kind`, compiled on first use (`None` for an unknown kind).
    fn validator(&self, kind: &str) -> Option<Result<&jsonschema::Validator, Diagnostic>> {
        let cell = self.validators.get(kind)?;
        let compiled = cell.get_or_init(|| {
            let mut s = self.doc.clone();
            if let Some(o) = s.as_object_mut() {
                o.insert(
                    "$ref".into(),
                    Value::String(format!("#/definitions/params_{kind}")),
                );
            }
            jsonschema::draft7::new(&s).map_err(|e| e.to_string())
        });
        Some(compiled.as_ref().map_err(|e| {
            Diagnostic::new(format!(
                "internal: the schema of `{kind}` does not compile: {e}"
            ))
        }))
    }

    /// The problems of stage `prefix` (of kind `kind`, parameters `params`), each at its
    /// key: values outside their declared range.
    pub fn check(
        &self,
        kind: &str,
        params: &SVal,
        prefix: &[Seg],
        sources: &Sources,
    ) -> Vec<Diagnostic> {
        self.errors(kind, params, (prefix, sources), out_of_range, |_| true)
    }

    /// The type errors of a `[defaults.<kind>]` table, each at its key: a default that
    /// every stage overrides is never decoded, so a wrong type there would pass unseen.
    /// Values still holding a `${...}` are left to the expanded stages.
    pub fn check_default_types(
        &self,
        kind: &str,
        defaults: &SVal,
        prefix: &[Seg],
        sources: &Sources,
    ) -> Vec<Diagnostic> {
        self.errors(kind, defaults, (prefix, sources), wrong_type, |v| {
            v.as_str().is_none_or(|s| !s.contains("${"))
        })
    }

    /// The schema errors of `params` that `pick` turns into (JSON pointer, message), for
    /// the values `keep` accepts, each located at its key.
    fn errors(
        &self,
        kind: &str,
        params: &SVal,
        (prefix, sources): (&[Seg], &Sources),
        pick: fn(&jsonschema::ValidationError<'_>, &mut Vec<(String, String)>),
        keep: impl Fn(&Value) -> bool,
    ) -> Vec<Diagnostic> {
        let (Some(validator), Ok(json)) =
            (self.validator(kind), serde_json::to_value(params.to_toml()))
        else {
            return Vec::new();
        };
        let validator = match validator {
            Ok(v) => v,
            Err(internal) => return vec![internal],
        };
        let mut found = Vec::new();
        for e in validator.iter_errors(&json) {
            pick(&e, &mut found);
        }
        found.sort();
        found.dedup();
        found
            .into_iter()
            .filter(|(path, _)| json.pointer(path).is_none_or(&keep))
            .map(|(path, msg)| {
                let segs = segments(params, &path);
                located(params, prefix, &segs, sources, msg)
            })
            .collect()
    }
}

/// The type errors of `e` as (JSON pointer, message), through `anyOf` / `oneOf` where
/// every branch fails on type alone (an optional value of the wrong type).
fn wrong_type(e: &jsonschema::ValidationError<'_>, found: &mut Vec<(String, String)>) {
    use jsonschema::error::ValidationErrorKind as K;
    match e.kind() {
        K::Type { .. } => found.push((
            e.instance_path().as_str().to_string(),
            format!("wrong type: {e}"),
        )),
        K::AnyOf { context } | K::OneOfNotValid { context } => {
            let only_types = context
                .iter()
                .flatten()
                .all(|b| matches!(b.kind(), K::Type { .. }));
            if only_types && !context.is_empty() {
                found.push((
                    e.instance_path().as_str().to_string(),
                    format!("wrong type: {}", e.instance()),
                ));
            }
        }
        _ => {}
    }
}

/// The range and length errors of `e` as (JSON pointer, message); for `anyOf` / `oneOf`
/// those of the branches whose only failures are such errors (the branch the value's
/// shape picked).
fn out_of_range(e: &jsonschema::ValidationError<'_>, found: &mut Vec<(String, String)>) {
    use jsonschema::error::ValidationErrorKind as K;
    let at = e.instance_path().as_str().to_string();
    let msg = match e.kind() {
        K::Minimum { limit } => format!("must be at least {limit}"),
        K::Maximum { limit } => format!("must be at most {limit}"),
        K::ExclusiveMinimum { limit } => format!("must be greater than {limit}"),
        K::ExclusiveMaximum { limit } => format!("must be less than {limit}"),
        K::MinItems { limit } => format!("needs at least {limit} item(s)"),
        K::MaxItems { limit } => format!("takes at most {limit} item(s)"),
        K::AnyOf { context } | K::OneOfNotValid { context } => {
            for branch in context {
                let mut inner = Vec::new();
                let all_ranges = branch.iter().all(|b| {
                    let before = inner.len();
                    out_of_range(b, &mut inner);
                    inner.len() > before
                });
                if all_ranges && !branch.is_empty() {
                    found.extend(inner);
                }
            }
            return;
        }
        _ => return,
    };
    found.push((at, msg));
}

/// A JSON pointer into `v` as key path segments (tables by key, arrays by index).
fn segments(v: &SVal, pointer: &str) -> Vec<Seg> {
    let mut out = Vec::new();
    let mut node = v;
    for raw in pointer.split('/').filter(|p| !p.is_empty()) {
        let part = raw.replace("~1", "/").replace("~0", "~");
        match &node.node {
            Node::Table(t) => match t.get(&part) {
                Some(e) => {
                    out.push(Seg::Key(part));
                    node = &e.value;
                }
                None => break,
            },
            Node::Array(items) => match part
                .parse::<usize>()
                .ok()
                .and_then(|i| items.get(i).map(|x| (i, x)))
            {
                Some((i, x)) => {
                    out.push(Seg::Index(i));
                    node = x;
                }
                None => break,
            },
            Node::Leaf(_) => break,
        }
    }
    out
}

fn located(
    params: &SVal,
    prefix: &[Seg],
    path: &[Seg],
    sources: &Sources,
    msg: String,
) -> Diagnostic {
    let mut full = prefix.to_vec();
    full.extend_from_slice(path);
    Diagnostic::at(
        sources,
        params.origin_of(path, false),
        &path_string(&full),
        msg,
    )
}
