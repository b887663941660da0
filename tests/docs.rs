//! The documentation cannot drift from the code:
//! - every key of a config, a sweep file, a search file and a gridworld file is documented
//!   (docs/configs.md, docs/experiments.md, docs/environments.md), and every key that
//!   docs/configs.md's tables name exists;
//! - README.md stays under 200 lines;
//! - every repository path that the docs, comments and scripts name exists;
//! - every relative link in README.md, BENCHMARKS.md and docs/*.md points to a file that exists, and an
//!   anchor to a heading of it.
//!
//! The keys are not listed here: they are read from the serde structs themselves. Every
//! struct of these files denies unknown fields, so a probe key put into a valid file makes
//! serde name all the fields of the struct it landed in ("unknown field `probe`, expected
//! one of `a`, `b`, ..."); a field is itself a struct when a probe put inside it does the
//! same. A field added to any of these structs is therefore a key this test asks for.

use serde_json::{Map, Value};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

const PROBE: &str = "__undocumented_probe__";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn read(path: &str) -> String {
    std::fs::read_to_string(root().join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn json(path: &str) -> Value {
    serde_json::from_str(&read(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// What serde said about the probe.
enum Probe {
    /// "unknown field `probe`, expected one of ...": the probe landed in a struct.
    Fields(Vec<String>),
    /// "unknown variant `probe`, expected one of ...": it landed on an enum.
    Variants(Vec<String>),
}

/// The names serde lists after "expected" in an error about the probe, if it is one.
fn probe_answer(message: &str) -> Option<Probe> {
    let names = |at: usize| -> Vec<String> {
        let rest = &message[at..];
        let rest = &rest[rest
            .find("expected")
            .map_or(rest.len(), |i| i + "expected".len())..];
        rest.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    let field = format!("unknown field `{PROBE}`");
    let variant = format!("unknown variant `{PROBE}`");
    if let Some(i) = message.find(&field) {
        return Some(Probe::Fields(names(i + field.len())));
    }
    message
        .find(&variant)
        .map(|i| Probe::Variants(names(i + variant.len())))
}

/// `doc` with the value at `path` set to `value` (parent objects created where missing).
fn with_value_at(doc: &Value, path: &[String], value: Value) -> Value {
    let mut doc = doc.clone();
    let (last, parents) = path.split_last().expect("a non-empty path");
    let mut node = &mut doc;
    for part in parents {
        let object = node.as_object_mut().expect("an object on the path");
        node = object
            .entry(part.clone())
            .or_insert_with(|| Value::Object(Map::new()));
    }
    node.as_object_mut()
        .expect("an object on the path")
        .insert(last.clone(), value);
    doc
}

/// The keys and enum values of a file type.
#[derive(Default, Debug)]
struct Schema {
    /// Dotted key paths; map entries appear as `*` (e.g. `cells.*.start`).
    keys: BTreeSet<String>,
    /// The values an enum-valued key takes, e.g. `reinforce` for `algorithm`.
    values: BTreeSet<String>,
}

type Check<'a> = &'a dyn Fn(&Value) -> Result<(), String>;

/// Every key of the file type that `check` parses, found by probing the valid document
/// `doc`: the probe is put at the top level, then in place of each field's value (a
/// struct names its fields, an enum its variants, anything else neither).
fn schema(doc: &Value, check: Check) -> Schema {
    fn probe(doc: &Value, path: &[String], check: Check) -> Option<Probe> {
        let probed = if path.is_empty() {
            let mut d = doc.clone();
            d.as_object_mut().unwrap().insert(PROBE.into(), 0.into());
            d
        } else {
            let mut object = Map::new();
            object.insert(PROBE.into(), 0.into());
            with_value_at(doc, path, Value::Object(object))
        };
        check(&probed).err().and_then(|m| probe_answer(&m))
    }

    fn walk(doc: &Value, path: Vec<String>, names: &[String], check: Check, out: &mut Schema) {
        for name in names {
            let mut sub = path.clone();
            sub.push(name.clone());
            out.keys.insert(sub.join("."));
            match probe(doc, &sub, check) {
                Some(Probe::Fields(fields)) => {
                    walk(doc, sub, &fields, check, out);
                    continue;
                }
                Some(Probe::Variants(variants)) => {
                    out.values.extend(variants);
                    continue;
                }
                None => {}
            }
            // A map (of structs or enums): probe in place of its first entry.
            let entry = sub
                .iter()
                .try_fold(doc, |node, part| node.get(part))
                .and_then(Value::as_object)
                .and_then(|m| {
                    m.iter()
                        .find(|(_, v)| v.is_object())
                        .map(|(k, _)| k.clone())
                });
            let Some(key) = entry else { continue };
            let mut inner = sub.clone();
            inner.push(key);
            match probe(doc, &inner, check) {
                Some(Probe::Fields(fields)) => {
                    for field in fields {
                        out.keys.insert(format!("{}.*.{field}", sub.join(".")));
                    }
                }
                Some(Probe::Variants(variants)) => out.values.extend(variants),
                None => {}
            }
        }
    }

    let Some(Probe::Fields(top)) = probe(doc, &[], check) else {
        panic!("the probe names the top-level fields")
    };
    let mut out = Schema::default();
    walk(doc, Vec::new(), &top, check, &mut out);
    out
}

fn config_schema() -> Schema {
    let doc = json("configs/cartpole-reinforce.json");
    schema(&doc, &|v| {
        pgrl::config::Config::from_value(v.clone())
            .map(drop)
            .map_err(|e| format!("{e:#}"))
    })
}

/// The text between backticks in `text`.
fn code_spans(text: &str) -> BTreeSet<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_string)
        .collect()
}

#[test]
fn every_config_key_is_in_docs_configs_md() {
    let Schema { keys, values } = config_schema();
    // The probe must have reached the nested structs and enums, or this test checks nothing.
    for expected in [
        "env.observation_scale",
        "policy.output_init_bias",
        "critic_optimizer.lr_warmup_episodes",
        "textbook.reinforce_gamma_t",
        "checkpoint_every",
    ] {
        assert!(keys.contains(expected), "{expected} not found in {keys:?}");
    }
    for expected in ["actor-critic", "flex", "tanh", "sgd"] {
        assert!(
            values.contains(expected),
            "{expected} not found in {values:?}"
        );
    }
    let doc = read("docs/configs.md");
    let spans = code_spans(&doc);
    let missing: Vec<&String> = keys.iter().filter(|k| !spans.contains(*k)).collect();
    assert!(
        missing.is_empty(),
        "docs/configs.md does not document these config keys (write each as `dotted.key`): {missing:?}"
    );
    let missing: Vec<&String> = values
        .iter()
        .filter(|v| !spans.contains(*v) && !spans.contains(&format!("\"{v}\"")))
        .collect();
    assert!(
        missing.is_empty(),
        "docs/configs.md does not name these values of config keys: {missing:?}"
    );
    // And its tables name no key that does not exist (a removed or renamed field).
    for line in doc.lines().filter(|l| l.starts_with("| `")) {
        let first_cell = line.split('|').nth(1).unwrap();
        for key in code_spans(first_cell) {
            assert!(
                keys.contains(&key),
                "docs/configs.md documents `{key}`, which is not a config key"
            );
        }
    }
}

/// Each key of a file type appears in `page` as its last segment or its full dotted path,
/// and each enum value as `value` or `"value"`.
fn assert_documented(what: &str, schema: &Schema, page: &str, minimum: &[&str]) {
    for expected in minimum {
        assert!(
            schema.keys.contains(*expected) || schema.values.contains(*expected),
            "{what}: {expected} not found in {schema:?}"
        );
    }
    let spans = code_spans(&read(page));
    let missing_keys = schema.keys.iter().filter(|k| {
        let leaf = k.rsplit('.').next().unwrap();
        !spans.contains(*k) && !spans.contains(leaf)
    });
    let missing_values = schema
        .values
        .iter()
        .filter(|v| !spans.contains(*v) && !spans.contains(&format!("\"{v}\"")));
    let missing: Vec<&String> = missing_keys.chain(missing_values).collect();
    assert!(
        missing.is_empty(),
        "{page} does not document these {what} keys or values: {missing:?}"
    );
}

#[test]
fn sweep_and_search_file_keys_are_in_docs_experiments_md() {
    let sweep = schema(&json("configs/sweeps/cartpole-reinforce.json"), &|v| {
        serde_json::from_value::<pgrl::sweep::SweepFile>(v.clone())
            .map(drop)
            .map_err(|e| e.to_string())
    });
    assert_documented(
        "sweep file",
        &sweep,
        "docs/experiments.md",
        &["base", "grid"],
    );
    let tune = schema(&json("configs/tune/acrobot-actor-critic.json"), &|v| {
        serde_json::from_value::<pgrl::tune::TuneFile>(v.clone())
            .map(drop)
            .map_err(|e| e.to_string())
    });
    assert_documented(
        "search file",
        &tune,
        "docs/experiments.md",
        &[
            "objective.aggregate",
            "pruner.min_trials",
            "startup",
            "log",
            "mean-minus-std",
            "optimal-cells",
        ],
    );
}

#[test]
fn gridworld_file_keys_are_in_docs_environments_md() {
    let grid = schema(&json("configs/envs/cat-monsters.json"), &|v| {
        pgrl::env::GridWorld::from_json_str(&v.to_string(), "probe")
            .map(drop)
            .map_err(|e| format!("{e:#}"))
    });
    assert_documented(
        "gridworld file",
        &grid,
        "docs/environments.md",
        &["moves.back", "cells.*.to_start", "max_steps"],
    );
}

#[test]
fn the_readme_is_short() {
    let lines = read("README.md").lines().count();
    assert!(
        lines < 200,
        "README.md has {lines} lines; keep it under 200"
    );
}

/// Pages that other branches add; a link to one is checked once the file exists.
const WRITTEN_ELSEWHERE: &[&str] = &[];

/// GitHub's anchor for a heading: lower case, spaces to hyphens, other punctuation dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            '-' | '_' => Some(c),
            c if c.is_alphanumeric() => Some(c.to_lowercase().next().unwrap()),
            _ => None,
        })
        .collect()
}

/// The anchors of a Markdown file's headings (repeated ones get -1, -2, ... as on GitHub).
fn anchors(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut in_code = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
        }
        if in_code || !line.starts_with('#') {
            continue;
        }
        let base = slug(line.trim_start_matches('#'));
        let mut anchor = base.clone();
        let mut n = 0;
        while out.contains(&anchor) {
            n += 1;
            anchor = format!("{base}-{n}");
        }
        out.insert(anchor);
    }
    out
}

