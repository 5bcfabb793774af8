//! A TOML value tree that remembers where each value was written.
//!
//! Pipelines are assembled from several texts (the file, the files it `extends`, `--set`
//! arguments); keeping an origin on every node lets any later check point at the exact
//! line that supplied the value, even after merging.

use std::collections::BTreeMap;

use serde::de::{DeserializeOwned, IntoDeserializer};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::diag::{Diagnostic, Origin, Sources};

#[derive(Clone, Debug)]
pub enum Node {
    Leaf(toml::Value),
    Array(Vec<SVal>),
    Table(BTreeMap<String, Entry>),
}

#[derive(Clone, Debug)]
pub struct SVal {
    pub node: Node,
    pub origin: Origin,
}

/// A table entry: the value and where its key was written (unknown keys point here).
#[derive(Clone, Debug)]
pub struct Entry {
    pub key_origin: Origin,
    pub value: SVal,
}

/// One step of a key path.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Seg {
    Key(String),
    Index(usize),
}

pub fn path_string(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                let bare = !k.is_empty()
                    && k.chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
                if bare {
                    s.push_str(k);
                } else {
                    s.push_str(&format!("{k:?}"));
                }
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// Parses a TOML document into a spanned tree; a syntax error becomes a located diagnostic.
pub fn parse_document(sources: &Sources, source: usize, text: &str) -> Result<SVal, Diagnostic> {
    let table = DeTable::parse(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        Diagnostic::at(
            sources,
            &Origin { source, span },
            "",
            format!("invalid TOML: {}", e.message().trim()),
        )
    })?;
    let span = table.span();
    let doc = convert_table(table.into_inner(), source, span, sources)?;
    // No setting of this project is a NaN or an infinity; TOML can write both.
    if let Some((path, x, origin)) = first_non_finite(&doc, &mut Vec::new()) {
        return Err(Diagnostic::at(
            sources,
            &origin,
            &path_string(&path),
            format!("{x} is not a finite number"),
        ));
    }
    Ok(doc)
}

/// The first NaN or infinite float under `v` (in key order): its path, value and origin.
fn first_non_finite(v: &SVal, path: &mut Vec<Seg>) -> Option<(Vec<Seg>, f64, Origin)> {
    match &v.node {
        Node::Leaf(toml::Value::Float(x)) if !x.is_finite() => {
            Some((path.clone(), *x, v.origin.clone()))
        }
        Node::Leaf(_) => None,
        Node::Array(items) => items.iter().enumerate().find_map(|(i, item)| {
            path.push(Seg::Index(i));
            let found = first_non_finite(item, path);
            path.pop();
            found
        }),
        Node::Table(t) => t.iter().find_map(|(k, e)| {
            path.push(Seg::Key(k.clone()));
            let found = first_non_finite(&e.value, path);
            path.pop();
            found
        }),
    }
}

fn convert_table(
    table: DeTable<'_>,
    source: usize,
    span: std::ops::Range<usize>,
    sources: &Sources,
) -> Result<SVal, Diagnostic> {
    let mut map = BTreeMap::new();
    for (key, value) in table {
        let key_origin = Origin {
            source,
            span: key.span(),
        };
        let value = convert(value, source, sources)?;
        map.insert(key.into_inner().into_owned(), Entry { key_origin, value });
    }
    Ok(SVal {
        node: Node::Table(map),
        origin: Origin { source, span },
    })
}

fn convert(
    value: Spanned<DeValue<'_>>,
    source: usize,
    sources: &Sources,
) -> Result<SVal, Diagnostic> {
    let span = value.span();
    let origin = Origin {
        source,
        span: span.clone(),
    };
    match value.into_inner() {
        DeValue::Table(t) => convert_table(t, source, span, sources),
        DeValue::Array(items) => {
            let items = items
                .into_iter()
                .map(|v| convert(v, source, sources))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(SVal {
                node: Node::Array(items),
                origin,
            })
        }
        leaf => {
            let spanned = Spanned::new(span, leaf);
            let v = <toml::Value as serde::Deserialize>::deserialize(spanned.into_deserializer())
                .map_err(|e| {
                Diagnostic::at(sources, &origin, "", format!("invalid value: {e}"))
            })?;
            Ok(SVal {
                node: Node::Leaf(v),
                origin,
            })
        }
    }
}

impl SVal {
    pub fn as_table(&self) -> Option<&BTreeMap<String, Entry>> {
        match &self.node {
            Node::Table(t) => Some(t),
            _ => None,
        }
    }

