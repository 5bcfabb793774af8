//! `hwcpipe selftest`: does this build's learning code learn.

use anyhow::Result;

/// `hwcpipe selftest`: exit 0 when every check passed, 1 otherwise.
pub fn selftest(names: &[String], list: bool, json: bool) -> Result<i32> {
    use crate::learn::selftest;
    if list {
        for n in selftest::NAMES {
            println!("{n}");
        }
        return Ok(0);
    }
    let chosen: Vec<String> = if names.is_empty() {
        selftest::NAMES.iter().map(|s| s.to_string()).collect()
    } else {
        names.to_vec()
    };
    let mut all = true;
    for n in &chosen {
        let t = std::time::Instant::now();
        let o = selftest::run(n)?;
        all &= o.passed;
        if json {
            println!("{}", serde_json::to_string(&o)?);
        } else {
            println!(
                "{:<14} {}  ({:.1} s)  {}",
                o.name,
                if o.passed { "passed" } else { "FAILED" },
                t.elapsed().as_secs_f64(),
                serde_json::to_string(&o.figures)?
            );
        }
    }
    Ok(if all { 0 } else { 1 })
}
