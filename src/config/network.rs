//! The `policy` and `value` sections: a network's shape, activation and initialisation, and
//! the policy's distribution.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// The largest |log σ| a Gaussian policy may start at or be kept within.
pub const MAX_ABS_LOG_STD: f64 = 20.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Activation {
    #[default]
    Relu,
    Tanh,
}

/// Shape of one network (policy or value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// Hidden layer sizes, e.g. `[128]` or `[128, 32]`; `[]` is a linear network: the
    /// linear-in-features softmax policy and linear value of Sutton & Barto §13.1/§9.4,
    /// tabular on a gridworld's one-hot observations.
    pub hidden: Vec<usize>,
    #[serde(default)]
    pub activation: Activation,
    /// Multiplies the output layer's initial weights and bias. 0.01 for the policy gives a
    /// near-uniform initial policy whatever the observations' scale (CleanRL's PPO draws the
    /// policy head with std 0.01 for this reason); Acrobot's velocities (up to 9π) otherwise
    /// start it near-deterministic. 1 (the default) is the plain uniform init.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub output_init_scale: f64,
    /// Added to the output layer's initial bias (after the scale): for the critic, an
    /// initial v̂ near the returns' scale (e.g. −1/(1−γ) on Acrobot), so that δ is not the
    /// reward on every step while the critic catches up.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub output_init_bias: f64,
    /// The policy's action distribution (policy only): a softmax over discrete actions
    /// (the default) or a Gaussian over a box of continuous ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distribution: Option<DistributionKind>,
    /// A Gaussian policy's log σ (policy only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_std: Option<LogStdConfig>,
    /// A Gaussian policy's squashing of its samples into the action box (policy only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub squash: Option<Squash>,
    /// A recurrent cell between the observation and the `hidden` layers: the network
    /// remembers its episode (a2c and ppo).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recurrent: Option<RecurrentConfig>,
}

/// A network's recurrent cell: `before` layers (activated) read the observation, the cell
/// reads them, and the network's `hidden` layers and output read the cell's h.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecurrentConfig {
    pub kind: CellKind,
    /// The cell's width H (its state: h, and an LSTM's c).
    pub hidden: usize,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub before: Vec<usize>,
}

/// Which recurrent cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CellKind {
    Lstm,
    Gru,
}

impl RecurrentConfig {
    /// Checks the sizes of network `name`'s cell.
    pub fn validate(&self, name: &str) -> Result<()> {
        if self.hidden == 0 {
            bail!("{name}.recurrent.hidden: must be at least 1");
        }
        if self.before.contains(&0) {
            bail!("{name}.recurrent.before: every layer needs at least 1 unit");
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DistributionKind {
    Categorical,
    Gaussian,
}

/// How a Gaussian policy's samples are brought into the action box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Squash {
    /// Clipped to the box before the env sees them; ln π is of the unclipped sample.
    None,
    /// a = tanh(u) mapped affinely onto the box, with ln π corrected for the change of
    /// variables (needs finite bounds).
    Tanh,
}

/// A Gaussian policy's log standard deviation: a learned vector independent of the state
/// (the default) or a second head of the policy network, kept within `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogStdConfig {
    /// The initial log σ (the vector's value, or the head's bias offset).
    #[serde(default)]
    pub init: f64,
    #[serde(default)]
    pub state_dependent: bool,
    #[serde(default = "default_log_std_min")]
    pub min: f64,
    #[serde(default = "default_log_std_max")]
    pub max: f64,
}

impl Default for LogStdConfig {
    fn default() -> Self {
        Self {
            init: 0.0,
            state_dependent: false,
            min: default_log_std_min(),
            max: default_log_std_max(),
        }
    }
}

fn default_log_std_min() -> f64 {
    -20.0
}
fn default_log_std_max() -> f64 {
    2.0
}

impl NetworkConfig {
    /// Whether this network asks for a Gaussian policy.
    pub fn is_gaussian(&self) -> bool {
        self.distribution == Some(DistributionKind::Gaussian)
    }

    /// Checks the distribution keys of the policy network (`name` "policy"), or refuses
    /// them on the value network.
    pub fn validate_distribution(&self, name: &str) -> Result<()> {
        let given = [
            ("distribution", self.distribution.is_some()),
            ("log_std", self.log_std.is_some()),
            ("squash", self.squash.is_some()),
        ];
        if name != "policy" {
            if let Some((key, _)) = given.iter().find(|(_, g)| *g) {
                bail!("{name}.{key}: only for the policy network");
            }
            return Ok(());
        }
        if !self.is_gaussian() {
            if let Some((key, _)) = given[1..].iter().find(|(_, g)| *g) {
                bail!("policy.{key}: only for \"distribution\": \"gaussian\"");
            }
            return Ok(());
        }
        let l = self.log_std.unwrap_or_default();
        for (key, v) in [("init", l.init), ("min", l.min), ("max", l.max)] {
            if !v.is_finite() {
                bail!("policy.log_std.{key}: {v} must be finite");
            }
            // σ = e^{log σ} overflows f32 at 88.7; far below that a sample is already
            // beyond any action box (e^20 ≈ 5·10^8).
            if v.abs() > MAX_ABS_LOG_STD {
                bail!(
                    "policy.log_std.{key}: {v} is outside ±{MAX_ABS_LOG_STD} (σ = e^{v} would overflow float32 or dwarf any action)"
                );
            }
        }
        if l.min >= l.max {
            bail!(
                "policy.log_std.min and max: {} must be below {}",
                l.min,
                l.max
            );
        }
        if !(l.min..=l.max).contains(&l.init) {
            bail!(
                "policy.log_std.init: {} is outside [min, max] = [{}, {}]",
                l.init,
                l.min,
                l.max
            );
        }
        Ok(())
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}
