//! Acclaim Skeleton File (ASF) parser: units, root, bone data and hierarchy.
//!
//! Lengths stay in file units here; [`Asf::length_to_m`] converts (CMU: `length 0.45`,
//! so 1 unit = 1/0.45 inch = 0.056444 m). Angles are converted to radians on parse.

use std::collections::BTreeMap;

use super::{Cursor, ParseError, content_lines};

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

/// A `begin` ... `end` block of `:bonedata` being read.
struct OpenBone {
    /// The line of its `begin`, named when the block has no `name`.
    begin_line: usize,
    /// Axis and limits stay in file angle units until the whole file is read: `:units
    /// angle` may come after `:bonedata`.
    bone: Bone,
    /// The last line was part of `limits`: a line starting with `(` continues it.
    in_limits: bool,
}

/// A `:hierarchy` line: a parent and its children, by name (bones may be declared later).
struct HierarchyLine {
    line: usize,
    parent: String,
    children: Vec<String>,
}

/// Parses ASF text. `file` is only used in error messages.
pub fn parse(file: &str, text: &str) -> Result<Asf, ParseError> {
    let mut p = AsfParser::new(file);
    for (ln, line) in content_lines(text) {
        p.cur.line = ln;
        p.read_line(line)?;
    }
    p.finish()
}

/// The parse so far: the file is read line by line, each line by its section's reader;
/// what needs the whole file (angle units, the hierarchy's names) is done in `finish`.
struct AsfParser<'a> {
    cur: Cursor<'a>,
    asf: Asf,
    section: Section,
    bone: Option<OpenBone>,
    hierarchy: Vec<HierarchyLine>,
    saw_bonedata: bool,
}

