//! The policy's action distribution: what its network's outputs mean, and everything that
//! follows from it — sampling, the greedy action, ln π and the entropy on the host (the
//! episode algorithms' output gradients, the rollouts' stored ln π_old) and in the graph
//! (the minibatch updates).
//!
//! - **Categorical** (discrete actions): the outputs are logits; π = softmax. The host-side
//!   functions are in `algo/mod.rs` (`sample_action`, `log_softmax_host`, …).
//! - **Gaussian** (a box of d continuous components; Sutton & Barto §13.7): the outputs are
//!   the mean μ(s) (d values), followed by log σ(s) (d more) when `log_std.state_dependent`;
//!   otherwise log σ is a learned vector of the policy independent of the state. log σ is
//!   clamped to `[log_std.min, log_std.max]` (no gradient beyond). A sample is
//!   u = μ + σ·ε, ε ~ N(0, 1) (Box–Muller on two uniform draws of the run's action stream
//!   per component), and ln π(u|s) = Σ_j −½ z_j² − log σ_j − ½ ln 2π with z = (u − μ)/σ.
//!   Without a squash the env gets u clipped to the box, and ln π is of the unclipped u
//!   (the usual convention: SB3, CleanRL). With `"squash": "tanh"` the env gets
//!   low + (tanh(u) + 1)·(high − low)/2, and ln π gains −Σ_j ln(1 − tanh(u_j)² + 10⁻⁶)
//!   (SB3's change-of-variables correction; it does not depend on the parameters, so it
//!   changes no gradient). The greedy action is the mean, mapped the same way. The
//!   entropy is the Gaussian's, Σ_j log σ_j + ½(1 + ln 2π) (before any squash, which has no
//!   closed form).

use crate::config::{NetworkConfig, Squash};
use crate::env::{Action, ActionSpace};
use crate::rng::PgrlRng;
use anyhow::{Result, bail};
use burn::tensor::Tensor;
use rand::RngExt;

/// ½ ln 2π.
pub const HALF_LN_2PI: f32 = 0.918_938_5;
/// SB3's ε in the tanh correction ln(1 − tanh² + ε).
const SQUASH_EPSILON: f32 = 1e-6;

/// The logit a masked action gets: its probability is exactly 0 (the exponential
/// underflows), ln π and the entropy stay finite (0 · ln 0 is taken as 0 · −10⁸), and no
/// gradient reaches the network's output for it (sb3-contrib's MaskableCategorical uses the
/// same value).
pub const MASKED_LOGIT: f32 = -1e8;

/// Sets the logits of the actions `mask` does not allow to [`MASKED_LOGIT`].
pub fn mask_logits(row: &mut [f32], mask: &[bool]) {
    for (logit, &allowed) in row.iter_mut().zip(mask) {
        if !allowed {
            *logit = MASKED_LOGIT;
        }
    }
}

/// What the policy network's outputs mean.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyHead {
    /// Logits of `actions` discrete actions.
    Categorical {
        actions: usize,
    },
    /// A product of independent categoricals, one per component of a `MultiDiscrete`
    /// space: the logits of component k's `nvec[k]` actions, the components one after the
    /// other. ln π and the entropy are sums over the components.
    MultiCategorical {
        nvec: Vec<usize>,
    },
    Gaussian(Gaussian),
}

/// A Gaussian policy over a box of `dim` components.
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    pub dim: usize,
    /// log σ is the network's second head (else a learned vector).
    pub state_dependent: bool,
    /// The initial log σ.
    pub log_std_init: f32,
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub squash: bool,
    /// The box's bounds (float32, as Gymnasium's spaces hold them).
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

/// One sampled action: what the env gets, and what the update needs of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    pub action: Action,
    /// The Gaussian's sample u (before clipping or squashing; empty for a categorical).
    pub raw: Vec<f32>,
    /// ln π of the sample.
    pub log_prob: f32,
}

