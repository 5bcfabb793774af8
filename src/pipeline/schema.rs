//! The JSON Schema of the pipeline format (`hwcpipe schema`), for editors (Taplo / Even
//! Better TOML) and CI checks. Each stage kind gives the schema of the type its `prepare`
//! decodes; this assembles the document around them: `[pipeline]`, `[vars]`,
//! `[fragments.<name>]`, `[defaults.<kind>]` and `[stages.<id>]`.
//!
//! The schema accepts what the loader accepts, so some checks stay the loader's:
//! - no key is required, since `[defaults.<kind>]`, a fragment and an `extends` base may
//!   supply it;
//! - any value may be a whole-string variable reference (`"${name}"`);
//! - a stage without `kind` (an override of an `extends` base) is checked only for the
//!   keys every stage has.

use schemars::generate::SchemaSettings;
use serde_json::{Map, Value, json};

use super::stage::Registry;

/// Keys every stage table may have besides its kind's parameters.
fn common_stage_keys(kinds: &[&str], resources: &Value) -> Value {
    json!({
        "kind": {
            "description": "The stage kind (`hwcpipe kinds` lists them).",
            "type": "string",
            "enum": kinds,
        },
        "needs": {
            "description": "Stages that must run first, besides those named by `@stage` inputs.",
            "type": "array",
            "items": { "type": "string" },
        },
        "seed": {
            "description": "The stage's own seed (default: derived from the pipeline seed and the stage id).",
            "type": "integer",
            "minimum": 0,
        },
        "resources": resources.clone(),
        "matrix": {
            "description": "One stage per combination of these values (DVC's matrix), named `<id>_<value>_...`; the values are variables inside the stage.",
            "type": "object",
            "additionalProperties": { "type": "array" },
        },
        "use": {
            "description": "[fragments.<name>] merged under this table in this order (a later one wins), over [defaults.<kind>]; the table's own keys win.",
            "type": "array",
            "items": { "type": "string" },
        },
    })
}

/// The whole document's schema, from the kinds of `registry`.
pub fn pipeline_schema(registry: &Registry) -> Value {
    let kinds: Vec<&str> = registry.names();
    let (mut per_kind, mut definitions) = kind_schemas(registry);
    let resources = json!({ "$ref": "#/definitions/Resources" });
    let common = common_stage_keys(&kinds, &resources);
    let branches = add_stage_per_kind(registry, &mut per_kind, &common, &mut definitions);
    add_stage_and_var_ref(&common, branches, &mut definitions);
    for (name, def) in definitions.iter_mut() {
        if name != "var_ref" && name != "stage" {
            loosen(def, true);
        }
    }
    document(&kinds, &resources, definitions)
}

/// What the loader validates each expanded stage against (`pipeline::validate`): per
/// kind, `#/definitions/params_<kind>` is the type its `prepare` decodes, with no
/// variable references (they are substituted by then) and no required field, so a
/// partial table over a preset passes; ranges and list lengths stay.
pub fn load_schema(registry: &Registry) -> Value {
    let (per_kind, mut definitions) = kind_schemas(registry);
    for (name, params) in per_kind {
        let table = resolve(&params, &definitions);
        definitions.insert(format!("params_{name}"), table);
    }
    for (_, def) in definitions.iter_mut() {
        loosen(def, false);
    }
    json!({
        "$schema": "http://json-schema.org/draft-07/schema#",
        "definitions": definitions,
    })
}

/// Each kind's parameter schema by kind name, and the definitions they refer to
/// (`Resources` among them).
fn kind_schemas(registry: &Registry) -> (Map<String, Value>, Map<String, Value>) {
    let mut generator = SchemaSettings::draft07().into_generator();
    let mut per_kind = Map::new();
    for k in registry.kinds() {
        let s = k.kind.schema(&mut generator).to_value();
        per_kind.insert(k.kind.name().to_string(), s);
    }
    generator.subschema_for::<super::resources::Resources>();
    let definitions: Map<String, Value> = generator
        .take_definitions(true)
        .into_iter()
        .collect::<Map<String, Value>>();
    (per_kind, definitions)
}

