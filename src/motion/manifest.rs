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
    let mut check = Checker {
        shown,
        text,
        sources: &sources,
        src,
        errors: Vec::new(),
        pinned_at: BTreeMap::new(),
    };
    let raw: RawSet = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        check.at(span, "", e.message().trim().to_string())
    })?;
    check.header(&raw.motion_set);
    let skeletons = check.skeletons(&raw.skeleton);
    let clips = check.clips(raw.clip, &skeletons);
    if clips.is_empty() {
        check.errors.push(Diagnostic::new(format!(
            "{shown}: the motion set lists no [[clip]]"
        )));
    }
    if !check.errors.is_empty() {
        return Err(Diagnostics(check.errors));
    }
    Ok(MotionSet {
        name: raw.motion_set.name,
        frame_rate_hz: raw.motion_set.frame_rate_hz,
        description: raw.motion_set.description,
        skeletons,
        clips,
        pinned_at: check.pinned_at,
    })
}

/// Checks a parsed manifest, collecting every error (all are reported, in file order)
/// and where each file's sha256 is pinned.
struct Checker<'a> {
    shown: &'a str,
    text: &'a str,
    sources: &'a Sources,
    src: usize,
    errors: Vec<Diagnostic>,
    pinned_at: BTreeMap<String, String>,
}

impl Checker<'_> {
    /// A diagnostic at a span of the manifest, for `key`.
    fn at(&self, span: std::ops::Range<usize>, key: &str, msg: String) -> Diagnostic {
        Diagnostic::at(
            self.sources,
            &Origin {
                source: self.src,
                span,
            },
            key,
            msg,
        )
    }

    fn error_at(&mut self, span: std::ops::Range<usize>, key: &str, msg: String) {
        let d = self.at(span, key, msg);
        self.errors.push(d);
    }

    /// `manifest:line` of a span, for messages about a pinned file.
    fn line_of(&self, span: std::ops::Range<usize>) -> String {
        let text = self.text;
        let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
        format!("{}:{line}", self.shown)
    }

    fn header(&mut self, h: &RawHeader) {
        if !(h.frame_rate_hz > 0.0 && h.frame_rate_hz.is_finite()) {
            self.errors.push(Diagnostic::new(format!(
                "{}: motion_set.frame_rate_hz must be positive",
                self.shown
            )));
        }
    }

    /// `[[skeleton]]`: each subject once, with a well-formed sha256. Returns the sha256
    /// by subject.
    fn skeletons(&mut self, raw: &[RawSkeleton]) -> BTreeMap<String, String> {
        let mut skeletons = BTreeMap::new();
        for (i, s) in raw.iter().enumerate() {
            let pinned = self.line_of(s.sha256.span());
            self.pinned_at.insert(asf_path(s.subject.get_ref()), pinned);
            let key = format!("skeleton[{i}].subject");
            if !is_number_id(s.subject.get_ref()) {
                self.error_at(
                    s.subject.span(),
                    &key,
                    "expected a CMU subject number such as \"35\"".into(),
                );
            }
            if !is_sha256(s.sha256.get_ref()) {
                self.error_at(
                    s.sha256.span(),
                    &format!("skeleton[{i}].sha256"),
                    "expected 64 lowercase hex digits".into(),
                );
            }
            if skeletons
                .insert(s.subject.get_ref().clone(), s.sha256.get_ref().clone())
                .is_some()
            {
                self.error_at(
                    s.subject.span(),
                    &key,
                    format!("subject {} listed twice", s.subject.get_ref()),
                );
            }
        }
        skeletons
    }

    /// `[[clip]]`: each clip once, of a subject whose skeleton is pinned, with a
    /// well-formed sha256 and a non-empty frame range.
    fn clips(&mut self, raw: Vec<RawClip>, skeletons: &BTreeMap<String, String>) -> Vec<ClipSpec> {
        let mut seen = BTreeSet::new();
        let mut clips = Vec::new();
        for (i, c) in raw.into_iter().enumerate() {
            self.check_clip(i, &c, skeletons);
            let name = format!("{}_{}", c.subject.get_ref(), c.trial.get_ref());
            if !seen.insert(name.clone()) {
                self.error_at(
                    c.trial.span(),
                    &format!("clip[{i}].trial"),
                    format!("clip {name} listed twice"),
                );
            }
            let pinned = self.line_of(c.sha256.span());
            let clip = ClipSpec {
                subject: c.subject.into_inner(),
                trial: c.trial.into_inner(),
                label: c.label,
                sha256: c.sha256.into_inner(),
                frames: c.frames.map(Spanned::into_inner),
                description: c.description,
            };
            self.pinned_at.insert(clip.amc_path(), pinned);
            clips.push(clip);
        }
        clips
    }

    /// One clip's own fields: subject, trial, sha256, frame range.
    fn check_clip(&mut self, i: usize, c: &RawClip, skeletons: &BTreeMap<String, String>) {
        let key = |f: &str| format!("clip[{i}].{f}");
        if !is_number_id(c.subject.get_ref()) {
            self.error_at(
                c.subject.span(),
                &key("subject"),
                "expected a CMU subject number such as \"35\"".into(),
            );
        } else if !skeletons.contains_key(c.subject.get_ref()) {
            self.error_at(
                c.subject.span(),
                &key("subject"),
                format!(
                    "no [[skeleton]] entry pins subject {}'s ASF",
                    c.subject.get_ref()
                ),
            );
        }
        if !is_number_id(c.trial.get_ref()) {
            self.error_at(
                c.trial.span(),
                &key("trial"),
                "expected a CMU trial number such as \"01\"".into(),
            );
        }
        if !is_sha256(c.sha256.get_ref()) {
            self.error_at(
                c.sha256.span(),
                &key("sha256"),
                "expected 64 lowercase hex digits".into(),
            );
        }
        if let Some(f) = &c.frames {
            let [a, b] = *f.get_ref();
            if a >= b {
                self.error_at(
                    f.span(),
                    &key("frames"),
                    format!("empty frame range [{a}, {b})"),
                );
            }
        }
    }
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