impl<'a> AsfParser<'a> {
    fn new(file: &'a str) -> AsfParser<'a> {
        AsfParser {
            cur: Cursor::new(file),
            asf: Asf {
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
            },
            section: Section::None,
            bone: None,
            hierarchy: Vec::new(),
            saw_bonedata: false,
        }
    }

    /// One content line (never empty): a `:keyword` opens a section, anything else
    /// belongs to the section open.
    fn read_line(&mut self, line: &str) -> Result<(), ParseError> {
        let toks: Vec<&str> = line.split_whitespace().collect();
        if let Some(kw) = toks[0].strip_prefix(':') {
            return self.open_section(kw, &toks);
        }
        match self.section {
            Section::None => Err(self
                .cur
                .err(format!("unexpected `{line}` before the first section"))),
            Section::Documentation | Section::Other => Ok(()),
            Section::Units => self.units_line(&toks),
            Section::Root => self.root_line(&toks),
            Section::BoneData => self.bonedata_line(line, &toks),
            Section::Hierarchy => {
                self.hierarchy_line(&toks);
                Ok(())
            }
        }
    }

    /// `:name` carries its value on the keyword line; the other keywords only switch.
    fn open_section(&mut self, kw: &str, toks: &[&str]) -> Result<(), ParseError> {
        if self.bone.is_some() {
            return Err(self.cur.err("bone block not closed with `end`"));
        }
        self.section = match kw.to_ascii_lowercase().as_str() {
            "version" => Section::Other,
            "name" => {
                self.asf.name = toks[1..].join(" ");
                Section::Other
            }
            "units" => Section::Units,
            "documentation" => Section::Documentation,
            "root" => Section::Root,
            "bonedata" => {
                self.saw_bonedata = true;
                Section::BoneData
            }
            "hierarchy" => Section::Hierarchy,
            _ => Section::Other,
        };
        Ok(())
    }

    /// `:units`: length per inch, mass, angle unit; other units are ignored.
    fn units_line(&mut self, toks: &[&str]) -> Result<(), ParseError> {
        let cur = &self.cur;
        match toks[0].to_ascii_lowercase().as_str() {
            "length" => {
                let v = cur.nums::<1>(&toks[1..], "units length")?[0];
                if v <= 0.0 {
                    return Err(cur.err("units length must be positive"));
                }
                self.asf.length_per_inch = v;
            }
            "mass" => self.asf.mass = cur.nums::<1>(&toks[1..], "units mass")?[0],
            "angle" => match toks.get(1).map(|s| s.to_ascii_lowercase()) {
                Some(a) if a == "deg" => self.asf.degrees = true,
                Some(a) if a == "rad" => self.asf.degrees = false,
                _ => return Err(cur.err("units angle must be `deg` or `rad`")),
            },
            _ => {}
        }
        Ok(())
    }

    /// `:root`: the AMC channel order, axis order, rest position and orientation.
    fn root_line(&mut self, toks: &[&str]) -> Result<(), ParseError> {
        let (cur, root) = (&self.cur, &mut self.asf.root);
        match toks[0].to_ascii_lowercase().as_str() {
            "order" => {
                root.order = toks[1..]
                    .iter()
                    .map(|t| {
                        Dof::parse(t)
                            .ok_or_else(|| cur.err(format!("root order: unknown channel `{t}`")))
                    })
                    .collect::<Result<_, _>>()?;
            }
            "axis" => {
                root.axis_order = toks
                    .get(1)
                    .and_then(|s| parse_axis_order(s))
                    .ok_or_else(|| cur.err("root axis: expected an order such as XYZ"))?;
            }
            "position" => root.position = cur.nums::<3>(&toks[1..], "root position")?,
            "orientation" => root.orientation = cur.nums::<3>(&toks[1..], "root orientation")?,
            other => return Err(cur.err(format!("unknown root field `{other}`"))),
        }
        Ok(())
    }

    /// `:bonedata`: `begin` and `end` delimit a bone; the lines between are its fields.
    fn bonedata_line(&mut self, line: &str, toks: &[&str]) -> Result<(), ParseError> {
        let key = toks[0].to_ascii_lowercase();
        match (key.as_str(), self.bone.take()) {
            ("begin", None) => {
                self.bone = Some(OpenBone::new(self.cur.line));
                Ok(())
            }
            ("begin", Some(_)) => Err(self.cur.err("`begin` inside a bone block")),
            (_, None) => Err(self
                .cur
                .err(format!("`{line}` outside a begin/end bone block"))),
            ("end", Some(open)) => self.close_bone(open),
            (_, Some(open)) => self
                .bone
                .insert(open)
                .read_line(&self.cur, &key, line, toks),
        }
    }

    /// `end`: the bone is checked (named, limits for every dof or none), its direction
    /// made a unit vector, and it joins the skeleton.
    fn close_bone(&mut self, open: OpenBone) -> Result<(), ParseError> {
        let OpenBone {
            begin_line,
            bone: mut b,
            ..
        } = open;
        if b.name.is_empty() {
            return Err(self.cur.err_at(begin_line, "bone without a name"));
        }
        if b.limits.len() != b.dofs.len() && !b.limits.is_empty() {
            return Err(self.cur.err(format!(
                "bone {}: {} dof but {} limits",
                b.name,
                b.dofs.len(),
                b.limits.len()
            )));
        }
        let norm = b.direction.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm > 0.0 {
            b.direction = b.direction.map(|v| v / norm);
        }
        if self.asf.by_name.contains_key(&b.name) {
            return Err(self.cur.err(format!("bone `{}` defined twice", b.name)));
        }
        self.asf
            .by_name
            .insert(b.name.clone(), self.asf.bones.len());
        self.asf.bones.push(b);
        Ok(())
    }

    /// `:hierarchy`: kept by name until every bone is known (`finish` links them).
    fn hierarchy_line(&mut self, toks: &[&str]) {
        let key = toks[0].to_ascii_lowercase();
        if key == "begin" || key == "end" {
            return;
        }
        self.hierarchy.push(HierarchyLine {
            line: self.cur.line,
            parent: toks[0].to_string(),
            children: toks[1..].iter().map(|s| s.to_string()).collect(),
        });
    }

    /// After the last line: blocks closed, angles in radians, the tree linked and whole.
    fn finish(mut self) -> Result<Asf, ParseError> {
        if self.bone.is_some() {
            return Err(self
                .cur
                .err("file ends inside a bone block (missing `end`)"));
        }
        if !self.saw_bonedata {
            return Err(self.cur.err_at_end("no :bonedata section"));
        }
        self.angles_to_radians();
        self.link_hierarchy()?;
        self.check_connected()?;
        Ok(self.asf)
    }

    /// Bone axes, rotation limits and the root orientation were read in the file's angle
    /// unit; translation limits stay in length units.
    fn angles_to_radians(&mut self) {
        let asf = &mut self.asf;
        let to_rad = if asf.degrees {
            std::f64::consts::PI / 180.0
        } else {
            1.0
        };
        for b in &mut asf.bones {
            b.axis = b.axis.map(|v| v * to_rad);
            for ((lo, hi), d) in b.limits.iter_mut().zip(&b.dofs) {
                if d.is_rotation() {
                    (*lo, *hi) = (*lo * to_rad, *hi * to_rad);
                }
            }
        }
        asf.root.orientation = asf.root.orientation.map(|v| v * to_rad);
    }

    /// Parents and children from the `:hierarchy` lines, in file order; each bone gets
    /// one parent (the root or a bone), never itself.
    fn link_hierarchy(&mut self) -> Result<(), ParseError> {
        let (cur, asf) = (&self.cur, &mut self.asf);
        for h in std::mem::take(&mut self.hierarchy) {
            let err = |msg: String| cur.err_at(h.line, msg);
            let p = if h.parent.eq_ignore_ascii_case("root") {
                None
            } else {
                Some(
                    *asf.by_name
                        .get(&h.parent)
                        .ok_or_else(|| err(format!("hierarchy: unknown bone `{}`", h.parent)))?,
                )
            };
            for c in &h.children {
                let ci = *asf
                    .by_name
                    .get(c)
                    .ok_or_else(|| err(format!("hierarchy: unknown bone `{c}`")))?;
                if asf.bones[ci].parent.is_some() || asf.root.children.contains(&ci) {
                    return Err(err(format!("hierarchy: bone `{c}` has two parents")));
                }
                if Some(ci) == p {
                    return Err(err(format!("hierarchy: bone `{c}` is its own parent")));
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
        Ok(())
    }

    /// Every bone must hang off the root, without cycles.
    fn check_connected(&self) -> Result<(), ParseError> {
        let asf = &self.asf;
        let mut reached = vec![false; asf.bones.len()];
        let mut stack = asf.root.children.clone();
        while let Some(i) = stack.pop() {
            if !reached[i] {
                reached[i] = true;
                stack.extend(asf.bones[i].children.iter().copied());
            }
        }
        match reached.iter().position(|r| !r) {
            Some(i) => Err(self.cur.err_at_end(format!(
                "bone `{}` is not connected to the root in :hierarchy",
                asf.bones[i].name
            ))),
            None => Ok(()),
        }
    }
}

impl OpenBone {
    fn new(begin_line: usize) -> OpenBone {
        OpenBone {
            begin_line,
            bone: Bone {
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
            in_limits: false,
        }
    }

    /// A line inside the block other than `begin`/`end`: `limits` (which may go on over
    /// the following `(`-lines) or one field.
    fn read_line(
        &mut self,
        cur: &Cursor<'_>,
        key: &str,
        line: &str,
        toks: &[&str],
    ) -> Result<(), ParseError> {
        if key == "limits" || (self.in_limits && toks[0].starts_with('(')) {
            self.in_limits = true;
            let rest = if key == "limits" { &line[6..] } else { line };
            return self.read_limits(cur, rest);
        }
        self.in_limits = false;
        self.read_field(cur, key, toks)
    }

    /// `(min max)` pairs, one per dof; `inf`/`-inf` stand for no limit.
    fn read_limits(&mut self, cur: &Cursor<'_>, rest: &str) -> Result<(), ParseError> {
        let cleaned = rest.replace(['(', ')'], " ");
        let vals: Vec<&str> = cleaned.split_whitespace().collect();
        if !vals.len().is_multiple_of(2) || vals.is_empty() {
            return Err(cur.err("limits: expected (min max) pairs"));
        }
        let parse_lim = |t: &str| -> Result<f64, ParseError> {
            match t.to_ascii_lowercase().as_str() {
                "-inf" => Ok(f64::NEG_INFINITY),
                "inf" | "+inf" => Ok(f64::INFINITY),
                _ => cur.num(t, "limits"),
            }
        };
        for pair in vals.chunks(2) {
            self.bone
                .limits
                .push((parse_lim(pair[0])?, parse_lim(pair[1])?));
        }
        Ok(())
    }

    /// One bone field; `bodymass` and `cofmass` are accepted and ignored.
    fn read_field(&mut self, cur: &Cursor<'_>, key: &str, toks: &[&str]) -> Result<(), ParseError> {
        let b = &mut self.bone;
        match key {
            "id" => b.id = Some(cur.num(toks.get(1).unwrap_or(&""), "id")? as i64),
            "name" => {
                b.name = toks
                    .get(1)
                    .ok_or_else(|| cur.err("name: missing"))?
                    .to_string();
            }
            "direction" => b.direction = cur.nums::<3>(&toks[1..], "direction")?,
            "length" => {
                b.length = cur.nums::<1>(&toks[1..], "length")?[0];
                if b.length < 0.0 {
                    return Err(cur.err("length must not be negative"));
                }
            }
            "axis" => {
                b.axis = cur.nums::<3>(&toks[1..], "axis")?;
                b.axis_order = match toks.get(4) {
                    Some(o) => parse_axis_order(o).ok_or_else(|| {
                        cur.err(format!("axis: `{o}` is not an order such as XYZ"))
                    })?,
                    None => [0, 1, 2],
                };
            }
            "dof" => {
                b.dofs = toks[1..]
                    .iter()
                    .map(|t| {
                        Dof::parse(t).ok_or_else(|| cur.err(format!("dof: unknown channel `{t}`")))
                    })
                    .collect::<Result<_, _>>()?;
            }
            "bodymass" | "cofmass" => {}
            other => return Err(cur.err(format!("unknown bone field `{other}`"))),
        }
        Ok(())
    }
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
