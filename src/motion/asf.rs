//! Acclaim Skeleton File (ASF) parser: units, root, bone data and hierarchy.
//!
//! Lengths stay in file units here; [`Asf::length_to_m`] converts (CMU: `length 0.45`,
//! so 1 unit = 1/0.45 inch = 0.056444 m). Angles are converted to radians on parse.

use std::collections::BTreeMap;

use super::{ParseError, content_lines};

/// A rotation or translation degree of freedom, as named in ASF/AMC.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dof {
    Rx,
    Ry,
    Rz,
    Tx,
    Ty,
    Tz,
    /// Bone length change; parsed so files that declare it load, ignored by kinematics.
    L,
}

impl Dof {
    fn parse(s: &str) -> Option<Dof> {
        Some(match s.to_ascii_lowercase().as_str() {
            "rx" => Dof::Rx,
            "ry" => Dof::Ry,
            "rz" => Dof::Rz,
            "tx" => Dof::Tx,
            "ty" => Dof::Ty,
            "tz" => Dof::Tz,
            "l" => Dof::L,
            _ => return None,
        })
    }

    pub fn is_rotation(self) -> bool {
        matches!(self, Dof::Rx | Dof::Ry | Dof::Rz)
    }
}

/// Rotation axis order such as `XYZ`: rotations are applied in this order (X first).
pub type AxisOrder = [usize; 3];

#[derive(Clone, Debug)]
pub struct Bone {
    pub id: Option<i64>,
    pub name: String,
    /// Unit direction in the world frame of the rest pose.
    pub direction: [f64; 3],
    /// Length in file units.
    pub length: f64,
    /// Orientation of the bone's local frame (radians) and the order it is applied in.
    pub axis: [f64; 3],
    pub axis_order: AxisOrder,
    pub dofs: Vec<Dof>,
    /// Per dof (min, max), in radians for rotations and file units for translations.
    pub limits: Vec<(f64, f64)>,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
}

#[derive(Clone, Debug)]
pub struct Root {
    /// The AMC value order of the root, e.g. TX TY TZ RX RY RZ.
    pub order: Vec<Dof>,
    pub axis_order: AxisOrder,
    pub position: [f64; 3],
    pub orientation: [f64; 3],
    pub children: Vec<usize>,
}

#[derive(Clone, Debug)]
pub struct Asf {
    pub name: String,
    /// `:units length`: file length units per inch.
    pub length_per_inch: f64,
    pub mass: f64,
    pub degrees: bool,
    pub root: Root,
    pub bones: Vec<Bone>,
    pub by_name: BTreeMap<String, usize>,
}

impl Asf {
    /// Metres per file length unit.
    pub fn length_to_m(&self) -> f64 {
        0.0254 / self.length_per_inch
    }

    pub fn bone(&self, name: &str) -> Option<&Bone> {
        self.by_name.get(name).map(|&i| &self.bones[i])
    }
}

fn parse_axis_order(s: &str) -> Option<AxisOrder> {
    let s = s.to_ascii_uppercase();
    if s.len() != 3 {
        return None;
    }
    let mut out = [0usize; 3];
    for (i, c) in s.chars().enumerate() {
        out[i] = match c {
            'X' => 0,
            'Y' => 1,
            'Z' => 2,
            _ => return None,
        };
    }
    let mut sorted = out;
    sorted.sort_unstable();
    (sorted == [0, 1, 2]).then_some(out)
}

struct Cursor<'a> {
    file: &'a str,
}

impl Cursor<'_> {
    fn err(&self, line: usize, message: impl Into<String>) -> ParseError {
        ParseError {
            file: self.file.to_string(),
            line,
            message: message.into(),
        }
    }

    fn num(&self, line: usize, tok: &str, what: &str) -> Result<f64, ParseError> {
        tok.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.err(line, format!("{what}: `{tok}` is not a number")))
    }

    fn nums<const N: usize>(
        &self,
        line: usize,
        toks: &[&str],
        what: &str,
    ) -> Result<[f64; N], ParseError> {
        if toks.len() < N {
            return Err(self.err(
                line,
                format!("{what}: expected {N} numbers, found {}", toks.len()),
            ));
        }
        let mut out = [0.0; N];
        for (i, t) in toks.iter().take(N).enumerate() {
            out[i] = self.num(line, t, what)?;
        }
        Ok(out)
    }
}

