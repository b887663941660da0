//! Per-episode training diagnostics: what a researcher looks at when a run fails to learn.
//!
//! Every episode records the mean policy entropy over its steps, the mean losses, the mean
//! |δ| (for REINFORCE |G_t − v̂(S_t)|), the L2 norm of the gradient each optimiser step
//! received (averaged over the episode's steps), the learning rates in force and the entropy
//! coefficient. They are computed from values the update computes anyway (the host-side
//! output gradients, the optimiser's gradient slices, the minibatch losses a2c and ppo
//! read back), with at most a few host reads per update, and are the same bits whatever
//! runs share a cohort.

use serde::{Deserialize, Serialize};

/// The one list of the diagnostics: each name once, with what it means, in column order
/// (CSV, TensorBoard tags `train/<name>`). It makes [`NAMES`], the per-episode record
/// [`EpisodeDiagnostics`] and the per-run [`DiagnosticSeries`]. The `common` ones every
/// algorithm records; an `optional` one only some (`approx_kl` and `clip_fraction` PPO,
/// `explained_variance` A2C and PPO, `action_std` Gaussian policies), and a run without it
/// has no such series.
macro_rules! diagnostics {
    (
        common: { $($(#[doc = $cdoc:literal])* $common:ident,)* }
        optional: { $($(#[doc = $odoc:literal])* $optional:ident,)* }
    ) => {
        /// The diagnostics' names, in column order.
        pub const NAMES: [&str; [$(stringify!($common),)* $(stringify!($optional),)*].len()] =
            [$(stringify!($common),)* $(stringify!($optional),)*];

        /// How many of [`NAMES`], from the first, every algorithm records.
        pub const COMMON: usize = [$(stringify!($common),)*].len();

        /// One episode's diagnostics (means over its updates).
        #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
        pub struct EpisodeDiagnostics {
            $($(#[doc = $cdoc])* pub $common: f64,)*
            $(
                $(#[doc = $odoc])*
                #[serde(default, skip_serializing_if = "Option::is_none")]
                pub $optional: Option<f64>,
            )*
        }

        impl EpisodeDiagnostics {
            /// The values in [`NAMES`] order (`None`: does not apply to the run).
            pub fn values(&self) -> [Option<f64>; NAMES.len()] {
                [$(Some(self.$common),)* $(self.$optional,)*]
            }
        }

        /// A run's diagnostics, one array per name, from episode `first_episode` on (runs
        /// resumed from checkpoints written before diagnostics were recorded start later
        /// than episode 0).
        #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
        pub struct DiagnosticSeries {
            #[serde(default)]
            pub first_episode: usize,
            $(#[serde(default)] pub $common: Vec<f64>,)*
            $(#[serde(default, skip_serializing_if = "Vec::is_empty")] pub $optional: Vec<f64>,)*
        }

        impl DiagnosticSeries {
            /// The series in [`NAMES`] order.
            pub fn series(&self) -> [&Vec<f64>; NAMES.len()] {
                [$(&self.$common,)* $(&self.$optional,)*]
            }

            fn series_mut(&mut self) -> [&mut Vec<f64>; NAMES.len()] {
                [$(&mut self.$common,)* $(&mut self.$optional,)*]
            }
        }
    };
}

diagnostics! {
    common: {
        /// The policy's entropy H(π(·|S)) over the states visited.
        entropy,
        actor_loss,
        critic_loss,
        /// |δ| (REINFORCE: |G_t − v̂(S_t)|; A2C and PPO: |Â|).
        abs_td_error,
        /// The L2 norm of the gradient each optimiser step received, before clipping.
        actor_grad_norm,
        critic_grad_norm,
        /// The rates and bonus in force (after their schedules).
        actor_lr,
        critic_lr,
        entropy_coef,
    }
    optional: {
        /// PPO: the mean over the update's minibatches of CleanRL's estimate of
        /// KL(π_old ‖ π), mean((r − 1) − ln r).
        approx_kl,
        /// PPO: the fraction of rows whose ratio r was outside [1 − ε, 1 + ε].
        clip_fraction,
        /// A2C and PPO: 1 − Var(Ĝ − v̂_old) / Var(Ĝ) over the rollout (1: the critic predicts
        /// the value targets; ≤ 0: no better than their mean).
        explained_variance,
        /// A Gaussian policy: the mean σ of its action distribution (over steps and
        /// components).
        action_std,
    }
}

/// Sums of one update's per-step figures, to be averaged over an episode's steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepSums {
    pub steps: usize,
    pub entropy: f64,
    pub actor_loss: f64,
    pub critic_loss: f64,
    pub abs_td_error: f64,
    /// A Gaussian policy's σ, averaged over the action's components.
    pub action_std: Option<f64>,
}

impl StepSums {
    pub fn add(&mut self, other: &StepSums) {
        self.steps += other.steps;
        self.entropy += other.entropy;
        self.actor_loss += other.actor_loss;
        self.critic_loss += other.critic_loss;
        self.abs_td_error += other.abs_td_error;
        if let Some(std) = other.action_std {
            *self.action_std.get_or_insert(0.0) += std;
        }
    }
}

/// An episode's diagnostics as they accumulate over its updates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeAccumulator {
    sums: StepSums,
    updates: usize,
    actor_grad_norm: f64,
    critic_grad_norm: f64,
}

impl EpisodeAccumulator {
    /// Adds one optimiser step: its per-step sums and the gradient norms it applied.
    pub fn update(&mut self, sums: &StepSums, actor_grad_norm: f64, critic_grad_norm: f64) {
        self.sums.add(sums);
        self.updates += 1;
        self.actor_grad_norm += actor_grad_norm;
        self.critic_grad_norm += critic_grad_norm;
    }

    /// The episode's means, with the rates and coefficient it trained with.
    pub fn finish(&self, actor_lr: f64, critic_lr: f64, entropy_coef: f64) -> EpisodeDiagnostics {
        let per_step = |v: f64| v / self.sums.steps.max(1) as f64;
        let per_update = |v: f64| v / self.updates.max(1) as f64;
        EpisodeDiagnostics {
            entropy: per_step(self.sums.entropy),
            actor_loss: per_step(self.sums.actor_loss),
            critic_loss: per_step(self.sums.critic_loss),
            abs_td_error: per_step(self.sums.abs_td_error),
            actor_grad_norm: per_update(self.actor_grad_norm),
            critic_grad_norm: per_update(self.critic_grad_norm),
            actor_lr,
            critic_lr,
            entropy_coef,
            action_std: self.sums.action_std.map(per_step),
            ..EpisodeDiagnostics::default()
        }
    }
}

impl DiagnosticSeries {
    /// Appends an episode (to the series that apply to its algorithm).
    pub fn push(&mut self, d: &EpisodeDiagnostics) {
        for (series, v) in self.series_mut().into_iter().zip(d.values()) {
            if let Some(v) = v {
                series.push(v);
            }
        }
    }

    /// The names of the series this run records, in [`NAMES`] order: the [`COMMON`] ones and
    /// those of its algorithm.
    pub fn names(&self) -> Vec<&'static str> {
        NAMES
            .iter()
            .zip(self.series())
            .enumerate()
            .filter(|(i, (_, s))| *i < COMMON || !s.is_empty())
            .map(|(_, (n, _))| *n)
            .collect()
    }

    /// Episodes recorded.
    pub fn len(&self) -> usize {
        self.entropy.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entropy.is_empty()
    }

    /// The series called `name` (one of [`NAMES`]).
    pub fn get(&self, name: &str) -> Option<&Vec<f64>> {
        NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| self.series()[i])
    }

    /// The value of `name` at episode `episode` (0-based, counted from the run's start).
    pub fn at(&self, name: &str, episode: usize) -> Option<f64> {
        let i = episode.checked_sub(self.first_episode)?;
        self.get(name)?.get(i).copied()
    }
}
