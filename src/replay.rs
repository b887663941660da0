//! The actions a rollout run's envs have taken in their episodes in progress, which a resume
//! replays (`algo::rollout`), stored compactly: a checkpoint keeps them in a binary section
//! of their own (`checkpoint.rs`) — 4 bytes per box-action value, a varint per discrete
//! action or per component of a multi-discrete one — and its JSON state names where each env's actions are. Checkpoints written
//! before 2026-12-22 hold them as JSON arrays, which still read.
//!
//! Used as `#[serde(with = "crate::replay")]` on `Vec<Action>`: while a checkpoint is being
//! written ([`collect`]) the actions go to the section and the JSON gets `"replay:OFFSET:LEN"`;
//! while one is read ([`with_section`]) such a string is decoded from it; anywhere else
//! they are the JSON array as before.

use crate::env::Action;
use serde::de::Error as _;
use serde::ser::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::cell::RefCell;

/// The most bytes of replayed actions one checkpoint may hold (all its envs together):
/// far above any real episode's, well below the checkpoint read limit.
pub const MAX_REPLAY_BYTES: u64 = 1 << 30;

/// The test hook of the cap: `PGRL_TEST_MAX_REPLAY_BYTES=N` lowers it to N bytes.
fn max_replay_bytes() -> u64 {
    std::env::var("PGRL_TEST_MAX_REPLAY_BYTES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(MAX_REPLAY_BYTES)
}

const DISCRETE: u8 = 0;
const BOX: u8 = 1;
const MULTI_DISCRETE: u8 = 2;

/// Appends `v` as a LEB128 varint.
fn push_varint(out: &mut Vec<u8>, mut v: usize) {
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            out.push(byte);
            break;
        }
        out.push(byte | 0x80);
    }
}
const PREFIX: &str = "replay:";

thread_local! {
    /// The section being written (`collect`) or read (`with_section`) on this thread.
    static SECTION: RefCell<Option<Vec<u8>>> = const { RefCell::new(None) };
}

/// Runs `f` (a checkpoint's JSON serialisation) with the replayed actions going into a
/// binary section; returns `f`'s result and the section.
pub fn collect<T>(f: impl FnOnce() -> T) -> (T, Vec<u8>) {
    SECTION.with(|s| *s.borrow_mut() = Some(Vec::new()));
    let out = f();
    let section = SECTION.with(|s| s.borrow_mut().take()).unwrap_or_default();
    (out, section)
}

/// Runs `f` (a checkpoint's JSON parse) with `section` as the source of the replayed
/// actions its JSON refers to.
pub fn with_section<T>(section: Vec<u8>, f: impl FnOnce() -> T) -> T {
    SECTION.with(|s| *s.borrow_mut() = Some(section));
    let out = f();
    SECTION.with(|s| s.borrow_mut().take());
    out
}

/// The bytes of one env's actions: a tag, the count (u64 LE), then each discrete action as
/// a LEB128 varint, or the box's dimension (u32 LE) and every value as f32 LE.
pub fn encode(actions: &[Action]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    match actions.first() {
        None | Some(Action::Discrete(_)) => {
            out.push(DISCRETE);
            out.extend_from_slice(&(actions.len() as u64).to_le_bytes());
            for a in actions {
                let Action::Discrete(v) = *a else {
                    return Err("an episode's actions mix discrete and other actions".into());
                };
                push_varint(&mut out, v);
            }
        }
        Some(Action::MultiDiscrete(first)) => {
            let dim = first.len();
            out.push(MULTI_DISCRETE);
            out.extend_from_slice(&(actions.len() as u64).to_le_bytes());
            out.extend_from_slice(
                &(u32::try_from(dim).map_err(|_| "action too large")?).to_le_bytes(),
            );
            for a in actions {
                match a {
                    Action::MultiDiscrete(v) if v.len() == dim => {
                        v.iter().for_each(|&x| push_varint(&mut out, x));
                    }
                    _ => return Err("an episode's multi-discrete actions differ in size".into()),
                }
            }
        }
        Some(Action::Box(first)) => {
            let dim = first.len();
            out.push(BOX);
            out.extend_from_slice(&(actions.len() as u64).to_le_bytes());
            out.extend_from_slice(
                &(u32::try_from(dim).map_err(|_| "box too large")?).to_le_bytes(),
            );
            for a in actions {
                match a {
                    Action::Box(v) if v.len() == dim => {
                        for x in v {
                            out.extend_from_slice(&x.to_le_bytes());
                        }
                    }
                    _ => return Err("an episode's box actions differ in size".into()),
                }
            }
        }
    }
    Ok(out)
}