/// Each kind's stage table as `stage_<kind>`: its parameters and the common keys, with
/// the kind's summary. Returns the `if kind = ... then stage_<kind>` branches that pick
/// one by `kind`.
fn add_stage_per_kind(
    registry: &Registry,
    per_kind: &mut Map<String, Value>,
    common: &Value,
    definitions: &mut Map<String, Value>,
) -> Vec<Value> {
    let mut branches = Vec::new();
    for k in registry.kinds() {
        let name = k.kind.name();
        let params = per_kind.remove(name).unwrap_or_else(|| json!({}));
        let mut table = resolve(&params, definitions);
        if let Some(props) = table.get_mut("properties").and_then(Value::as_object_mut) {
            for (key, v) in common.as_object().into_iter().flatten() {
                props.entry(key.clone()).or_insert(v.clone());
            }
        }
        if let Some(t) = table.as_object_mut() {
            t.insert("title".into(), json!(format!("{name} stage")));
            t.insert("description".into(), json!(k.kind.summary()));
        }
        let def = format!("stage_{name}");
        definitions.insert(def.clone(), table);
        branches.push(json!({
            "if": { "properties": { "kind": { "const": name } }, "required": ["kind"] },
            "then": { "$ref": format!("#/definitions/{def}") },
        }));
    }
    branches
}

/// `stage` (the common keys, each maybe a variable, and the branch of its kind) and
/// `var_ref` (a whole-string variable reference).
fn add_stage_and_var_ref(
    common: &Value,
    branches: Vec<Value>,
    definitions: &mut Map<String, Value>,
) {
    let common_or_var: Map<String, Value> = common
        .as_object()
        .into_iter()
        .flatten()
        .map(|(k, v)| (k.clone(), or_var(v.clone())))
        .collect();
    definitions.insert(
        "stage".into(),
        json!({
            "description": "A stage: `kind` picks its parameters.",
            "type": "object",
            "properties": common_or_var,
            "allOf": branches,
        }),
    );
    definitions.insert(
        "var_ref".into(),
        json!({
            "description": "A variable of [vars] or of the stage's matrix, standing for its value.",
            "type": "string",
            "pattern": "^\\$\\{[^}]+\\}$",
        }),
    );
}

/// The document around the definitions: `[pipeline]`, `[vars]`, `[defaults.<kind>]`
/// (each kind's stage table) and `[stages.<id>]`.
fn document(kinds: &[&str], resources: &Value, definitions: Map<String, Value>) -> Value {
    let defaults: Map<String, Value> = kinds
        .iter()
        .map(|k| {
            (
                k.to_string(),
                json!({ "$ref": format!("#/definitions/stage_{k}") }),
            )
        })
        .collect();
    json!({
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": "hwcpipe pipeline",
        "description": "A pipeline file of hwcpipe (`hwcpipe run P.toml`), generated by `hwcpipe schema` from the types the loader decodes.",
        "type": "object",
        "additionalProperties": false,
        "properties": {
            "pipeline": {
                "description": "The pipeline's name, seed and description, the file it extends and the fragment files it includes.",
                "type": "object",
                "additionalProperties": false,
                "properties": {
                    "name": { "type": "string", "description": "Default: the file's name." },
                    "seed": { "type": "integer", "minimum": 0, "default": 0,
                              "description": "Every stage's seed derives from it and the stage id." },
                    "description": { "type": "string" },
                    "extends": { "type": "string",
                                 "description": "A pipeline file (relative to this one) merged under this one." },
                    "include": { "type": "array", "items": { "type": "string" },
                                 "description": "Files of [fragments.<name>] tables only (relative to this one), merged under this one's fragments in this order." },
                    "resources": resources,
                },
            },
            "vars": {
                "description": "Named values; `\"${name}\"` as a whole string is replaced by the value, inside a string by its text.",
                "type": "object",
            },
            "fragments": {
                "description": "Named tables of stage keys (dotted keys as in a stage) that a stage, a [defaults.<kind>] or another fragment merges in with `use = [\"name\", ...]`.",
                "type": "object",
                "additionalProperties": { "$ref": "#/definitions/stage" },
            },
            "defaults": {
                "description": "Per stage kind, a table merged under every stage of that kind (the stage wins).",
                "type": "object",
                "additionalProperties": false,
                "properties": defaults,
            },
            "stages": {
                "description": "The stages, by id.",
                "type": "object",
                "propertyNames": { "pattern": "^[A-Za-z0-9_-]+$" },
                "additionalProperties": { "$ref": "#/definitions/stage" },
            },
        },
        "definitions": definitions,
    })
}

