//! Small helpers shared by the writers of checkpoints, metrics and reports.

use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt;
use std::io::Write;
use std::path::Path;

/// The test hook of the fault-injection tests: with `PGRL_FAULT_ABORT_BEFORE_RENAME=NAME:N`
/// set, the process aborts at its N-th write (default 1) of a file called NAME, after
/// writing the temp file and before renaming it, as a kill at the worst moment would.
const FAULT_ABORT_BEFORE_RENAME: &str = "PGRL_FAULT_ABORT_BEFORE_RENAME";

/// The test hook of the kill-between-writes tests: with `PGRL_FAULT_ABORT_AFTER_WRITE=N`
/// set, the process aborts right after its N-th atomic write (of any file) is in place, as
/// a kill between two writes would.
const FAULT_ABORT_AFTER_WRITE: &str = "PGRL_FAULT_ABORT_AFTER_WRITE";

/// Whether the after-write hook asks to abort now that a write is complete.
fn after_write_hook_fires() -> bool {
    static WRITES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    std::env::var(FAULT_ABORT_AFTER_WRITE)
        .ok()
        .and_then(|n| n.parse::<usize>().ok())
        .is_some_and(|n| WRITES.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == n)
}

/// Whether the fault hook asks to abort this write of a file called `name`.
fn fault_hook_fires(name: &std::ffi::OsStr) -> bool {
    static WRITES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let Some(spec) = std::env::var_os(FAULT_ABORT_BEFORE_RENAME) else {
        return false;
    };
    let spec = spec.to_string_lossy();
    let (target, nth) = match spec.split_once(':') {
        Some((t, n)) => (t.to_string(), n.parse::<usize>().unwrap_or(1)),
        None => (spec.to_string(), 1),
    };
    name == target.as_str() && WRITES.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1 == nth
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed to
/// disk, then renamed over the target. A crash leaves the old file or the new one, never a
/// torn mix.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let name = path
        .file_name()
        .with_context(|| format!("{} has no file name", path.display()))?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> std::io::Result<()> {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        if fault_hook_fires(name) {
            std::process::abort();
        }
        std::fs::rename(&tmp, path)?;
        if after_write_hook_fires() {
            std::process::abort();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(|| format!("cannot write {}", path.display()))
}

/// Writes pretty JSON atomically.
pub fn write_json_atomic<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("serialising JSON")?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// The largest file a user writes that pgrl reads (a config, gridworld, search or sweep
/// file): far above any real one, far below the memory of any machine.
pub const MAX_INPUT_BYTES: u64 = 16 << 20;
/// The largest JSON file pgrl writes and reads back (metrics, summaries, journals).
pub const MAX_STATE_BYTES: u64 = 1 << 30;
/// The largest checkpoint pgrl reads (the largest networks the config limits allow).
pub const MAX_CHECKPOINT_BYTES: u64 = 8 << 30;

/// The bytes of a regular file of at most `limit` bytes. Anything else — a FIFO (which
/// would block), a device such as /dev/zero (endless), a directory, a larger file — is an
/// error naming why, before anything is read; a missing file stays `NotFound`.
pub fn read_limited(path: &Path, limit: u64) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let what = if meta.is_dir() {
            "a directory"
        } else {
            "not a regular file (a FIFO, socket or device)"
        };
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, what));
    }
    let too_big = |size: u64| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{size} bytes, above the limit of {limit}"),
        )
    };
    if meta.len() > limit {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    std::fs::File::open(path)?
        .take(limit + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_limited`] as UTF-8 text.
pub fn read_text_limited(path: &Path, limit: u64) -> std::io::Result<String> {
    String::from_utf8(read_limited(path, limit)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}

/// Reads and parses a JSON file that pgrl wrote; errors name the file (and serde gives line
/// and column).
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_text_limited(path, MAX_STATE_BYTES)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("invalid {}", path.display()))
}

/// Refuses JSON text in which an object has a key twice (serde_json keeps the last one
/// silently): the error names the key's path, e.g. `env: duplicate key "name"`.
pub fn check_unique_keys(text: &str) -> Result<()> {
    use serde::de::{Deserialize, Deserializer, Error, MapAccess, SeqAccess, Visitor};

    struct Unique;
    struct UniqueVisitor;

    impl<'de> Deserialize<'de> for Unique {
        fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
            d.deserialize_any(UniqueVisitor)
        }
    }

    impl<'de> Visitor<'de> for UniqueVisitor {
        type Value = Unique;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("JSON")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Unique, A::Error> {
            let mut seen = std::collections::BTreeSet::new();
            while let Some(key) = map.next_key::<String>()? {
                if !seen.insert(key.clone()) {
                    return Err(A::Error::custom(format!("duplicate key {key:?}")));
                }
                map.next_value::<Unique>()?;
            }
            Ok(Unique)
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<Unique, A::Error> {
            while seq.next_element::<Unique>()?.is_some() {}
            Ok(Unique)
        }
        fn visit_bool<E>(self, _: bool) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_i64<E>(self, _: i64) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_u64<E>(self, _: u64) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_f64<E>(self, _: f64) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_str<E>(self, _: &str) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_unit<E>(self) -> std::result::Result<Unique, E> {
            Ok(Unique)
        }
    }

    let de = &mut serde_json::Deserializer::from_str(text);
    match serde_path_to_error::deserialize::<_, Unique>(de) {
        Ok(_) => Ok(()),
        // Syntax errors are the parser's to report, with line and column.
        Err(e) if !e.inner().is_data() => Ok(()),
        Err(e) => {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let line = inner.line();
            let message = inner.to_string();
            let message = message
                .split(" at line")
                .next()
                .unwrap_or(&message)
                .to_string();
            if path == "." || path.is_empty() {
                anyhow::bail!("{message} (line {line})")
            }
            anyhow::bail!("{path}: {message} (line {line})")
        }
    }
}

/// Mean and population standard deviation (ddof = 0, like numpy's default).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Mean of the last `window` values (all of them if there are fewer).
pub fn tail_mean(values: &[f64], window: usize) -> f64 {
    let start = values.len().saturating_sub(window);
    mean_std(&values[start..]).0
}

/// `f` of every item, `jobs` items at a time on scoped threads (each thread takes the next
/// item when it is free, so long items do not hold up short ones), results in item order.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<R>>> =
        items.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    let Some(item) = items.get(i) else { break };
                    let result = f(item);
                    *results[i].lock().expect("no poisoned lock") = Some(result);
                }
            });
        }
    });
    results
        .into_iter()
        .map(|r| {
            r.into_inner()
                .expect("no poisoned lock")
                .expect("every item mapped")
        })
        .collect()
}

/// FNV-1a 64 of `bytes` (the checkpoint's checksum; also `pgrl.config_hash` of exports).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}