/// The actions [`encode`] wrote into `bytes`.
pub fn decode(bytes: &[u8]) -> Result<Vec<Action>, String> {
    let short = || "replayed actions: the section ends early".to_string();
    let take = |pos: &mut usize, n: usize| -> Result<&[u8], String> {
        let end = pos
            .checked_add(n)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(short)?;
        let s = &bytes[*pos..end];
        *pos = end;
        Ok(s)
    };
    let mut pos = 0;
    let tag = take(&mut pos, 1)?[0];
    let count = u64::from_le_bytes(take(&mut pos, 8)?.try_into().expect("8 bytes"));
    // Each action takes at least one byte: a count beyond the bytes is corrupt.
    if count > bytes.len() as u64 {
        return Err(short());
    }
    let mut actions = Vec::with_capacity(count as usize);
    let varint = |pos: &mut usize| -> Result<usize, String> {
        let mut v: u64 = 0;
        let mut shift = 0;
        loop {
            let byte = take(pos, 1)?[0];
            if shift > 63 {
                return Err("replayed actions: a discrete action overflows".into());
            }
            v |= u64::from(byte & 0x7f) << shift;
            shift += 7;
            if byte & 0x80 == 0 {
                break;
            }
        }
        usize::try_from(v).map_err(|_| "replayed actions: action too large".into())
    };
    match tag {
        DISCRETE => {
            for _ in 0..count {
                actions.push(Action::Discrete(varint(&mut pos)?));
            }
        }
        MULTI_DISCRETE => {
            let dim = u32::from_le_bytes(take(&mut pos, 4)?.try_into().expect("4 bytes")) as usize;
            if (count as usize).saturating_mul(dim) > bytes.len() {
                return Err(short());
            }
            for _ in 0..count {
                let a = (0..dim)
                    .map(|_| varint(&mut pos))
                    .collect::<Result<_, _>>()?;
                actions.push(Action::MultiDiscrete(a));
            }
        }
        BOX => {
            let dim = u32::from_le_bytes(take(&mut pos, 4)?.try_into().expect("4 bytes")) as usize;
            let values = (count as usize).checked_mul(dim).ok_or_else(short)?;
            let raw = take(&mut pos, values.checked_mul(4).ok_or_else(short)?)?;
            let floats: Vec<f32> = raw
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect();
            if dim == 0 {
                actions.extend((0..count).map(|_| Action::Box(Vec::new())));
            } else {
                actions.extend(floats.chunks_exact(dim).map(|c| Action::Box(c.to_vec())));
            }
        }
        t => return Err(format!("replayed actions: unknown kind {t}")),
    }
    if pos != bytes.len() {
        return Err("replayed actions: trailing bytes".into());
    }
    Ok(actions)
}

pub fn serialize<S: Serializer>(actions: &[Action], serializer: S) -> Result<S::Ok, S::Error> {
    let token = SECTION.with(|s| -> Result<Option<String>, String> {
        let mut section = s.borrow_mut();
        let Some(section) = section.as_mut() else {
            return Ok(None);
        };
        let bytes = encode(actions)?;
        let total = (section.len() as u64).saturating_add(bytes.len() as u64);
        let limit = max_replay_bytes();
        if total > limit {
            return Err(format!(
                "the episodes in progress hold {total} or more bytes of actions to replay on resume, above the checkpoint limit of {limit} (this env is {} steps into its episode): cap the episodes (env.max_episode_steps) or use fewer envs (n_envs)",
                actions.len()
            ));
        }
        let token = format!("{PREFIX}{}:{}", section.len(), bytes.len());
        section.extend_from_slice(&bytes);
        Ok(Some(token))
    });
    match token.map_err(S::Error::custom)? {
        Some(token) => serializer.serialize_str(&token),
        None => actions.serialize(serializer),
    }
}

/// The two forms a checkpoint may hold.
#[derive(Deserialize)]
#[serde(untagged)]
enum Stored {
    InSection(String),
    Json(Vec<Action>),
}

pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<Action>, D::Error> {
    let token = match Stored::deserialize(deserializer)? {
        Stored::Json(actions) => return Ok(actions),
        Stored::InSection(token) => token,
    };
    let bad = || D::Error::custom(format!("replayed actions: bad reference {token:?}"));
    let (offset, len) = token
        .strip_prefix(PREFIX)
        .and_then(|t| t.split_once(':'))
        .and_then(|(o, l)| Some((o.parse::<usize>().ok()?, l.parse::<usize>().ok()?)))
        .ok_or_else(bad)?;
    SECTION.with(|s| {
        let section = s.borrow();
        let section = section
            .as_ref()
            .ok_or_else(|| D::Error::custom("replayed actions outside a checkpoint"))?;
        let bytes = offset
            .checked_add(len)
            .and_then(|end| section.get(offset..end))
            .ok_or_else(bad)?;
        decode(bytes).map_err(D::Error::custom)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_round_trip_bit_for_bit() {
        let cases = [
            vec![],
            vec![
                Action::Discrete(0),
                Action::Discrete(127),
                Action::Discrete(usize::MAX),
            ],
            vec![
                Action::Box(vec![-0.0, f32::MIN_POSITIVE / 2.0, 3.0e38]),
                Action::Box(vec![1.0, -1.0, 0.1]),
            ],
            vec![
                Action::MultiDiscrete(vec![0, 300, 2]),
                Action::MultiDiscrete(vec![1, 0, usize::MAX]),
            ],
        ];
        for actions in cases {
            assert_eq!(decode(&encode(&actions).unwrap()).unwrap(), actions);
        }
        assert!(decode(&[BOX, 9, 0, 0, 0, 0, 0, 0, 0]).is_err());
        assert!(decode(&[DISCRETE, 255, 255, 255, 255, 255, 255, 255, 255]).is_err());
    }
}