/// The targets of the inline links `[text](target)` and images `![alt](target)` outside
/// code blocks and code spans.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_code = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        // Drop code spans.
        let plain: String = line
            .split('`')
            .enumerate()
            .filter(|(i, _)| i % 2 == 0)
            .map(|(_, s)| s)
            .collect();
        let mut rest = plain.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push(after[..end].trim().to_string());
            rest = &after[end..];
        }
    }
    out
}

#[test]
fn relative_links_in_the_readme_and_docs_resolve() {
    let root = root();
    let mut pages = vec![root.join("README.md"), root.join("BENCHMARKS.md")];
    for entry in std::fs::read_dir(root.join("docs")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "md") {
            pages.push(path);
        }
    }
    let mut broken = Vec::new();
    let mut checked = 0;
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        let name = page.strip_prefix(&root).unwrap().display().to_string();
        for target in link_targets(&text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let path = if file.is_empty() {
                page.clone()
            } else {
                page.parent().unwrap().join(file)
            };
            let relative = normalise(path.strip_prefix(&root).unwrap_or(&path));
            if !path.exists() {
                if !WRITTEN_ELSEWHERE.contains(&relative.as_str()) {
                    broken.push(format!("{name}: {target} (no file {relative})"));
                }
                continue;
            }
            checked += 1;
            if let Some(anchor) = anchor
                && path.extension().is_some_and(|e| e == "md")
                && !anchors(&std::fs::read_to_string(&path).unwrap()).contains(anchor)
            {
                broken.push(format!(
                    "{name}: {target} (no heading #{anchor} in {relative})"
                ));
            }
        }
    }
    assert!(
        checked > 10,
        "only {checked} links found: is the parser right?"
    );
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