/// A kind's schema as an object schema: its `$ref` followed once.
fn resolve(schema: &Value, definitions: &Map<String, Value>) -> Value {
    match schema.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let name = r.rsplit('/').next().unwrap_or(r);
            definitions
                .get(name)
                .cloned()
                .unwrap_or_else(|| schema.clone())
        }
        None => schema.clone(),
    }
}

/// What the loader checks after merging (see the module's comment), made so here:
/// objects with fields take no other keys (the loader reports unknown keys), no field is
/// required but a variant's tag, and (with `vars`, for editors) every field and item may
/// be a variable reference.
fn loosen(schema: &mut Value, vars: bool) {
    let Some(obj) = schema.as_object_mut() else {
        return;
    };
    drop_null(obj);
    if let Some(props) = obj.get("properties").and_then(Value::as_object) {
        let tags: Vec<Value> = obj
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
            .filter(|k| {
                k.as_str()
                    .and_then(|k| props.get(k))
                    .is_some_and(|p| p.get("const").is_some())
            })
            .cloned()
            .collect();
        obj.remove("required");
        if !tags.is_empty() {
            obj.insert("required".into(), Value::Array(tags));
        }
        obj.entry("additionalProperties").or_insert(json!(false));
    } else {
        obj.remove("required");
    }
    if let Some(props) = obj.get_mut("properties").and_then(Value::as_object_mut) {
        for (_, p) in props.iter_mut() {
            loosen(p, vars);
            if vars && p.get("const").is_none() {
                *p = or_var(p.take());
            }
        }
    }
    for key in ["items", "additionalProperties"] {
        if let Some(p) = obj.get_mut(key)
            && p.is_object()
        {
            loosen(p, vars);
            if vars {
                *p = or_var(p.take());
            }
        }
    }
    for key in ["oneOf", "anyOf", "allOf"] {
        if let Some(list) = obj.get_mut(key).and_then(Value::as_array_mut) {
            list.iter_mut().for_each(|s| loosen(s, vars));
        }
    }
}

/// TOML has no null (an optional key is one left out), so an `Option`'s null goes.
fn drop_null(obj: &mut Map<String, Value>) {
    if obj.get("default").is_some_and(Value::is_null) {
        obj.remove("default");
    }
    if let Some(Value::Array(types)) = obj.get_mut("type") {
        types.retain(|t| t != "null");
        if types.len() == 1 {
            let t = types.remove(0);
            obj.insert("type".into(), t);
        }
    }
    let null = json!({ "type": "null" });
    if let Some(Value::Array(list)) = obj.get("anyOf")
        && list.len() == 2
        && list.contains(&null)
        && let Some(Value::Object(only)) = list.iter().find(|s| **s != null).cloned()
    {
        obj.remove("anyOf");
        for (k, v) in only {
            obj.entry(k).or_insert(v);
        }
    }
}

/// `schema`, or a variable reference; the doc text and default stay on the outside,
/// where editors show them.
fn or_var(mut schema: Value) -> Value {
    let mut out = Map::new();
    if let Some(obj) = schema.as_object_mut() {
        for key in ["title", "description", "default"] {
            if let Some(v) = obj.remove(key) {
                out.insert(key.into(), v);
            }
        }
    }
    out.insert(
        "anyOf".into(),
        json!([schema, { "$ref": "#/definitions/var_ref" }]),
    );
    Value::Object(out)
}