#[derive(PartialEq)]
enum Section {
    None,
    Units,
    Documentation,
    Root,
    BoneData,
    Hierarchy,
    Other,
}

/// Parses ASF text. `file` is only used in error messages.
pub fn parse(file: &str, text: &str) -> Result<Asf, ParseError> {
    let cur = Cursor { file };
    let mut asf = Asf {
        name: String::new(),
        length_per_inch: 1.0,
        mass: 1.0,
        degrees: true,
        root: Root {
            order: vec![Dof::Tx, Dof::Ty, Dof::Tz, Dof::Rx, Dof::Ry, Dof::Rz],
            axis_order: [0, 1, 2],
            position: [0.0; 3],
            orientation: [0.0; 3],
            children: Vec::new(),
        },
        bones: Vec::new(),
        by_name: BTreeMap::new(),
    };
    let mut section = Section::None;
    let mut bone: Option<(usize, Bone)> = None;
    let mut in_limits = false;
    let mut hierarchy: Vec<(usize, String, Vec<String>)> = Vec::new();
    let mut raw_axis: Vec<(usize, [f64; 3])> = Vec::new();
    let mut raw_limits: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut last_line = 0;
    let mut saw_bonedata = false;

    for (ln, line) in content_lines(text) {
        last_line = ln;
        let toks: Vec<&str> = line.split_whitespace().collect();
        if let Some(kw) = toks[0].strip_prefix(':') {
            if bone.is_some() {
                return Err(cur.err(ln, "bone block not closed with `end`"));
            }
            section = match kw.to_ascii_lowercase().as_str() {
                "version" => Section::Other,
                "name" => {
                    asf.name = toks[1..].join(" ");
                    Section::Other
                }
                "units" => Section::Units,
                "documentation" => Section::Documentation,
                "root" => Section::Root,
                "bonedata" => {
                    saw_bonedata = true;
                    Section::BoneData
                }
                "hierarchy" => Section::Hierarchy,
                _ => Section::Other,
            };
            continue;
        }
        match section {
            Section::None => {
                return Err(cur.err(ln, format!("unexpected `{line}` before the first section")));
            }
            Section::Documentation | Section::Other => {}
            Section::Units => match toks[0].to_ascii_lowercase().as_str() {
                "length" => {
                    let v = cur.nums::<1>(ln, &toks[1..], "units length")?[0];
                    if v <= 0.0 {
                        return Err(cur.err(ln, "units length must be positive"));
                    }
                    asf.length_per_inch = v;
                }
                "mass" => asf.mass = cur.nums::<1>(ln, &toks[1..], "units mass")?[0],
                "angle" => match toks.get(1).map(|s| s.to_ascii_lowercase()) {
                    Some(a) if a == "deg" => asf.degrees = true,
                    Some(a) if a == "rad" => asf.degrees = false,
                    _ => return Err(cur.err(ln, "units angle must be `deg` or `rad`")),
                },
                _ => {}
            },
            Section::Root => match toks[0].to_ascii_lowercase().as_str() {
                "order" => {
                    asf.root.order = toks[1..]
                        .iter()
                        .map(|t| {
                            Dof::parse(t).ok_or_else(|| {
                                cur.err(ln, format!("root order: unknown channel `{t}`"))
                            })
                        })
                        .collect::<Result<_, _>>()?;
                }
                "axis" => {
                    asf.root.axis_order = toks
                        .get(1)
                        .and_then(|s| parse_axis_order(s))
                        .ok_or_else(|| cur.err(ln, "root axis: expected an order such as XYZ"))?;
                }
                "position" => asf.root.position = cur.nums::<3>(ln, &toks[1..], "root position")?,
                "orientation" => {
                    asf.root.orientation = cur.nums::<3>(ln, &toks[1..], "root orientation")?
                }
                other => return Err(cur.err(ln, format!("unknown root field `{other}`"))),
            },
            Section::BoneData => {
                let key = toks[0].to_ascii_lowercase();
                if key == "begin" {
                    if bone.is_some() {
                        return Err(cur.err(ln, "`begin` inside a bone block"));
                    }
                    bone = Some((
                        ln,
                        Bone {
                            id: None,
                            name: String::new(),
                            direction: [0.0; 3],
                            length: 0.0,
                            axis: [0.0; 3],
                            axis_order: [0, 1, 2],
                            dofs: Vec::new(),
                            limits: Vec::new(),
                            parent: None,
                            children: Vec::new(),
                        },
                    ));
                    raw_axis.push((ln, [0.0; 3]));
                    raw_limits.push(Vec::new());
                    in_limits = false;
                    continue;
                }
                let Some((start, b)) = bone.as_mut() else {
                    return Err(cur.err(ln, format!("`{line}` outside a begin/end bone block")));
                };
                let limits = raw_limits
                    .last_mut()
                    .ok_or_else(|| cur.err(ln, "internal: no limits"))?;
                if key == "end" {
                    if b.name.is_empty() {
                        return Err(cur.err(*start, "bone without a name"));
                    }
                    if limits.len() != b.dofs.len() && !limits.is_empty() {
                        return Err(cur.err(
                            ln,
                            format!(
                                "bone {}: {} dof but {} limits",
                                b.name,
                                b.dofs.len(),
                                limits.len()
                            ),
                        ));
                    }
                    let norm = b.direction.iter().map(|v| v * v).sum::<f64>().sqrt();
                    if norm > 0.0 {
                        b.direction = b.direction.map(|v| v / norm);
                    }
                    let Some((_, b)) = bone.take() else { continue };
                    if asf.by_name.contains_key(&b.name) {
                        return Err(cur.err(ln, format!("bone `{}` defined twice", b.name)));
                    }
                    asf.by_name.insert(b.name.clone(), asf.bones.len());
                    asf.bones.push(b);
                    continue;
                }
                if key == "limits" || (in_limits && toks[0].starts_with('(')) {
                    in_limits = true;
                    let rest = if key == "limits" { &line[6..] } else { line };
                    let cleaned = rest.replace(['(', ')'], " ");
                    let vals: Vec<&str> = cleaned.split_whitespace().collect();
                    if !vals.len().is_multiple_of(2) || vals.is_empty() {
                        return Err(cur.err(ln, "limits: expected (min max) pairs"));
                    }
                    for pair in vals.chunks(2) {
                        let parse_lim = |t: &str| -> Result<f64, ParseError> {
                            match t.to_ascii_lowercase().as_str() {
                                "-inf" => Ok(f64::NEG_INFINITY),
                                "inf" | "+inf" => Ok(f64::INFINITY),
                                _ => cur.num(ln, t, "limits"),
                            }
                        };
                        limits.push((parse_lim(pair[0])?, parse_lim(pair[1])?));
                    }
                    continue;
                }
                in_limits = false;
                match key.as_str() {
                    "id" => b.id = Some(cur.num(ln, toks.get(1).unwrap_or(&""), "id")? as i64),
                    "name" => {
                        b.name = toks
                            .get(1)
                            .ok_or_else(|| cur.err(ln, "name: missing"))?
                            .to_string();
                    }
                    "direction" => b.direction = cur.nums::<3>(ln, &toks[1..], "direction")?,
                    "length" => {
                        b.length = cur.nums::<1>(ln, &toks[1..], "length")?[0];
                        if b.length < 0.0 {
                            return Err(cur.err(ln, "length must not be negative"));
                        }
                    }
                    "axis" => {
                        let a = cur.nums::<3>(ln, &toks[1..], "axis")?;
                        if let Some(last) = raw_axis.last_mut() {
                            *last = (ln, a);
                        }
                        b.axis_order = match toks.get(4) {
                            Some(o) => parse_axis_order(o).ok_or_else(|| {
                                cur.err(ln, format!("axis: `{o}` is not an order such as XYZ"))
                            })?,
                            None => [0, 1, 2],
                        };
                    }
                    "dof" => {
                        b.dofs = toks[1..]
                            .iter()
                            .map(|t| {
                                Dof::parse(t).ok_or_else(|| {
                                    cur.err(ln, format!("dof: unknown channel `{t}`"))
                                })
                            })
                            .collect::<Result<_, _>>()?;
                    }
                    "bodymass" | "cofmass" => {}
                    other => return Err(cur.err(ln, format!("unknown bone field `{other}`"))),
                }
            }
            Section::Hierarchy => {
                let key = toks[0].to_ascii_lowercase();
                if key == "begin" || key == "end" {
                    continue;
                }
                hierarchy.push((
                    ln,
                    toks[0].to_string(),
                    toks[1..].iter().map(|s| s.to_string()).collect(),
                ));
            }
        }
    }
    if bone.is_some() {
        return Err(cur.err(last_line, "file ends inside a bone block (missing `end`)"));
    }
    if !saw_bonedata {
        return Err(cur.err(last_line.max(1), "no :bonedata section"));
    }

    let to_rad = if asf.degrees {
        std::f64::consts::PI / 180.0
    } else {
        1.0
    };
    for (b, ((_, axis), lim)) in asf.bones.iter_mut().zip(raw_axis.iter().zip(raw_limits)) {
        b.axis = axis.map(|v| v * to_rad);
        b.limits = lim
            .into_iter()
            .zip(&b.dofs)
            .map(|((lo, hi), d)| {
                if d.is_rotation() {
                    (lo * to_rad, hi * to_rad)
                } else {
                    (lo, hi)
                }
            })
            .collect();
    }
    asf.root.orientation = asf.root.orientation.map(|v| v * to_rad);

    for (ln, parent, children) in hierarchy {
        let p = if parent.eq_ignore_ascii_case("root") {
            None
        } else {
            Some(
                *asf.by_name
                    .get(&parent)
                    .ok_or_else(|| cur.err(ln, format!("hierarchy: unknown bone `{parent}`")))?,
            )
        };
        for c in children {
            let ci = *asf
                .by_name
                .get(&c)
                .ok_or_else(|| cur.err(ln, format!("hierarchy: unknown bone `{c}`")))?;
            if asf.bones[ci].parent.is_some() || asf.root.children.contains(&ci) {
                return Err(cur.err(ln, format!("hierarchy: bone `{c}` has two parents")));
            }
            if Some(ci) == p {
                return Err(cur.err(ln, format!("hierarchy: bone `{c}` is its own parent")));
            }
            match p {
                None => asf.root.children.push(ci),
                Some(pi) => {
                    asf.bones[ci].parent = Some(pi);
                    asf.bones[pi].children.push(ci);
                }
            }
        }
    }
    // Every bone must hang off the root, without cycles.
    let mut reached = vec![false; asf.bones.len()];
    let mut stack = asf.root.children.clone();
    while let Some(i) = stack.pop() {
        if !reached[i] {
            reached[i] = true;
            stack.extend(asf.bones[i].children.iter().copied());
        }
    }
    if let Some(i) = reached.iter().position(|r| !r) {
        return Err(cur.err(
            last_line.max(1),
            format!(
                "bone `{}` is not connected to the root in :hierarchy",
                asf.bones[i].name
            ),
        ));
    }
    Ok(asf)
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = ":version 1.10\r\n:name t\r\n:units\r\n  length 0.45\r\n  angle deg\r\n:root\r\n order TX TY TZ RX RY RZ\r\n axis XYZ\r\n position 0 0 0\r\n orientation 0 0 0\r\n:bonedata\r\n begin\r\n  id 1\r\n  name a\r\n  direction 0 -2 0\r\n  length 3\r\n  axis 0 0 90 XYZ\r\n  dof rx rz\r\n  limits (-90 90)\r\n         (-10.0 10)\r\n end\r\n:hierarchy\r\n begin\r\n  root a\r\n end\r\n";

    #[test]
    fn parses_crlf_units_and_limits() {
        let asf = parse("m.asf", MINI).unwrap();
        let a = asf.bone("a").unwrap();
        assert_eq!(a.direction, [0.0, -1.0, 0.0]);
        assert_eq!(a.dofs, vec![Dof::Rx, Dof::Rz]);
        assert!((a.limits[1].1 - 10f64.to_radians()).abs() < 1e-12);
        assert!((a.axis[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((asf.length_to_m() - 0.056444).abs() < 1e-6);
        assert_eq!(asf.root.children, vec![0]);
    }

    #[test]
    fn errors_name_the_line() {
        let bad = MINI.replace("length 3", "length three");
        let e = parse("m.asf", &bad).unwrap_err();
        assert_eq!(e.line, 16);
        assert!(e.to_string().starts_with("m.asf:16: length"), "{e}");
        let bad = MINI.replace("root a", "root b");
        assert_eq!(parse("m.asf", &bad).unwrap_err().line, 24);
        let bad = MINI.replace(" end\r\n:hierarchy", ":hierarchy");
        assert!(
            parse("m.asf", &bad)
                .unwrap_err()
                .message
                .contains("not closed")
        );
    }
}
