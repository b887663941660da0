//! Dotted `key.path=value` assignments on a config's JSON, the keys two configs differ in,
//! and serde errors named by their key path.

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// "path.to.key: what is wrong" (serde's message already has line and column; a section's
/// own check, such as `env`'s, already names the key).
pub fn describe<E: std::fmt::Display>(err: serde_path_to_error::Error<E>) -> anyhow::Error {
    let path = err.path().to_string();
    let inner = err.inner().to_string();
    if path == "." || path.is_empty() || inner.starts_with(&path) {
        anyhow::anyhow!("{inner}")
    } else {
        anyhow::anyhow!("{path}: {inner}")
    }
}

/// The dotted keys where two configs' values differ, with the value in `old` and in `new`
/// (`null` where a key is missing), in key order.
pub fn differing_keys(old: &Value, new: &Value) -> Vec<(String, Value, Value)> {
    fn leaves(prefix: &str, v: &Value, out: &mut std::collections::BTreeMap<String, Value>) {
        match v {
            Value::Object(map) if !map.is_empty() => {
                for (k, v) in map {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    leaves(&key, v, out);
                }
            }
            other => {
                out.insert(prefix.to_string(), other.clone());
            }
        }
    }
    let (mut a, mut b) = (Default::default(), Default::default());
    leaves("", old, &mut a);
    leaves("", new, &mut b);
    let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter()
        .filter_map(|k| {
            let (x, y) = (a.get(k), b.get(k));
            (x != y).then(|| {
                (
                    k.clone(),
                    x.cloned().unwrap_or(Value::Null),
                    y.cloned().unwrap_or(Value::Null),
                )
            })
        })
        .collect()
}

/// Sets `key.path` in a JSON object tree. Missing objects on the way are made (a section
/// left at its default, such as `normalize`, is absent from a config's JSON); a typo in any
/// part is then rejected by the schema, which names the key.
pub fn set_path(root: &mut Value, key: &str, new: Value) -> Result<()> {
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        bail!("{key:?} is not a dotted key");
    }
    for (i, part) in parts.iter().enumerate() {
        let obj = node
            .as_object_mut()
            .with_context(|| format!("{} is not an object", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            obj.insert(part.to_string(), new);
            return Ok(());
        }
        let next = obj
            .entry(part.to_string())
            .or_insert_with(|| Value::Object(Default::default()));
        if next.is_null() {
            *next = Value::Object(Default::default());
        }
        node = next;
    }
    bail!("empty key")
}
