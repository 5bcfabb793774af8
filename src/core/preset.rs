//! Presets embedded in the binary (`include_str!`), decoded over a struct's defaults with
//! the merge and decode the stage tables use (`value`). The env and the learner both
//! embed theirs; this is the one decoder.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::core::diag::{Diagnostics, Sources};
use crate::core::value::{SVal, Seg, parse_document};

/// One embedded preset file.
pub struct Preset {
    /// Its path from the repository root, for messages.
    pub file: &'static str,
    pub text: &'static str,
}

impl Preset {
    /// Decodes the preset's tables `layers` (dotted paths, each deep-merged over the one
    /// before), or their sub-table `key`, as overrides of `base`: keys the preset sets win,
    /// the rest keep `base`'s values; entries at the dotted paths `replace_whole` (a map of
    /// weights, say) replace `base`'s entry rather than merging into it.
    ///
    /// Only for the embedded presets, never for user input: the files are ours, so a
    /// preset that does not decode is a bug (the tests decode every one), and this panics
    /// with the file, line and key rather than returning an error nobody can act on.
    pub fn decode_over<T: Serialize + DeserializeOwned>(
        &self,
        layers: &[&str],
        key: &[&str],
        base: &T,
        replace_whole: &[&str],
    ) -> T {
        let fail = |msg: String| -> ! { panic!("embedded preset {}: {msg}", self.file) };
        let mut sources = Sources::default();
        let id = sources.add(self.file, self.text);
        let root = parse_document(&sources, id, self.text)
            .unwrap_or_else(|d| fail(Diagnostics::from(d).to_string()));
        let mut over: Option<SVal> = None;
        for layer in layers {
            let path: Vec<&str> = layer.split('.').chain(key.iter().copied()).collect();
            let table = table_at(&root, &path)
                .unwrap_or_else(|| fail(format!("no table {}", path.join("."))));
            match &mut over {
                Some(o) => o.merge(table.clone()),
                None => over = Some(table.clone()),
            }
        }
        let over = over.unwrap_or_else(|| fail("no table to decode".into()));
        let mut base_v = toml::Value::try_from(base)
            .unwrap_or_else(|e| fail(format!("cannot apply the preset: {e}")));
        for path in replace_whole {
            let path: Vec<&str> = path.split('.').collect();
            if table_at(&over, &path).is_some() {
                remove_at(&mut base_v, &path);
            }
        }
        let mut merged = SVal::from_toml(&base_v, &over.origin);
        merged.merge(over);
        let prefix: Vec<Seg> = layers[0]
            .split('.')
            .chain(key.iter().copied())
            .map(|k| Seg::Key(k.into()))
            .collect();
        merged
            .decode(&sources, &prefix)
            .unwrap_or_else(|d| fail(Diagnostics(d).to_string()))
    }
}

/// The value at the key path `path` below `v`.
fn table_at<'a>(v: &'a SVal, path: &[&str]) -> Option<&'a SVal> {
    path.iter()
        .try_fold(v, |node, k| node.get(k).map(|e| &e.value))
}

/// Removes the entry at the key path `path` from `v`, if there is one.
fn remove_at(v: &mut toml::Value, path: &[&str]) {
    let Some((last, parents)) = path.split_last() else {
        return;
    };
    let mut node = v;
    for k in parents {
        match node.get_mut(*k) {
            Some(n) => node = n,
            None => return,
        }
    }
    if let Some(t) = node.as_table_mut() {
        t.remove(*last);
    }
}