    pub fn as_table_mut(&mut self) -> Option<&mut BTreeMap<String, Entry>> {
        match &mut self.node {
            Node::Table(t) => Some(t),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match &self.node {
            Node::Leaf(toml::Value::String(s)) => Some(s),
            _ => None,
        }
    }

    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.as_table().and_then(|t| t.get(key))
    }

    pub fn type_name(&self) -> &'static str {
        match &self.node {
            Node::Table(_) => "table",
            Node::Array(_) => "array",
            Node::Leaf(v) => v.type_str(),
        }
    }

    /// Deep merge: tables merge key by key, anything else is replaced by `over` (child wins).
    pub fn merge(&mut self, over: SVal) {
        match (&mut self.node, over.node) {
            (Node::Table(mine), Node::Table(theirs)) => {
                for (k, entry) in theirs {
                    match mine.get_mut(&k) {
                        Some(existing)
                            if existing.value.as_table().is_some()
                                && entry.value.as_table().is_some() =>
                        {
                            existing.value.merge(entry.value);
                        }
                        _ => {
                            mine.insert(k, entry);
                        }
                    }
                }
            }
            (_, node) => {
                self.node = node;
                self.origin = over.origin;
            }
        }
    }

    /// A tree for a value that no text wrote (a preset's defaults), every node at `origin`.
    pub fn from_toml(v: &toml::Value, origin: &Origin) -> SVal {
        let node = match v {
            toml::Value::Table(t) => Node::Table(
                t.iter()
                    .map(|(k, v)| {
                        (
                            k.clone(),
                            Entry {
                                key_origin: origin.clone(),
                                value: SVal::from_toml(v, origin),
                            },
                        )
                    })
                    .collect(),
            ),
            toml::Value::Array(items) => {
                Node::Array(items.iter().map(|i| SVal::from_toml(i, origin)).collect())
            }
            leaf => Node::Leaf(leaf.clone()),
        };
        SVal {
            node,
            origin: origin.clone(),
        }
    }

    /// The plain TOML value, without origins.
    pub fn to_toml(&self) -> toml::Value {
        match &self.node {
            Node::Leaf(v) => v.clone(),
            Node::Array(items) => toml::Value::Array(items.iter().map(SVal::to_toml).collect()),
            Node::Table(t) => toml::Value::Table(
                t.iter()
                    .map(|(k, e)| (k.clone(), e.value.to_toml()))
                    .collect(),
            ),
        }
    }

    /// The origin of the deepest node along `path`: the key itself when `at_key` and the
    /// path ends in a table key, so "unknown key" errors point at the key.
    pub fn origin_of(&self, path: &[Seg], at_key: bool) -> &Origin {
        let mut node = self;
        let mut origin = &self.origin;
        for (i, seg) in path.iter().enumerate() {
            let last = i + 1 == path.len();
            match (seg, &node.node) {
                (Seg::Key(k), Node::Table(t)) => match t.get(k) {
                    Some(e) => {
                        origin = if last && at_key {
                            &e.key_origin
                        } else {
                            &e.value.origin
                        };
                        node = &e.value;
                    }
                    None => return origin,
                },
                (Seg::Index(idx), Node::Array(items)) => match items.get(*idx) {
                    Some(v) => {
                        origin = &v.origin;
                        node = v;
                    }
                    None => return origin,
                },
                _ => return origin,
            }
        }
        origin
    }

    /// Deserializes this value into `T`, reporting wrong types at the value and unknown
    /// keys at the key, both with the full key path (`prefix` + the path inside).
    pub fn decode<T: DeserializeOwned>(
        &self,
        sources: &Sources,
        prefix: &[Seg],
    ) -> Result<T, Vec<Diagnostic>> {
        let value = self.to_toml();
        let mut unknown: Vec<Vec<Seg>> = Vec::new();
        let result = {
            let mut record = |p: serde_ignored::Path<'_>| unknown.push(ignored_path(&p));
            let de = serde_ignored::Deserializer::new(value, &mut record);
            serde_path_to_error::deserialize::<_, T>(de)
        };
        let full = |inner: &[Seg]| {
            let mut p = prefix.to_vec();
            p.extend_from_slice(inner);
            path_string(&p)
        };
        match result {
            Ok(v) if unknown.is_empty() => Ok(v),
            Ok(_) => Err(unknown
                .iter()
                .map(|p| Diagnostic::at(sources, self.origin_of(p, true), &full(p), "unknown key"))
                .collect()),
            Err(e) => {
                let path = error_path(e.path());
                let inner = e.into_inner();
                let msg = inner.message().trim().to_string();
                Err(vec![Diagnostic::at(
                    sources,
                    self.origin_of(&path, false),
                    &full(&path),
                    msg,
                )])
            }
        }
    }
}