impl PolicyHead {
    /// The head of `policy` (a config's policy network) on an env with `space`; a
    /// distribution that does not fit the space is refused in one line naming the key.
    pub fn new(policy: &NetworkConfig, space: &ActionSpace) -> Result<Self> {
        match (policy.is_gaussian(), space) {
            (false, ActionSpace::Discrete(n)) => Ok(PolicyHead::Categorical { actions: *n }),
            (false, ActionSpace::Box { .. }) => bail!(
                "policy.distribution: the env's actions are {}; give \"distribution\": \"gaussian\"",
                space.describe()
            ),
            (true, ActionSpace::Discrete(n)) => bail!(
                "policy.distribution: \"gaussian\" needs continuous actions, and the env has {n} discrete ones"
            ),
            (false, ActionSpace::MultiDiscrete(nvec)) => {
                if let Some(k) = nvec.iter().position(|&n| n == 0) {
                    bail!(
                        "the env's MultiDiscrete action space {nvec:?} has a component ({k}) with no action"
                    );
                }
                Ok(PolicyHead::MultiCategorical { nvec: nvec.clone() })
            }
            (true, ActionSpace::MultiDiscrete(nvec)) => bail!(
                "policy.distribution: \"gaussian\" needs continuous actions, and the env has multi-discrete ones {nvec:?}"
            ),
            (true, ActionSpace::Box { low, high }) => {
                let log_std = policy.log_std.unwrap_or_default();
                let squash = policy.squash == Some(Squash::Tanh);
                if low.is_empty() {
                    bail!("policy.distribution: the env's action box has no component");
                }
                if squash
                    && let Some(j) =
                        (0..low.len()).find(|&j| !(low[j].is_finite() && high[j].is_finite()))
                {
                    bail!(
                        "policy.squash: \"tanh\" needs finite action bounds, and component {j} of the env's box is [{}, {}]",
                        low[j],
                        high[j]
                    );
                }
                Ok(PolicyHead::Gaussian(Gaussian {
                    dim: low.len(),
                    state_dependent: log_std.state_dependent,
                    log_std_init: log_std.init as f32,
                    log_std_min: log_std.min as f32,
                    log_std_max: log_std.max as f32,
                    squash,
                    low: low.clone(),
                    high: high.clone(),
                }))
            }
        }
    }

    /// Width of the policy network's output layer.
    pub fn outputs(&self) -> usize {
        match self {
            PolicyHead::Categorical { actions } => *actions,
            PolicyHead::MultiCategorical { nvec } => nvec.iter().sum(),
            PolicyHead::Gaussian(g) if g.state_dependent => 2 * g.dim,
            PolicyHead::Gaussian(g) => g.dim,
        }
    }

    /// The length of the state-independent log σ vector the policy learns, if it has one.
    pub fn log_std_param(&self) -> Option<usize> {
        match self {
            PolicyHead::Gaussian(g) if !g.state_dependent => Some(g.dim),
            _ => None,
        }
    }

    pub fn gaussian(&self) -> Option<&Gaussian> {
        match self {
            PolicyHead::Gaussian(g) => Some(g),
            _ => None,
        }
    }

    /// The sizes of a categorical head's components, whose logits follow one another:
    /// `[actions]`, or `nvec` (empty for a Gaussian).
    pub fn components(&self) -> Vec<usize> {
        match self {
            PolicyHead::Categorical { actions } => vec![*actions],
            PolicyHead::MultiCategorical { nvec } => nvec.clone(),
            PolicyHead::Gaussian(_) => Vec::new(),
        }
    }

    /// How many numbers one action is in a batch: 1 (a discrete action), K (a
    /// multi-discrete one) or d (a Gaussian's sample).
    pub fn action_width(&self) -> usize {
        match self {
            PolicyHead::Categorical { .. } => 1,
            PolicyHead::MultiCategorical { nvec } => nvec.len(),
            PolicyHead::Gaussian(g) => g.dim,
        }
    }

    /// Draws an action from one state's outputs `row` (and the run's log σ vector, where the
    /// policy has one), with ln π of it; non-finite outputs (a diverged network) are an
    /// error.
    pub fn sample(&self, row: &[f32], log_std: &[f32], rng: &mut PgrlRng) -> Result<Sampled> {
        match self {
            PolicyHead::Categorical { .. } => {
                let a = sample_action(row, rng)?;
                Ok(Sampled {
                    action: Action::Discrete(a),
                    raw: Vec::new(),
                    log_prob: log_softmax_at(row, a),
                })
            }
            PolicyHead::MultiCategorical { nvec } => {
                let (mut action, mut log_prob, mut at) =
                    (Vec::with_capacity(nvec.len()), 0.0f32, 0);
                for &n in nvec {
                    let logits = &row[at..at + n];
                    let a = sample_action(logits, rng)?;
                    log_prob += log_softmax_at(logits, a);
                    action.push(a);
                    at += n;
                }
                Ok(Sampled {
                    action: Action::MultiDiscrete(action),
                    raw: Vec::new(),
                    log_prob,
                })
            }
            PolicyHead::Gaussian(g) => g.sample(row, log_std, rng),
        }
    }

    /// The mean entropy of the distributions of `rows` (several states' outputs, one after
    /// the other), and a Gaussian's mean σ (the diagnostics' `entropy` and `action_std`).
    pub fn spread(&self, rows: &[f32], log_std: &[f32]) -> (f64, Option<f64>) {
        let width = self.outputs();
        let n = (rows.len() / width).max(1) as f64;
        let (mut entropy, mut std) = (0.0, 0.0);
        for row in rows.chunks_exact(width) {
            match self {
                PolicyHead::Categorical { .. } | PolicyHead::MultiCategorical { .. } => {
                    let mut at = 0;
                    for n in self.components() {
                        let mut lp = Vec::with_capacity(n);
                        log_softmax_host(&row[at..at + n], &mut lp);
                        entropy -= lp.iter().map(|&l| f64::from(l.exp() * l)).sum::<f64>();
                        at += n;
                    }
                }
                PolicyHead::Gaussian(g) => {
                    entropy += f64::from(g.entropy(&g.log_std_of(row, log_std)));
                    std += g.mean_std(row, log_std);
                }
            }
        }
        let std = matches!(self, PolicyHead::Gaussian(_)).then_some(std / n);
        (entropy / n, std)
    }

