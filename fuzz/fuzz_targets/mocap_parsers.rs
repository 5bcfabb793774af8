//! ASF and AMC parsers on arbitrary input: errors are fine, panics are bugs.
//! Run: `cargo fuzz run mocap_parsers` (seed corpus: any CMU .asf/.amc file).
#![no_main]

use libfuzzer_sys::fuzz_target;

use hwcpipe::motion::{amc, asf, manifest};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    // Split the input into a skeleton and a motion so both parsers see fuzzed text.
    let (a, m) = text.split_once("\n:FULLY-SPECIFIED").unwrap_or((&text, ""));
    if let Ok(skel) = asf::parse("fuzz.asf", a) {
        let _ = amc::parse("fuzz.amc", m, &skel);
    }
    let _ = manifest::parse("fuzz.toml", &text);
});
