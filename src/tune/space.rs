//! The search space of `pgrl tune` — config keys to distributions — and the proposals drawn
//! from it: uniform at first, then TPE (the `tpe` crate's Parzen and histogram estimators,
//! one per parameter, as Optuna's default independent TPE).

use anyhow::{Result, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;

/// One parameter's distribution, as written in a search file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Dist {
    /// Log-uniform on `[lo, hi]` (learning rates).
    Log([f64; 2]),
    Uniform([f64; 2]),
    /// An integer in `[lo, hi]`, both included.
    Int([i64; 2]),
    /// One of the listed JSON values (e.g. network shapes `[[64], [128, 128]]`).
    Choice(Vec<Value>),
}

/// Config keys (dotted, as `--set`; a comma key sets several fields to one value) to
/// distributions. A `BTreeMap`, so proposals draw the parameters in one fixed order.
pub type Space = BTreeMap<String, Dist>;

/// One trial's parameter values, by key.
pub type Params = BTreeMap<String, Value>;

impl Dist {
    pub fn validate(&self, key: &str) -> Result<()> {
        let finite = |[lo, hi]: [f64; 2]| lo.is_finite() && hi.is_finite() && lo < hi;
        match self {
            Dist::Log(r) if !(finite(*r) && r[0] > 0.0) => {
                bail!("space.{key}: log needs 0 < lo < hi, got {r:?}")
            }
            Dist::Uniform(r) if !finite(*r) => {
                bail!("space.{key}: uniform needs finite lo < hi, got {r:?}")
            }
            Dist::Int([lo, hi]) if lo > hi => bail!("space.{key}: int needs lo <= hi"),
            Dist::Choice(values) if values.is_empty() => {
                bail!("space.{key}: choice needs at least one value")
            }
            _ => Ok(()),
        }
    }

    /// The coordinate TPE works in: `[start, end)` of the `tpe` crate's ranges.
    fn range(&self) -> (f64, f64) {
        match self {
            Dist::Log([lo, hi]) => (lo.ln(), hi.ln()),
            Dist::Uniform([lo, hi]) => (*lo, *hi),
            Dist::Int([lo, hi]) => (*lo as f64, *hi as f64 + 1.0),
            Dist::Choice(values) => (0.0, values.len() as f64),
        }
    }

    /// The value at coordinate `u` of [`Dist::range`].
    fn value_at(&self, u: f64) -> Value {
        match self {
            Dist::Log([lo, hi]) => Value::from(u.exp().clamp(*lo, *hi)),
            Dist::Uniform([lo, hi]) => Value::from(u.clamp(*lo, *hi)),
            Dist::Int([lo, hi]) => Value::from((u.floor() as i64).clamp(*lo, *hi)),
            Dist::Choice(values) => values[(u.floor() as usize).min(values.len() - 1)].clone(),
        }
    }

    /// The coordinate of a value this distribution proposed (`None`: not one of its values).
    fn coordinate(&self, value: &Value) -> Option<f64> {
        match self {
            Dist::Log(_) => value.as_f64().map(f64::ln),
            Dist::Uniform(_) => value.as_f64(),
            // The middle of the integer's cell, where the density is most its own.
            Dist::Int(_) => value.as_i64().map(|i| i as f64 + 0.5),
            Dist::Choice(values) => values.iter().position(|v| v == value).map(|i| i as f64),
        }
        .filter(|u| {
            let (start, end) = self.range();
            (start..end).contains(u) || *u == end
        })
    }
}

/// The fraction of trials TPE models as the good ones: Hyperopt's 0.25, not the crate's 0.1,
/// which leaves a single good trial in the 10-30-trial studies RL runs can afford.
const GAMMA: f64 = 0.25;

/// A finished trial as the sampler sees it: its parameters and its objective value (`None`
/// for a pruned or failed trial, which counts as worse than every complete one).
pub struct Observation<'a> {
    pub params: &'a Params,
    pub value: Option<f64>,
}

/// The parameters of trial `trial`: uniform draws while fewer than `startup` trials have
/// finished, else each parameter's TPE proposal given `history` (maximising the value).
/// A function of its arguments only, so every process proposes the same trials.
pub fn propose(
    space: &Space,
    history: &[Observation],
    seed: u64,
    trial: usize,
    startup: usize,
) -> Result<Params> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(trial as u64);
    let mut params = Params::new();
    for (key, dist) in space {
        let (start, end) = dist.range();
        let u = if history.len() < startup.max(1) {
            rng.random_range(start..end)
        } else {
            let range =
                tpe::range(start, end).map_err(|e| anyhow::anyhow!("space.{key}: {e:?}"))?;
            let estimator = match dist {
                Dist::Choice(_) => tpe::histogram_estimator(),
                _ => tpe::parzen_estimator(),
            };
            let mut optimizer = tpe::TpeOptimizerBuilder::new()
                .gamma(GAMMA)
                .build(estimator, range)
                .map_err(|e| anyhow::anyhow!("space.{key}: {e}"))?;
            for obs in history {
                // TPE minimises: the loss is the negated value; pruned and failed trials
                // rank below every complete one.
                let loss = obs.value.map_or(f64::INFINITY, |v| -v);
                // A parameter added to the space after a trial ran is unknown for it (NaN
                // is the crate's "not used in this trial").
                let u = obs
                    .params
                    .get(key)
                    .and_then(|v| dist.coordinate(v))
                    .map_or(f64::NAN, |u| u.min(end.next_down()));
                optimizer
                    .tell(u, loss)
                    .map_err(|e| anyhow::anyhow!("space.{key}: {e:?}"))?;
            }
            match optimizer.ask(&mut rng) {
                Ok(u) => u,
                Err(never) => match never {},
            }
        };
        params.insert(key.clone(), dist.value_at(u));
    }
    Ok(params)
}