    /// The greedy action of one state's outputs: the arg-max, or the Gaussian's mean.
    pub fn greedy(&self, row: &[f32]) -> Action {
        match self {
            PolicyHead::Categorical { .. } => Action::Discrete(greedy_action(row)),
            PolicyHead::MultiCategorical { nvec } => {
                let mut at = 0;
                Action::MultiDiscrete(
                    nvec.iter()
                        .map(|&n| {
                            at += n;
                            greedy_action(&row[at - n..at])
                        })
                        .collect(),
                )
            }
            PolicyHead::Gaussian(g) => Action::Box(g.env_action(&row[..g.dim])),
        }
    }
}

/// A standard normal draw from two uniform draws (Box–Muller's cosine branch, in f64).
pub fn standard_normal(rng: &mut PgrlRng) -> f64 {
    let u1: f64 = rng.random();
    let u2: f64 = rng.random();
    (-2.0 * (1.0 - u1).ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Gaussian {
    /// log σ of one state (clamped): from the row's second head, or the run's vector.
    pub fn log_std_of(&self, row: &[f32], param: &[f32]) -> Vec<f32> {
        let raw = if self.state_dependent {
            &row[self.dim..2 * self.dim]
        } else {
            param
        };
        raw.iter()
            .map(|&l| l.clamp(self.log_std_min, self.log_std_max))
            .collect()
    }

    fn sample(&self, row: &[f32], param: &[f32], rng: &mut PgrlRng) -> Result<Sampled> {
        let log_std = self.log_std_of(row, param);
        let mean = &row[..self.dim];
        if mean.iter().chain(&log_std).any(|v| !v.is_finite()) {
            bail!(
                "the policy produced a non-finite mean or log σ ({mean:?}, {log_std:?}; learning rate too high?)"
            );
        }
        let raw: Vec<f32> = mean
            .iter()
            .zip(&log_std)
            .map(|(&m, &l)| m + l.exp() * standard_normal(rng) as f32)
            .collect();
        let log_prob = self.log_prob(mean, &log_std, &raw);
        Ok(Sampled {
            action: Action::Box(self.env_action(&raw)),
            raw,
            log_prob,
        })
    }

    /// ln π(u|s), f32, in the order of [`gaussian_log_prob`]'s graph (plus the tanh
    /// correction, where squashed).
    pub fn log_prob(&self, mean: &[f32], log_std: &[f32], raw: &[f32]) -> f32 {
        let mut lp = 0.0f32;
        for j in 0..self.dim {
            let z = (raw[j] - mean[j]) / log_std[j].exp();
            lp += (z * z) * -0.5 - log_std[j] - HALF_LN_2PI;
        }
        if self.squash {
            lp += squash_correction(raw);
        }
        lp
    }

    /// The env's action for a sample (or the mean): clipped to the box, or squashed onto it.
    pub fn env_action(&self, raw: &[f32]) -> Vec<f32> {
        raw.iter()
            .enumerate()
            .map(|(j, &u)| {
                let (lo, hi) = (self.low[j], self.high[j]);
                if self.squash {
                    squash_onto(u, lo, hi)
                } else {
                    u.clamp(lo, hi)
                }
            })
            .collect()
    }

    /// The gradient with respect to one state's outputs (μ, and log σ where it is a head) and
    /// to its log σ (before the clamp), of q·ln π(u|s) − β·H(π(·|s)): ∂ln π/∂μ_j = z_j/σ_j,
    /// ∂ln π/∂log σ_j = z_j² − 1, ∂H/∂log σ_j = 1, zero where the clamp is active. Returns
    /// (∂/∂μ, ∂/∂log σ, H, ln π). It replays, in f32 and in the same order, the operations of
    /// Burn's autodiff backward through [`gaussian_log_prob`] and [`gaussian_entropy`]
    /// (z = (u − μ)/D with D = e^{log σ}; the square's two branches; the division's
    /// g·(1/D) and g·(−(u − μ)/(D·D)); the exponential's g·D; the contributions to log σ
    /// summed last-first, as Burn's `Gradients::register` adds them), so the result is the
    /// one Burn computes bit for bit (tested).
    pub fn gradients(
        &self,
        row: &[f32],
        param: &[f32],
        raw: &[f32],
        q: f32,
        beta: f32,
    ) -> (Vec<f32>, Vec<f32>, f32, f32) {
        let log_std = self.log_std_of(row, param);
        let unclamped = if self.state_dependent {
            &row[self.dim..2 * self.dim]
        } else {
            param
        };
        let mean = &row[..self.dim];
        let (mut g_mean, mut g_log_std) =
            (Vec::with_capacity(self.dim), Vec::with_capacity(self.dim));
        for j in 0..self.dim {
            let d = log_std[j].exp();
            let n = raw[j] - mean[j];
            let z = n / d;
            let g_square = q * -0.5;
            let g_z = g_square * z + g_square * z;
            let g_n = g_z * (1.0 / d);
            let g_d = g_z * (-n / (d * d));
            g_mean.push(-g_n);
            let inside = (self.log_std_min..=self.log_std_max).contains(&unclamped[j]);
            g_log_std.push(if inside { g_d * d + (-q + -beta) } else { 0.0 });
        }
        let entropy = self.entropy(&log_std);
        (
            g_mean,
            g_log_std,
            entropy,
            self.log_prob(mean, &log_std, raw),
        )
    }

    /// The mean σ over the components of one state's distribution (the `action_std`
    /// diagnostic).
    pub fn mean_std(&self, row: &[f32], param: &[f32]) -> f64 {
        let log_std = self.log_std_of(row, param);
        log_std.iter().map(|&l| f64::from(l).exp()).sum::<f64>() / self.dim as f64
    }

    /// H = Σ_j log σ_j + ½(1 + ln 2π).
    pub fn entropy(&self, log_std: &[f32]) -> f32 {
        log_std
            .iter()
            .fold(0.0f32, |h, &l| h + (l + (0.5 + HALF_LN_2PI)))
    }
}

/// u squashed onto [lo, hi]: lo + (tanh u + 1)/2 · (hi − lo) in f32, or, where hi − lo
/// overflows f32 (bounds such as −1e38 and 3e38), in f64 and kept inside the box.
fn squash_onto(u: f32, lo: f32, hi: f32) -> f32 {
    let span = hi - lo;
    if span.is_finite() {
        return lo + (u.tanh() + 1.0) * 0.5 * span;
    }
    let (lo, hi) = (f64::from(lo), f64::from(hi));
    (lo + (f64::from(u.tanh()) + 1.0) * 0.5 * (hi - lo)).clamp(lo, hi) as f32
}

/// −Σ_j ln(1 − tanh(u_j)² + 10⁻⁶), the change of variables of a tanh-squashed sample u.
pub fn squash_correction(raw: &[f32]) -> f32 {
    -raw.iter()
        .map(|&u| {
            let t = u.tanh();
            (1.0 - t * t + SQUASH_EPSILON).ln()
        })
        .sum::<f32>()
}

/// ln π(u|s) of every row, `[R, B]`, in the graph: `mean` and `raw` `[R, B, d]`, `log_std`
/// (clamped) `[R, B, d]` or `[R, 1, d]`; plus, for a squashed policy, each row's tanh
/// correction `[R, B]` ([`squash_correction`] on the host: it depends on no parameter, and
/// Burn's CPU devices compute tanh differently, ndarray through f64).
pub fn gaussian_log_prob(
    mean: Tensor<3>,
    log_std: Tensor<3>,
    raw: Tensor<3>,
    squash_correction: Option<Tensor<2>>,
) -> Tensor<2> {
    let [r, b, _] = raw.dims();
    let z = (raw - mean) / log_std.clone().exp();
    let terms = (z.clone() * z).mul_scalar(-0.5) - log_std;
    let lp = terms.add_scalar(-HALF_LN_2PI).sum_dim(2).reshape([r, b]);
    match squash_correction {
        Some(correction) => lp + correction,
        None => lp,
    }
}

/// H(π(·|s)) of every row, `[R, B]`, from log σ `[R, B, d]` or `[R, 1, d]` (broadcast to
/// `rows` rows).
pub fn gaussian_entropy(log_std: Tensor<3>, rows: usize) -> Tensor<2> {
    let [r, b, _] = log_std.dims();
    let h = log_std
        .add_scalar(0.5 + HALF_LN_2PI)
        .sum_dim(2)
        .reshape([r, b]);
    if b == rows { h } else { h.repeat_dim(1, rows) }
}

/// log π(·|s) of every row, `[R, B, W]`, from the logits `[R, B, W]` of components of sizes
/// `components` one after the other (one log-softmax per component).
pub fn categorical_log_probs(logits: Tensor<3>, components: &[usize]) -> Tensor<3> {
    if components.len() == 1 {
        return burn::tensor::activation::log_softmax(logits, 2);
    }
    let mut at = 0;
    let parts = components
        .iter()
        .map(|&n| {
            at += n;
            burn::tensor::activation::log_softmax(logits.clone().narrow(2, at - n, n), 2)
        })
        .collect();
    Tensor::cat(parts, 2)
}

// The categorical distribution: host-side maths in Burn's f32 order.

/// Total entropy Σ_rows H(π(·|s)) of a batch of log-probabilities `[rows, actions]` (the
/// loss graph's form, the reference for [`entropy_upstream`]).
pub fn entropy(log_probs: Tensor<2>) -> Tensor<1> {
    (log_probs.clone().exp() * log_probs).sum().neg()
}

/// log π(·|s) of one row of logits, with the f32 operations of Burn's log-softmax in its
/// order (`x − max`, `exp`, row sum in index order, `log`, subtraction).
pub fn log_softmax_host(logits: &[f32], out: &mut Vec<f32>) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let total = logits.iter().fold(0.0f32, |acc, &l| acc + (l - max).exp());
    let log_total = total.ln();
    out.extend(logits.iter().map(|&l| (l - max) - log_total));
}

/// log π(a|s) of one row of logits: element `a` of [`log_softmax_host`], with the same f32
/// operations (and so the same bits), without the row.
pub fn log_softmax_at(logits: &[f32], a: usize) -> f32 {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let total = logits.iter().fold(0.0f32, |acc, &l| acc + (l - max).exp());
    (logits[a] - max) - total.ln()
}

/// Adds to `upstream` (the gradient of the loss with respect to one row of log-probabilities
/// `log_probs`) the gradient of the entropy bonus −β·H(π), H = −Σ_i π_i ln π_i, and returns
/// H. It replays the f32 backward of [`entropy`]'s graph (`exp(lp)·lp`, summed, negated,
/// scaled by β, subtracted) in Burn's order: the product's two branches first — β·e_i, then
/// (β·lp_i)·e_i from the `exp` — then the policy-gradient term already in `upstream`:
/// ∂(−βH)/∂lp_i = β·e_i + β·lp_i·e_i, i.e. ∂/∂z_i = β π_i (ln π_i + H) after the softmax.
pub fn entropy_upstream(log_probs: &[f32], beta: f32, upstream: &mut [f32]) -> f32 {
    let mut h = 0.0f32;
    for (u, &lp) in upstream.iter_mut().zip(log_probs) {
        let e = lp.exp();
        *u += beta * e + (beta * lp) * e;
        h += e * lp;
    }
    -h
}

/// The gradient with respect to one row of logits of a loss that depends on them only
/// through `log_softmax(logits)`, given the loss's gradient `upstream` with respect to those
/// log-probabilities. It replays, on the host and in the same order, the f32 operations of
/// Burn's autodiff backward through its log-softmax (`x − max`, `exp`, row sum, `log`,
/// subtraction), so the result is the one Burn computes bit for bit:
/// g_i = u_i + ((−Σ_j u_j) · (1/Σ_j e_j)) · e_i with e_j = exp(x_j − max x).
/// Both sums run in index order, as both Burn CPU devices reduce rows this short (flex's
/// SIMD row sum only splits rows of at least one vector width, 8 on AVX2); every pgrl env
/// has at most 4 actions.
pub fn log_softmax_backward(logits: &[f32], upstream: &[f32], out: &mut Vec<f32>) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exps = logits.iter().map(|&l| (l - max).exp());
    let total = exps.clone().fold(0.0f32, |acc, e| acc + e);
    let upstream_total = upstream.iter().fold(0.0f32, |acc, &u| acc + -u);
    let through_normaliser = upstream_total * (1.0 / total);
    out.extend(
        upstream
            .iter()
            .zip(exps)
            .map(|(&u, e)| u + through_normaliser * e),
    );
}

