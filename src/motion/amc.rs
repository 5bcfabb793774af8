//! Acclaim Motion Capture (AMC) parser: frames of per-bone dof values, checked against
//! the skeleton (every bone with dofs, the right number of values, in every frame).

use super::asf::{Asf, Dof};
use super::{Cursor, ParseError, content_lines};

/// The largest magnitude an AMC value may have (degrees or CMU length units).
const MAX_VALUE: f64 = 1.0e6;

/// A motion: `values[frame][bone]` holds that bone's dof values in ASF order (angles in
/// radians, translations in file units). The root is `root[frame]` in root order.
#[derive(Clone, Debug)]
pub struct Amc {
    pub frame_numbers: Vec<i64>,
    pub root: Vec<Vec<f64>>,
    pub values: Vec<Vec<Vec<f64>>>,
}

impl Amc {
    pub fn frames(&self) -> usize {
        self.root.len()
    }
}

/// A frame being read: the line it started on, the root values, each bone's values.
struct PartialFrame {
    start: usize,
    root: Option<Vec<f64>>,
    bones: Vec<Option<Vec<f64>>>,
}

pub fn parse(file: &str, text: &str, asf: &Asf) -> Result<Amc, ParseError> {
    let mut p = AmcParser {
        cur: Cursor::new(file),
        asf,
        degrees: asf.degrees,
        amc: Amc {
            frame_numbers: Vec::new(),
            root: Vec::new(),
            values: Vec::new(),
        },
        current: None,
    };
    for (ln, line) in content_lines(text) {
        p.cur.line = ln;
        p.read_line(line)?;
    }
    p.finish()
}

/// The parse so far: header lines, then frames, each a frame number followed by one line
/// per bone (`root` included); a frame is checked complete when the next one starts.
struct AmcParser<'a> {
    cur: Cursor<'a>,
    asf: &'a Asf,
    /// Angle unit of the values: the skeleton's, unless the header says otherwise.
    degrees: bool,
    amc: Amc,
    current: Option<PartialFrame>,
}

impl AmcParser<'_> {
    fn read_line(&mut self, line: &str) -> Result<(), ParseError> {
        if let Some(kw) = line.strip_prefix(':') {
            return self.header_line(kw, line);
        }
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() == 1 && toks[0].chars().all(|c| c.is_ascii_digit()) {
            return self.start_frame(toks[0]);
        }
        self.values_line(&toks)
    }

    /// `:DEGREES` / `:RADIANS` set the angle unit; other keywords are ignored. Headers
    /// come before the first frame only.
    fn header_line(&mut self, kw: &str, line: &str) -> Result<(), ParseError> {
        match kw.trim().to_ascii_uppercase().as_str() {
            "DEGREES" => self.degrees = true,
            "RADIANS" => self.degrees = false,
            _ => {}
        }
        if !self.amc.root.is_empty() || self.current.is_some() {
            return Err(self
                .cur
                .err(format!("header line `{line}` after the first frame")));
        }
        Ok(())
    }

    /// A frame number: the frame before it is complete, and numbers go up by one.
    fn start_frame(&mut self, tok: &str) -> Result<(), ParseError> {
        self.close_frame()?;
        let n: i64 = tok
            .parse()
            .map_err(|_| self.cur.err(format!("bad frame number `{tok}`")))?;
        // Frames are consecutive: a gap or a repeat would silently shift the clip's
        // timing (every later frame would play at the wrong time).
        if let Some(&prev) = self.amc.frame_numbers.last()
            && n != prev + 1
        {
            return Err(self.cur.err(format!(
                "frame number {n} after {prev}: frames must be consecutive"
            )));
        }
        self.amc.frame_numbers.push(n);
        self.current = Some(PartialFrame {
            start: self.cur.line,
            root: None,
            bones: vec![None; self.asf.bones.len()],
        });
        Ok(())
    }

    /// `root v...` or `bone v...`: one value per channel of the skeleton, once per frame;
    /// rotations are stored in radians.
    fn values_line(&mut self, toks: &[&str]) -> Result<(), ParseError> {
        let (cur, asf, degrees) = (&self.cur, self.asf, self.degrees);
        let Some(frame) = self.current.as_mut() else {
            return Err(cur.err(format!("`{}` before the first frame number", toks[0])));
        };
        let name = toks[0];
        let nums = toks[1..]
            .iter()
            .map(|t| {
                let v = t
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| cur.err(format!("bone `{name}`: `{t}` is not a number")))?;
                // Degrees and CMU length units both stay far below this; past it the
                // retargeting's squares overflow to infinity.
                if v.abs() > MAX_VALUE {
                    return Err(cur.err(format!(
                        "bone `{name}`: {t} is out of range (|value| <= {MAX_VALUE:e})"
                    )));
                }
                Ok(v)
            })
            .collect::<Result<Vec<f64>, _>>()?;
        if name.eq_ignore_ascii_case("root") {
            let order = &asf.root.order;
            if nums.len() != order.len() {
                return Err(cur.err(format!(
                    "root: expected {} values, found {}",
                    order.len(),
                    nums.len()
                )));
            }
            if frame.root.is_some() {
                return Err(cur.err("root given twice in one frame"));
            }
            frame.root = Some(in_radians(order, nums, degrees));
            return Ok(());
        }
        let Some(&bi) = asf.by_name.get(name) else {
            return Err(cur.err(format!("unknown bone `{name}` (not in the skeleton)")));
        };
        let dofs = &asf.bones[bi].dofs;
        if nums.len() != dofs.len() {
            return Err(cur.err(format!(
                "bone `{name}`: expected {} values ({} dof), found {}",
                dofs.len(),
                dofs.len(),
                nums.len()
            )));
        }
        if frame.bones[bi].is_some() {
            return Err(cur.err(format!("bone `{name}` given twice in one frame")));
        }
        frame.bones[bi] = Some(in_radians(dofs, nums, degrees));
        Ok(())
    }

    /// The frame being read, if any, must have the root and every bone with dofs; an
    /// error names the current line and the line the frame started on.
    fn close_frame(&mut self) -> Result<(), ParseError> {
        let Some(PartialFrame { start, root, bones }) = self.current.take() else {
            return Ok(());
        };
        let (cur, asf) = (&self.cur, self.asf);
        let root = root.ok_or_else(|| {
            cur.err(format!(
                "frame starting at line {start} has no root values (truncated frame?)"
            ))
        })?;
        let mut vals = Vec::with_capacity(bones.len());
        for (i, b) in bones.into_iter().enumerate() {
            match b {
                Some(v) => vals.push(v),
                None if asf.bones[i].dofs.is_empty() => vals.push(Vec::new()),
                None => {
                    return Err(cur.err(format!(
                        "frame starting at line {start} has no values for bone `{}` (truncated frame?)",
                        asf.bones[i].name
                    )));
                }
            }
        }
        self.amc.root.push(root);
        self.amc.values.push(vals);
        Ok(())
    }

    /// After the last line: the last frame is complete, and there is at least one.
    fn finish(mut self) -> Result<Amc, ParseError> {
        self.close_frame()?;
        if self.amc.root.is_empty() {
            return Err(self.cur.err_at_end("no frames"));
        }
        Ok(self.amc)
    }
}