/// `key=value` overrides for `Config::with_overrides` (a comma key sets each field).
pub fn assignments(params: &Params) -> Vec<String> {
    params
        .iter()
        .flat_map(|(keys, v)| {
            let v = serde_json::to_string(v).unwrap_or_default();
            keys.split(',')
                .map(move |k| format!("{}={v}", k.trim()))
                .collect::<Vec<_>>()
        })
        .collect()
}

/// `key=value key=value`, compact, for tables.
pub fn describe(params: &Params) -> String {
    params
        .iter()
        .map(|(k, v)| match v.as_f64() {
            Some(f) if v.is_f64() => format!("{k}={f:.4e}"),
            _ => format!("{k}={}", serde_json::to_string(v).unwrap_or_default()),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn space() -> Space {
        serde_json::from_value(json!({
            "lr": {"log": [1e-4, 1e-1]},
            "gamma": {"uniform": [0.9, 0.999]},
            "hidden": {"int": [8, 64]},
            "shape": {"choice": [[16], [32, 32]]}
        }))
        .unwrap()
    }

    #[test]
    fn proposals_stay_in_their_ranges_and_repeat() {
        let space = space();
        for trial in 0..50 {
            let p = propose(&space, &[], 7, trial, 10).unwrap();
            let lr = p["lr"].as_f64().unwrap();
            assert!((1e-4..=1e-1).contains(&lr), "{lr}");
            let g = p["gamma"].as_f64().unwrap();
            assert!((0.9..=0.999).contains(&g));
            let h = p["hidden"].as_i64().unwrap();
            assert!((8..=64).contains(&h));
            assert!(p["shape"] == json!([16]) || p["shape"] == json!([32, 32]));
            assert_eq!(p, propose(&space, &[], 7, trial, 10).unwrap());
        }
        assert_ne!(
            propose(&space, &[], 7, 0, 10).unwrap(),
            propose(&space, &[], 7, 1, 10).unwrap()
        );
    }

    /// TPE has to find the better half of a one-dimensional problem: the value peaks at
    /// lr = 1e-2, and after 20 random trials the TPE proposals should cluster near it.
    #[test]
    fn tpe_moves_towards_the_optimum() {
        let space: Space = serde_json::from_value(json!({"lr": {"log": [1e-5, 1.0]}})).unwrap();
        let objective = |p: &Params| -(p["lr"].as_f64().unwrap().log10() + 2.0).powi(2);
        let mut trials: Vec<(Params, f64)> = Vec::new();
        for t in 0..60 {
            let history: Vec<Observation> = trials
                .iter()
                .map(|(p, v)| Observation {
                    params: p,
                    value: Some(*v),
                })
                .collect();
            let p = propose(&space, &history, 3, t, 20).unwrap();
            let v = objective(&p);
            trials.push((p, v));
        }
        let mean_distance = |ts: &[(Params, f64)]| {
            ts.iter().map(|(_, v)| (-v).sqrt()).sum::<f64>() / ts.len() as f64
        };
        let random = mean_distance(&trials[..20]);
        let guided = mean_distance(&trials[40..]);
        assert!(
            guided < 0.5 * random,
            "random {random:.3} vs TPE {guided:.3} decades from the optimum"
        );
    }

    #[test]
    fn bad_spaces_are_refused() {
        for bad in [
            json!({"log": [0.0, 1.0]}),
            json!({"uniform": [1.0, 1.0]}),
            json!({"int": [3, 2]}),
            json!({"choice": []}),
        ] {
            let d: Dist = serde_json::from_value(bad).unwrap();
            assert!(d.validate("k").is_err());
        }
        assert!(serde_json::from_value::<Dist>(json!({"normal": [0, 1]})).is_err());
    }

    #[test]
    fn comma_keys_set_every_field() {
        let mut p = Params::new();
        p.insert("policy.hidden,value.hidden".into(), json!([64]));
        assert_eq!(
            assignments(&p),
            vec!["policy.hidden=[64]", "value.hidden=[64]"]
        );
    }
}
