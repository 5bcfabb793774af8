//! Motion-set manifests (`motions/*.toml`): which CMU clips to use, their labels and
//! frame ranges, and the sha256 that pins every ASF and AMC file.
//!
//! ```toml
//! [motion_set]
//! name = "cmu_locomotion"
//! frame_rate_hz = 120
//!
//! [[skeleton]]
//! subject = "35"
//! sha256 = "2a8e…"
//!
//! [[clip]]
//! subject = "35"
//! trial = "01"
//! label = "walk"
//! sha256 = "0743…"
//! frames = [0, 300]        # optional: [first, end) in AMC frames
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::core::diag::{Diagnostic, Diagnostics, Origin, Sources};

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Label {
    Walk,
    Jog,
    Run,
    Stand,
    Turn,
}

impl Label {
    pub fn as_str(self) -> &'static str {
        match self {
            Label::Walk => "walk",
            Label::Jog => "jog",
            Label::Run => "run",
            Label::Stand => "stand",
            Label::Turn => "turn",
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSet {
    motion_set: RawHeader,
    #[serde(default)]
    skeleton: Vec<RawSkeleton>,
    #[serde(default)]
    clip: Vec<RawClip>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHeader {
    name: String,
    #[serde(default = "default_rate")]
    frame_rate_hz: f64,
    #[serde(default)]
    description: Option<String>,
}

fn default_rate() -> f64 {
    120.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSkeleton {
    subject: Spanned<String>,
    sha256: Spanned<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClip {
    subject: Spanned<String>,
    trial: Spanned<String>,
    label: Label,
    sha256: Spanned<String>,
    #[serde(default)]
    frames: Option<Spanned<[usize; 2]>>,
    #[serde(default)]
    description: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct MotionSet {
    pub name: String,
    pub frame_rate_hz: f64,
    pub description: Option<String>,
    /// sha256 of each subject's ASF, by subject.
    pub skeletons: BTreeMap<String, String>,
    pub clips: Vec<ClipSpec>,
    /// Where each file's sha256 is pinned: relative path (`subjects/35/35_01.amc`) ->
    /// `manifest:line`, for messages about that file.
    pub pinned_at: BTreeMap<String, String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ClipSpec {
    pub subject: String,
    pub trial: String,
    pub label: Label,
    pub sha256: String,
    pub frames: Option<[usize; 2]>,
    pub description: Option<String>,
}

impl ClipSpec {
    /// `35_01`, CMU's own clip name.
    pub fn name(&self) -> String {
        format!("{}_{}", self.subject, self.trial)
    }

    pub fn amc_path(&self) -> String {
        format!(
            "subjects/{}/{}_{}.amc",
            self.subject, self.subject, self.trial
        )
    }

    pub fn asf_path(&self) -> String {
        asf_path(&self.subject)
    }
}

pub fn asf_path(subject: &str) -> String {
    format!("subjects/{subject}/{subject}.asf")
}

fn is_sha256(s: &str) -> bool {
    s.len() == 64
        && s.chars()
            .all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c))
}

fn is_number_id(s: &str) -> bool {
    !s.is_empty() && s.len() <= 4 && s.chars().all(|c| c.is_ascii_digit())
}

pub fn load(path: &Path, shown: &str) -> Result<MotionSet, Diagnostics> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Diagnostic::new(format!("cannot read motion set {shown}: {e}")))?;
    parse(shown, &text)
}

pub fn parse(shown: &str, text: &str) -> Result<MotionSet, Diagnostics> {
    let mut sources = Sources::default();
    let src = sources.add(shown, text);
    let at = |span: std::ops::Range<usize>, key: &str, msg: String| {
        Diagnostic::at(&sources, &Origin { source: src, span }, key, msg)
    };
    let raw: RawSet = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        at(span, "", e.message().trim().to_string())
    })?;
    let mut errors = Vec::new();
    if !(raw.motion_set.frame_rate_hz > 0.0 && raw.motion_set.frame_rate_hz.is_finite()) {
        errors.push(Diagnostic::new(format!(
            "{shown}: motion_set.frame_rate_hz must be positive"
        )));
    }
    let line_of = |span: std::ops::Range<usize>| {
        let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
        format!("{shown}:{line}")
    };
    let mut pinned_at = BTreeMap::new();
    let mut skeletons = BTreeMap::new();
    for (i, s) in raw.skeleton.iter().enumerate() {
        pinned_at.insert(asf_path(s.subject.get_ref()), line_of(s.sha256.span()));
        if !is_number_id(s.subject.get_ref()) {
            errors.push(at(
                s.subject.span(),
                &format!("skeleton[{i}].subject"),
                "expected a CMU subject number such as \"35\"".into(),
            ));
        }
        if !is_sha256(s.sha256.get_ref()) {
            errors.push(at(
                s.sha256.span(),
                &format!("skeleton[{i}].sha256"),
                "expected 64 lowercase hex digits".into(),
            ));
        }
        if skeletons
            .insert(s.subject.get_ref().clone(), s.sha256.get_ref().clone())
            .is_some()
        {
            errors.push(at(
                s.subject.span(),
                &format!("skeleton[{i}].subject"),
                format!("subject {} listed twice", s.subject.get_ref()),
            ));
        }
    }
    let mut seen = BTreeSet::new();
    let mut clips = Vec::new();
    for (i, c) in raw.clip.into_iter().enumerate() {
        let key = |f: &str| format!("clip[{i}].{f}");
        if !is_number_id(c.subject.get_ref()) {
            errors.push(at(
                c.subject.span(),
                &key("subject"),
                "expected a CMU subject number such as \"35\"".into(),
            ));
        } else if !skeletons.contains_key(c.subject.get_ref()) {
            errors.push(at(
                c.subject.span(),
                &key("subject"),
                format!(
                    "no [[skeleton]] entry pins subject {}'s ASF",
                    c.subject.get_ref()
                ),
            ));
        }
        if !is_number_id(c.trial.get_ref()) {
            errors.push(at(
                c.trial.span(),
                &key("trial"),
                "expected a CMU trial number such as \"01\"".into(),
            ));
        }
        if !is_sha256(c.sha256.get_ref()) {
            errors.push(at(
                c.sha256.span(),
                &key("sha256"),
                "expected 64 lowercase hex digits".into(),
            ));
        }
        if let Some(f) = &c.frames {
            let [a, b] = *f.get_ref();
            if a >= b {
                errors.push(at(
                    f.span(),
                    &key("frames"),
                    format!("empty frame range [{a}, {b})"),
                ));
            }
        }
        let name = format!("{}_{}", c.subject.get_ref(), c.trial.get_ref());
        if !seen.insert(name.clone()) {
            errors.push(at(
                c.trial.span(),
                &key("trial"),
                format!("clip {name} listed twice"),
            ));
        }
        let pinned = line_of(c.sha256.span());
        let clip = ClipSpec {
            subject: c.subject.into_inner(),
            trial: c.trial.into_inner(),
            label: c.label,
            sha256: c.sha256.into_inner(),
            frames: c.frames.map(Spanned::into_inner),
            description: c.description,
        };
        pinned_at.insert(clip.amc_path(), pinned);
        clips.push(clip);
    }
    if clips.is_empty() {
        errors.push(Diagnostic::new(format!(
            "{shown}: the motion set lists no [[clip]]"
        )));
    }
    if !errors.is_empty() {
        return Err(Diagnostics(errors));
    }
    Ok(MotionSet {
        name: raw.motion_set.name,
        frame_rate_hz: raw.motion_set.frame_rate_hz,
        description: raw.motion_set.description,
        skeletons,
        clips,
        pinned_at,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = "[motion_set]\nname = \"t\"\n\n[[skeleton]]\nsubject = \"35\"\nsha256 = \"2a8e2eda000000000000000000000000000000000000000000000000000416c0\"\n\n[[clip]]\nsubject = \"35\"\ntrial = \"01\"\nlabel = \"walk\"\nsha256 = \"0743f4ea000000000000000000000000000000000000000000000000000033aa\"\n";

    #[test]
    fn parses_and_builds_cmu_paths() {
        let m = parse("m.toml", OK).unwrap();
        assert_eq!(m.clips[0].amc_path(), "subjects/35/35_01.amc");
        assert_eq!(m.clips[0].asf_path(), "subjects/35/35.asf");
        assert_eq!(m.frame_rate_hz, 120.0);
    }

    #[test]
    fn bad_manifests_name_line_and_key() {
        let e = parse(
            "m.toml",
            &OK.replace("label = \"walk\"", "label = \"dance\""),
        )
        .unwrap_err();
        let loc = e.0[0].location.as_ref().unwrap();
        assert_eq!(loc.line, 11, "{e}");
        let e = parse("m.toml", &OK.replace("0743f4ea", "0743F4EA")).unwrap_err();
        assert_eq!(e.0[0].key.as_deref(), Some("clip[0].sha256"));
        assert_eq!(e.0[0].location.as_ref().unwrap().line, 12);
        let e = parse(
            "m.toml",
            &OK.replace("subject = \"35\"\ntrial", "subject = \"36\"\ntrial"),
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("no [[skeleton]] entry pins subject 36"),
            "{e}"
        );
        let e = parse("m.toml", &OK.replace("label", "colour = 1\nlabel")).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
    }
}
