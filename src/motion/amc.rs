//! Acclaim Motion Capture (AMC) parser: frames of per-bone dof values, checked against
//! the skeleton (every bone with dofs, the right number of values, in every frame).

use super::asf::{Asf, Dof};
use super::{ParseError, content_lines};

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
type PartialFrame = (usize, Option<Vec<f64>>, Vec<Option<Vec<f64>>>);

pub fn parse(file: &str, text: &str, asf: &Asf) -> Result<Amc, ParseError> {
    let err = |line: usize, message: String| ParseError {
        file: file.to_string(),
        line,
        message,
    };
    let mut degrees = asf.degrees;
    let mut amc = Amc {
        frame_numbers: Vec::new(),
        root: Vec::new(),
        values: Vec::new(),
    };
    let mut current: Option<PartialFrame> = None;
    let mut last_line = 0;

    let finish = |frame: PartialFrame, amc: &mut Amc, at_line: usize| -> Result<(), ParseError> {
        let (start, root, bones) = frame;
        let root = root.ok_or_else(|| {
            err(
                at_line,
                format!("frame starting at line {start} has no root values (truncated frame?)"),
            )
        })?;
        let mut vals = Vec::with_capacity(bones.len());
        for (i, b) in bones.into_iter().enumerate() {
            match b {
                Some(v) => vals.push(v),
                None if asf.bones[i].dofs.is_empty() => vals.push(Vec::new()),
                None => {
                    return Err(err(
                        at_line,
                        format!(
                            "frame starting at line {start} has no values for bone `{}` (truncated frame?)",
                            asf.bones[i].name
                        ),
                    ));
                }
            }
        }
        amc.root.push(root);
        amc.values.push(vals);
        Ok(())
    };

    for (ln, line) in content_lines(text) {
        last_line = ln;
        if let Some(kw) = line.strip_prefix(':') {
            match kw.trim().to_ascii_uppercase().as_str() {
                "DEGREES" => degrees = true,
                "RADIANS" => degrees = false,
                _ => {}
            }
            if !amc.root.is_empty() || current.is_some() {
                return Err(err(
                    ln,
                    format!("header line `{line}` after the first frame"),
                ));
            }
            continue;
        }
        let toks: Vec<&str> = line.split_whitespace().collect();
        if toks.len() == 1 && toks[0].chars().all(|c| c.is_ascii_digit()) {
            if let Some(frame) = current.take() {
                finish(frame, &mut amc, ln)?;
            }
            let n: i64 = toks[0]
                .parse()
                .map_err(|_| err(ln, format!("bad frame number `{}`", toks[0])))?;
            // Frames are consecutive: a gap or a repeat would silently shift the clip's
            // timing (every later frame would play at the wrong time).
            if let Some(&prev) = amc.frame_numbers.last()
                && n != prev + 1
            {
                return Err(err(
                    ln,
                    format!("frame number {n} after {prev}: frames must be consecutive"),
                ));
            }
            amc.frame_numbers.push(n);
            current = Some((ln, None, vec![None; asf.bones.len()]));
            continue;
        }
        let Some((_, root, bones)) = current.as_mut() else {
            return Err(err(
                ln,
                format!("`{}` before the first frame number", toks[0]),
            ));
        };
        let name = toks[0];
        let nums = toks[1..]
            .iter()
            .map(|t| {
                t.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(ln, format!("bone `{name}`: `{t}` is not a number")))
            })
            .collect::<Result<Vec<f64>, _>>()?;
        let scale = |d: Dof, v: f64| {
            if d.is_rotation() && degrees {
                v.to_radians()
            } else {
                v
            }
        };
        if name.eq_ignore_ascii_case("root") {
            if nums.len() != asf.root.order.len() {
                return Err(err(
                    ln,
                    format!(
                        "root: expected {} values, found {}",
                        asf.root.order.len(),
                        nums.len()
                    ),
                ));
            }
            if root.is_some() {
                return Err(err(ln, "root given twice in one frame".into()));
            }
            *root = Some(
                asf.root
                    .order
                    .iter()
                    .zip(nums)
                    .map(|(&d, v)| scale(d, v))
                    .collect(),
            );
            continue;
        }
        let Some(&bi) = asf.by_name.get(name) else {
            return Err(err(
                ln,
                format!("unknown bone `{name}` (not in the skeleton)"),
            ));
        };
        let dofs = &asf.bones[bi].dofs;
        if nums.len() != dofs.len() {
            return Err(err(
                ln,
                format!(
                    "bone `{name}`: expected {} values ({} dof), found {}",
                    dofs.len(),
                    dofs.len(),
                    nums.len()
                ),
            ));
        }
        if bones[bi].is_some() {
            return Err(err(ln, format!("bone `{name}` given twice in one frame")));
        }
        bones[bi] = Some(dofs.iter().zip(nums).map(|(&d, v)| scale(d, v)).collect());
    }
    if let Some(frame) = current.take() {
        finish(frame, &mut amc, last_line)?;
    }
    if amc.root.is_empty() {
        return Err(err(last_line.max(1), "no frames".into()));
    }
    Ok(amc)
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
        ];
        for (text, line, msg) in cases {
            let e = parse("t.amc", text, &a).unwrap_err();
            assert_eq!(e.line, line, "{e}");
            assert!(e.message.contains(msg), "{e}");
        }
    }
}
