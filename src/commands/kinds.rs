//! The stage kinds this build knows, and the pipeline format's schema built from them.

use anyhow::Result;
use serde_json::json;

use super::workspace::print_json;
use crate::pipeline::hash::short;

/// `hwcpipe schema`: the pipeline format's JSON Schema.
pub fn schema() -> Result<i32> {
    print_json(&crate::pipeline::schema::pipeline_schema(
        &crate::stages::registry(),
    ))?;
    Ok(0)
}

pub fn kinds(json: bool) -> Result<i32> {
    let reg = crate::stages::registry();
    if json {
        let v: Vec<_> = reg
            .kinds()
            .map(|k| {
                json!({"kind": k.kind.name(), "code": k.code, "files": k.files,
                       "summary": k.kind.summary()})
            })
            .collect();
        print_json(&v)?;
    } else {
        for k in reg.kinds() {
            println!(
                "{:<16} {}  {}",
                k.kind.name(),
                short(k.code),
                k.kind.summary()
            );
        }
    }
    Ok(0)
}