/// `docs/../README.md` as `README.md`.
fn normalise(path: &Path) -> String {
    let mut parts: Vec<&str> = Vec::new();
    for part in path.iter().map(|p| p.to_str().unwrap()) {
        match part {
            "." => {}
            ".." => {
                parts.pop();
            }
            p => parts.push(p),
        }
    }
    parts.join("/")
}

/// Repository paths (`src/…`, `tests/…`, `scripts/…`, `configs/…`, `examples/…`, `docs/…`)
/// named in the docs, the code's comments, the scripts and Cargo.toml exist: text that
/// cites a file does not outlive it.
#[test]
fn files_named_in_the_docs_and_the_code_exist() {
    const PREFIXES: [&str; 6] = [
        "src/",
        "tests/",
        "scripts/",
        "configs/",
        "examples/",
        "docs/",
    ];
    const EXTENSIONS: [&str; 6] = [".rs", ".py", ".sh", ".json", ".md", ".txt"];
    fn texts(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                if !path.ends_with("fixtures") {
                    texts(&path, out);
                }
            } else if path
                .extension()
                .is_some_and(|e| ["rs", "py", "sh", "md", "toml"].contains(&e.to_str().unwrap()))
            {
                out.push(path);
            }
        }
    }
    let root = root();
    let mut files = vec![
        root.join("README.md"),
        root.join("BENCHMARKS.md"),
        root.join("Cargo.toml"),
        root.join(".ci/run"),
    ];
    for dir in ["src", "tests", "scripts", "examples", "docs"] {
        texts(&root.join(dir), &mut files);
    }
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || "/._-".contains(c);
    let mut missing = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for prefix in PREFIXES {
            for (at, _) in text.match_indices(prefix) {
                if text[..at].chars().next_back().is_some_and(is_path_char) {
                    continue; // inside a longer path, e.g. burn-autodiff/src/…
                }
                let rest = &text[at..];
                let end = rest.find(|c: char| !is_path_char(c)).unwrap_or(rest.len());
                let next = rest[end..].chars().next();
                if matches!(next, Some('*' | '<' | '{')) {
                    continue; // a pattern, not a file
                }
                let path = rest[..end].trim_end_matches(['.', ',']);
                if EXTENSIONS.iter().any(|e| path.ends_with(e)) && !root.join(path).exists() {
                    missing.push(format!(
                        "{}: {path}",
                        file.strip_prefix(&root).unwrap().display()
                    ));
                }
            }
        }
    }
    // Placeholders in prose ("src/x.rs" for any module) and the pages of other branches.
    missing.retain(|m| !m.ends_with(" src/x.rs"));
    missing.retain(|m| !WRITTEN_ELSEWHERE.iter().any(|w| m.ends_with(w)));
    assert!(
        missing.is_empty(),
        "files named but not there:\n{}",
        missing.join("\n")
    );
}