/// Softmax of one row of logits, on the host in float64 (no extra tensor ops).
pub fn softmax_host(logits: &[f32]) -> Vec<f64> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let exps: Vec<f64> = logits.iter().map(|&l| (l as f64 - max).exp()).collect();
    let total: f64 = exps.iter().sum();
    exps.into_iter().map(|e| e / total).collect()
}

/// Draws an action from `logits` (softmax) with one uniform draw from `rng`; non-finite
/// logits (a diverged network) are an error.
pub fn sample_action(logits: &[f32], rng: &mut PgrlRng) -> Result<usize> {
    if logits.iter().any(|l| !l.is_finite()) {
        bail!("the policy produced non-finite logits {logits:?} (learning rate too high?)");
    }
    let probs = softmax_host(logits);
    let u: f64 = rng.random();
    let mut cumulative = 0.0;
    for (a, p) in probs.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return Ok(a);
        }
    }
    // Rounding left the cumulative sum a hair below 1: take the last possible action.
    Ok(probs.iter().rposition(|&p| p > 0.0).unwrap_or(0))
}

/// The arg-max action (ties to the lowest index).
pub fn greedy_action(logits: &[f32]) -> usize {
    let mut best = 0;
    for (a, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = a;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bounds whose span overflows f32 (Box(−1e38, 3e38)) squash to finite actions in the
    /// box (hi − lo was inf, and the env got inf); ordinary bounds keep their f32 result.
    #[test]
    fn squashing_onto_extreme_finite_bounds_stays_finite() {
        for u in [-30.0f32, -1.0, 0.0, 0.5, 30.0] {
            let a = squash_onto(u, -1e38, 3e38);
            assert!(a.is_finite() && (-1e38..=3e38).contains(&a), "{u}: {a}");
            let a = squash_onto(u, -f32::MAX, f32::MAX);
            assert!(a.is_finite(), "{u}: {a}");
            assert_eq!(
                squash_onto(u, -2.0, 1.0),
                -2.0 + (u.tanh() + 1.0) * 0.5 * 3.0
            );
        }
    }

    fn head(squash: bool, state_dependent: bool) -> Gaussian {
        Gaussian {
            dim: 2,
            state_dependent,
            log_std_init: 0.0,
            log_std_min: -5.0,
            log_std_max: 1.0,
            squash,
            low: vec![-2.0, -1.0],
            high: vec![2.0, 1.0],
        }
    }

    /// The samples of a unit Gaussian have mean 0 and variance 1 (to sampling error), and
    /// ln π is the density's logarithm.
    #[test]
    fn samples_follow_the_gaussian_and_log_prob_is_its_density() {
        let g = head(false, false);
        let mut rng = crate::rng::stream(3, 1);
        let (n, mut sum, mut sq) = (20_000, [0.0f64; 2], [0.0f64; 2]);
        for _ in 0..n {
            let s = g
                .sample(&[0.5, -0.25], &[0.0, (0.5f32).ln()], &mut rng)
                .unwrap();
            for j in 0..2 {
                sum[j] += f64::from(s.raw[j]);
                sq[j] += f64::from(s.raw[j]).powi(2);
            }
            let Action::Box(a) = &s.action else { panic!() };
            assert!(a[0].abs() <= 2.0 && a[1].abs() <= 1.0);
            let density: f64 = [(0.5, 1.0), (-0.25, 0.5)]
                .iter()
                .zip(&s.raw)
                .map(|(&(m, sd), &u): (&(f64, f64), &f32)| {
                    let z = (f64::from(u) - m) / sd;
                    (-0.5 * z * z).exp() / (sd * (std::f64::consts::TAU).sqrt())
                })
                .product();
            assert!((f64::from(s.log_prob) - density.ln()).abs() < 1e-4);
        }
        let mean = [sum[0] / n as f64, sum[1] / n as f64];
        let var = [
            sq[0] / n as f64 - mean[0].powi(2),
            sq[1] / n as f64 - mean[1].powi(2),
        ];
        assert!(
            (mean[0] - 0.5).abs() < 0.03 && (mean[1] + 0.25).abs() < 0.015,
            "{mean:?}"
        );
        assert!(
            (var[0] - 1.0).abs() < 0.05 && (var[1] - 0.25).abs() < 0.0125,
            "{var:?}"
        );
    }

    /// The squashed action lies in the box, maps the mean 0 to the box's centre, and the
    /// correction makes ln π the density of the squashed action (checked by finite
    /// differences of the map).
    #[test]
    fn the_tanh_squash_maps_onto_the_box_with_the_change_of_variables() {
        let g = head(true, false);
        assert_eq!(g.env_action(&[0.0, 0.0]), vec![0.0, 0.0]);
        let a = g.env_action(&[30.0, -30.0]);
        assert_eq!(a, vec![2.0, -1.0]);
        let u = [0.3f32, -0.7];
        let lp = g.log_prob(&[0.0, 0.0], &[0.0, 0.0], &u);
        let plain = head(false, false).log_prob(&[0.0, 0.0], &[0.0, 0.0], &u);
        let jac: f32 = u.iter().map(|x| 1.0 - x.tanh().powi(2)).product();
        assert!((lp - (plain - jac.ln())).abs() < 1e-5);
    }

    /// The host-side gradients, ln π and H equal Burn's autodiff through the graph forms bit
    /// for bit (on both CPU devices).
    #[test]
    fn host_gradients_equal_the_graphs() {
        use crate::device::DeviceKind;
        let mut rng = crate::rng::stream(9, 4);
        let mut draw = |lo: f32, hi: f32| rng.random_range(lo..hi);
        // A fixed case (its second log σ clamped at the bound 1), then random ones, some
        // with log σ beyond the bounds [−5, 1].
        let mut cases = vec![(
            [0.2f32, -0.4, -0.3, 1.5],
            [-0.3f32, 0.7],
            [0.9f32, -1.1],
            -1.7f32,
            0.05f32,
        )];
        for _ in 0..40 {
            cases.push((
                [
                    draw(-2.0, 2.0),
                    draw(-2.0, 2.0),
                    draw(-6.0, 1.5),
                    draw(-6.0, 1.5),
                ],
                [draw(-6.0, 1.5), draw(-6.0, 1.5)],
                [draw(-3.0, 3.0), draw(-3.0, 3.0)],
                draw(-3.0, 3.0),
                draw(0.0, 0.1),
            ));
        }
        for (state_dependent, kind) in [false, true]
            .into_iter()
            .flat_map(|s| [(s, DeviceKind::Ndarray), (s, DeviceKind::Flex)])
        {
            let g = head(true, state_dependent);
            let device = kind.device().autodiff();
            for (i, (full_row, param, raw, q, beta)) in cases.iter().enumerate() {
                let row = if state_dependent {
                    &full_row[..]
                } else {
                    &full_row[..2]
                };
                let (g_mean, g_ls, h, lp) = g.gradients(row, param, raw, *q, *beta);

                let out = Tensor::<1>::from_floats(row, &device).require_grad();
                let p = Tensor::<1>::from_floats(&param[..], &device).require_grad();
                let mean = out.clone().narrow(0, 0, 2).reshape([1, 1, 2]);
                let ls_raw = if state_dependent {
                    out.clone().narrow(0, 2, 2).reshape([1, 1, 2])
                } else {
                    p.clone().reshape([1, 1, 2])
                };
                let ls = ls_raw.clamp(g.log_std_min, g.log_std_max);
                let u = Tensor::<1>::from_floats(&raw[..], &device).reshape([1, 1, 2]);
                let correction =
                    Tensor::<1>::from_floats([squash_correction(raw)], &device).reshape([1, 1]);
                let graph_lp = gaussian_log_prob(mean, ls.clone(), u, Some(correction));
                let graph_h = gaussian_entropy(ls, 1);
                let loss =
                    (graph_lp.clone().mul_scalar(*q) - graph_h.clone().mul_scalar(*beta)).sum();
                let grads = loss.backward();
                let go = crate::algo::to_host(out.grad(&grads).unwrap());
                let g_param = if state_dependent {
                    go[2..4].to_vec()
                } else {
                    crate::algo::to_host(p.grad(&grads).unwrap())
                };
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                let what = format!("case {i}, {kind:?}, state-dependent {state_dependent}");
                assert_eq!(bits(&g_mean), bits(&go[..2]), "{what}: {g_mean:?} {go:?}");
                assert_eq!(bits(&g_ls), bits(&g_param), "{what}: {g_ls:?} {g_param:?}");
                assert_eq!(
                    lp.to_bits(),
                    crate::algo::to_host(graph_lp)[0].to_bits(),
                    "{what}"
                );
                assert_eq!(
                    h.to_bits(),
                    crate::algo::to_host(graph_h)[0].to_bits(),
                    "{what}"
                );
                if i == 0 && state_dependent {
                    assert_eq!(g_ls[1], 0.0, "the clamp stops the gradient");
                }
            }
        }
    }

    /// A categorical sample's ln π is the log-softmax row's element, bit for bit.
    #[test]
    fn a_categorical_log_prob_is_the_log_softmax_element() {
        let mut rng = crate::rng::stream(2, 8);
        for n in 1..6 {
            for _ in 0..50 {
                let row: Vec<f32> = (0..n).map(|_| rng.random_range(-20.0..20.0)).collect();
                let mut all = Vec::new();
                crate::algo::log_softmax_host(&row, &mut all);
                for (a, lp) in all.iter().enumerate() {
                    assert_eq!(crate::algo::log_softmax_at(&row, a).to_bits(), lp.to_bits());
                }
            }
        }
    }

    /// ln π and H of the distribution a mask leaves, computed directly in f64: the
    /// softmax over the allowed logits alone.
    fn restricted(row: &[f32], mask: &[bool]) -> (Vec<f64>, f64) {
        let max = row
            .iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .map(|(&l, _)| f64::from(l))
            .fold(f64::NEG_INFINITY, f64::max);
        let total: f64 = row
            .iter()
            .zip(mask)
            .filter(|(_, m)| **m)
            .map(|(&l, _)| (f64::from(l) - max).exp())
            .sum();
        let lp: Vec<f64> = row
            .iter()
            .zip(mask)
            .map(|(&l, &m)| {
                if m {
                    f64::from(l) - max - total.ln()
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect();
        let h = -lp
            .iter()
            .filter(|l| l.is_finite())
            .map(|&l| l.exp() * l)
            .sum::<f64>();
        (lp, h)
    }

    /// A masked action is never sampled nor greedy; ln π and the entropy are those of the
    /// softmax over the allowed actions alone, for one categorical and for a product of
    /// them (sums over the components).
    #[test]
    fn masked_actions_get_zero_probability() {
        let row = [0.3f32, -1.2, 2.0, 0.5, 1.0, -0.4, 0.1];
        let mask = [true, false, false, true, false, true, true];
        let mut masked = row;
        mask_logits(&mut masked, &mask);
        let single = PolicyHead::Categorical { actions: 4 };
        let (lp, h) = restricted(&row[..4], &mask[..4]);
        let mut rng = crate::rng::stream(5, 1);
        let mut counts = [0usize; 4];
        for _ in 0..20_000 {
            let s = single.sample(&masked[..4], &[], &mut rng).unwrap();
            let Action::Discrete(a) = s.action else {
                panic!()
            };
            counts[a] += 1;
            assert!((f64::from(s.log_prob) - lp[a]).abs() < 1e-6, "{a}");
        }
        assert_eq!((counts[1], counts[2]), (0, 0), "{counts:?}");
        let p0 = counts[0] as f64 / 20_000.0;
        assert!((p0 - lp[0].exp()).abs() < 0.015, "{p0} vs {}", lp[0].exp());
        assert_eq!(single.greedy(&masked[..4]), Action::Discrete(3));
        let (entropy, _) = single.spread(&masked[..4], &[]);
        assert!((entropy - h).abs() < 1e-6, "{entropy} vs {h}");

        let multi = PolicyHead::MultiCategorical { nvec: vec![4, 3] };
        let (lp2, h2) = restricted(&row[4..], &mask[4..]);
        for _ in 0..2_000 {
            let s = multi.sample(&masked, &[], &mut rng).unwrap();
            let Action::MultiDiscrete(a) = &s.action else {
                panic!()
            };
            assert!(mask[a[0]] && mask[4 + a[1]], "{a:?}");
            assert!((f64::from(s.log_prob) - (lp[a[0]] + lp2[a[1]])).abs() < 1e-6);
        }
        assert_eq!(multi.greedy(&masked), Action::MultiDiscrete(vec![3, 2]));
        let (entropy, _) = multi.spread(&masked, &[]);
        assert!((entropy - (h + h2)).abs() < 1e-6, "{entropy} vs {}", h + h2);
    }

    /// In the graph (the minibatch updates' form: `mask_fill`, one log-softmax per
    /// component), ln π(a|s) − β·H of masked logits has zero gradient at every masked
    /// logit and the gradient of the restricted distribution at the others (central finite
    /// differences of [`restricted`], in f64), on both CPU devices.
    #[test]
    fn masked_graph_gradients_match_finite_differences() {
        use crate::device::DeviceKind;
        use burn::tensor::{Bool, TensorData};
        let row = [0.3f32, -1.2, 2.0, 0.5, 1.0, -0.4, 0.1];
        let mask = [true, false, true, true, false, true, true];
        let (taken, beta) = ([0usize, 6], 0.05);
        let objective = |x: &[f32]| {
            let (a, ha) = restricted(&x[..4], &mask[..4]);
            let (b, hb) = restricted(&x[4..], &mask[4..]);
            a[taken[0]] + b[taken[1] - 4] + beta * (ha + hb)
        };
        for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
            let device = kind.device().autodiff();
            let x = Tensor::<1>::from_floats(&row[..], &device).require_grad();
            let invalid: Vec<bool> = mask.iter().map(|m| !m).collect();
            let masked = Tensor::<3, Bool>::from_data(TensorData::new(invalid, [1, 1, 7]), &device);
            let logits = x.clone().reshape([1, 1, 7]).mask_fill(masked, MASKED_LOGIT);
            let lp = categorical_log_probs(logits, &[4, 3]);
            let mut onehot = [0.0f32; 7];
            taken.iter().for_each(|&a| onehot[a] = 1.0);
            let one = Tensor::<1>::from_floats(&onehot[..], &device).reshape([1, 1, 7]);
            let h = (lp.clone().exp() * lp.clone()).sum().neg();
            let loss = (lp * one).sum() + h.mul_scalar(beta);
            let grads = loss.backward();
            let g = crate::algo::to_host(x.grad(&grads).unwrap());
            for i in 0..7 {
                if !mask[i] {
                    assert_eq!(g[i], 0.0, "{kind:?}: masked logit {i}");
                    continue;
                }
                let eps = 1e-3f32;
                let (mut up, mut down) = (row, row);
                up[i] += eps;
                down[i] -= eps;
                let fd = (objective(&up) - objective(&down)) / (2.0 * f64::from(eps));
                assert!(
                    (f64::from(g[i]) - fd).abs() < 1e-3,
                    "{kind:?}: logit {i}: graph {} vs finite differences {fd}",
                    g[i]
                );
            }
        }
    }

    #[test]
    fn a_distribution_that_does_not_fit_the_space_is_refused() {
        let mut net: NetworkConfig =
            serde_json::from_value(serde_json::json!({"hidden": [4]})).unwrap();
        let boxed = ActionSpace::uniform_box(1, -2.0, 2.0);
        let err = PolicyHead::new(&net, &boxed).unwrap_err().to_string();
        assert!(err.starts_with("policy.distribution:"), "{err}");
        net.distribution = Some(crate::config::DistributionKind::Gaussian);
        let err = PolicyHead::new(&net, &ActionSpace::Discrete(3))
            .unwrap_err()
            .to_string();
        assert!(err.contains("3 discrete"), "{err}");
        net.squash = Some(Squash::Tanh);
        let open = ActionSpace::uniform_box(1, f32::NEG_INFINITY, f32::INFINITY);
        let err = PolicyHead::new(&net, &open).unwrap_err().to_string();
        assert!(err.starts_with("policy.squash:"), "{err}");
        assert_eq!(PolicyHead::new(&net, &boxed).unwrap().outputs(), 1);
    }
}