fn ignored_path(p: &serde_ignored::Path<'_>) -> Vec<Seg> {
    let mut out = Vec::new();
    fn walk(p: &serde_ignored::Path<'_>, out: &mut Vec<Seg>) {
        use serde_ignored::Path as P;
        match p {
            P::Root => {}
            P::Seq { parent, index } => {
                walk(parent, out);
                out.push(Seg::Index(*index));
            }
            P::Map { parent, key } => {
                walk(parent, out);
                out.push(Seg::Key(key.clone()));
            }
            P::Some { parent } | P::NewtypeStruct { parent } | P::NewtypeVariant { parent } => {
                walk(parent, out)
            }
        }
    }
    walk(p, &mut out);
    out
}

fn error_path(p: &serde_path_to_error::Path) -> Vec<Seg> {
    use serde_path_to_error::Segment;
    p.iter()
        .filter_map(|s| match s {
            Segment::Seq { index } => Some(Seg::Index(*index)),
            Segment::Map { key } => Some(Seg::Key(key.clone())),
            Segment::Enum { variant } => Some(Seg::Key(variant.clone())),
            Segment::Unknown => None,
        })
        .collect()
}

/// A TOML file kept with its spanned tree, so checks after decoding can still point at
/// the line of a key.
pub struct Document {
    pub sources: Sources,
    pub root: SVal,
}

impl Document {
    /// Reads and decodes `path` into `T` (unknown keys and wrong types are located errors).
    pub fn load<T: DeserializeOwned>(path: &std::path::Path) -> anyhow::Result<(T, Document)> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let mut sources = Sources::default();
        let id = sources.add(path.display().to_string(), text.clone());
        let root = parse_document(&sources, id, &text).map_err(super::diag::Diagnostics::from)?;
        let value: T = root
            .decode(&sources, &[])
            .map_err(super::diag::Diagnostics)?;
        Ok((value, Document { sources, root }))
    }

    /// A diagnostic at the value of the dotted key `path` (e.g. `["terrain", "levels"]`).
    pub fn error_at(&self, path: &[&str], message: impl Into<String>) -> Diagnostic {
        let segs: Vec<Seg> = path.iter().map(|s| Seg::Key(s.to_string())).collect();
        Diagnostic::at(
            &self.sources,
            self.root.origin_of(&segs, false),
            &path_string(&segs),
            message,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(sources: &mut Sources, name: &str, text: &str) -> SVal {
        let id = sources.add(name, text);
        parse_document(sources, id, text).unwrap()
    }

    #[test]
    fn merge_is_deep_and_child_wins() {
        let mut s = Sources::default();
        let mut base = doc(&mut s, "base", "[a]\nx = 1\ny = [1, 2]\n[a.t]\nk = 1\n");
        let child = doc(&mut s, "child", "[a]\ny = [3]\n[a.t]\nj = 2\n");
        base.merge(child);
        let v = base.to_toml();
        assert_eq!(v["a"]["x"].as_integer(), Some(1));
        assert_eq!(v["a"]["y"].as_array().map(Vec::len), Some(1));
        assert_eq!(v["a"]["t"]["k"].as_integer(), Some(1));
        assert_eq!(v["a"]["t"]["j"].as_integer(), Some(2));
        let o = base.origin_of(&[Seg::Key("a".into()), Seg::Key("y".into())], false);
        assert_eq!(s.name(o.source), "child");
    }

    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct P {
        n: f64,
        s: Option<String>,
    }

    #[test]
    fn decode_locates_wrong_types_and_unknown_keys() {
        let mut s = Sources::default();
        let v = doc(&mut s, "p.toml", "n = \"x\"\n");
        let err = v.decode::<P>(&s, &[Seg::Key("st".into())]).unwrap_err();
        assert_eq!(err[0].key.as_deref(), Some("st.n"));
        assert_eq!(
            err[0].location.as_ref().map(|l| (l.line, l.column)),
            Some((1, 5))
        );

        let v = doc(&mut s, "q.toml", "n = 1.5\n\nbogus = 2\n");
        let err = v.decode::<P>(&s, &[]).unwrap_err();
        assert_eq!(err[0].key.as_deref(), Some("bogus"));
        assert_eq!(
            err[0].location.as_ref().map(|l| (l.line, l.column)),
            Some((3, 1))
        );
    }
}