/// Values in the order of their channels, rotations converted to radians when the file
/// gives degrees.
fn in_radians(channels: &[Dof], nums: Vec<f64>, degrees: bool) -> Vec<f64> {
    channels
        .iter()
        .zip(nums)
        .map(|(&d, v)| {
            if d.is_rotation() && degrees {
                v.to_radians()
            } else {
                v
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASF: &str = ":units\n length 0.45\n angle deg\n:root\n order TX TY TZ RX RY RZ\n axis XYZ\n position 0 0 0\n orientation 0 0 0\n:bonedata\n begin\n  name a\n  direction 0 -1 0\n  length 3\n  axis 0 0 0 XYZ\n  dof rx rz\n end\n:hierarchy\n begin\n  root a\n end\n";

    fn asf() -> Asf {
        crate::motion::asf::parse("t.asf", ASF).unwrap()
    }

    #[test]
    fn parses_frames_in_radians() {
        let amc = parse("t.amc", ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2 3 0 0 90\na 180 0\n2\nroot 1 2 3 0 0 0\na 0 0\n", &asf()).unwrap();
        assert_eq!(amc.frames(), 2);
        assert!((amc.root[0][5] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(amc.root[0][0], 1.0);
        assert!((amc.values[0][0][0] - std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn malformed_input_names_the_line() {
        let a = asf();
        let cases = [
            ("1\nroot 1 2 3 0 0 x\na 0 0\n", 2, "not a number"),
            ("1\nroot 1 2 3 0 0 0\nb 0 0\n", 3, "unknown bone"),
            ("1\nroot 1 2 3 0 0 0\na 0\n", 3, "expected 2 values"),
            (
                "1\nroot 1 2 3 0 0 0\na 0 0\n2\nroot 1 2 3 0 0 0\n",
                5,
                "truncated",
            ),
            (
                "1\nroot 1 2 3 0 0 0\na 0 0\n3\nroot 1 2 3 0 0 0\na 0 0\n",
                4,
                "frame number 3 after 1: frames must be consecutive",
            ),
            (
                "1\nroot 1 2 3 0 0 0\na 0 0\n1\nroot 1 2 3 0 0 0\na 0 0\n",
                4,
                "frame number 1 after 1",
            ),
            ("1\nroot 1e308 2 3 0 0 0\na 0 0\n", 2, "out of range"),
            ("1\nroot 1 2 3 0 0 0\na 0 -1e7\n", 3, "out of range"),
        ];
        for (text, line, msg) in cases {
            let e = parse("t.amc", text, &a).unwrap_err();
            assert_eq!(e.line, line, "{e}");
            assert!(e.message.contains(msg), "{e}");
        }
    }
}
