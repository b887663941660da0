//! The policy network π(a|s,θ) and the value network v̂(s,w): Burn MLPs.
//!
//! Initial weights are drawn from the run's own RNG (PyTorch's `nn.Linear` default,
//! U(−1/√fan_in, 1/√fan_in) for weights and biases) rather than from Burn's device RNG,
//! which is process-global: parallel runs would otherwise race for it and a run's initial
//! weights would depend on which other runs share the process.

use crate::config::{Activation, NetworkConfig, RecurrentConfig};
pub use crate::layers::{StackedLinear, activate, host, tensor1, tensor2, tensor3, to_host};
use crate::recurrent::{Memory, Resets, Unrolled};
use crate::rng::PgrlRng;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use rand::RngExt;

/// A fully connected network: `Linear → act → … → Linear` (no activation on the output).
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    #[module(skip)]
    pub activation: Activation,
}

/// Shape of an [`Mlp`].
#[derive(Config, Debug)]
pub struct MlpConfig {
    pub d_input: usize,
    pub hidden: Vec<usize>,
    pub d_output: usize,
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
    /// Multiplies the output layer's initial weights and bias (see `NetworkConfig`).
    #[config(default = 1.0)]
    pub output_init_scale: f32,
    /// Added to the output layer's initial bias (see `NetworkConfig`).
    #[config(default = 0.0)]
    pub output_init_bias: f32,
}

fn linear_from_rng(
    d_in: usize,
    d_out: usize,
    (scale, offset): (f32, f32),
    device: &Device,
    rng: &mut PgrlRng,
) -> Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    // Scaling after the draw keeps the draws (and so every later layer's) the same for
    // any scale, and scale 1 bit for bit what it was.
    let mut draw = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| rng.random_range(-bound..bound) * scale)
            .collect()
    };
    let weight = draw(d_in * d_out);
    let mut bias = draw(d_out);
    if offset != 0.0 {
        bias.iter_mut().for_each(|b| *b += offset);
    }
    Linear {
        weight: Param::from_data(TensorData::new(weight, [d_in, d_out]), device),
        bias: Some(Param::from_data(TensorData::new(bias, [d_out]), device)),
    }
}

impl MlpConfig {
    /// Builds the network on `device` with weights drawn from `rng`.
    pub fn init(&self, device: &Device, rng: &mut PgrlRng) -> Mlp {
        let mut sizes = vec![self.d_input];
        sizes.extend(&self.hidden);
        sizes.push(self.d_output);
        let last = sizes.len() - 2;
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let init = if i == last {
                    (self.output_init_scale, self.output_init_bias)
                } else {
                    (1.0, 0.0)
                };
                linear_from_rng(w[0], w[1], init, device, rng)
            })
            .collect();
        Mlp {
            layers,
            activation: self.activation,
        }
    }
}

impl Mlp {
    /// A network without layers: a stand-in to leave behind while an optimiser owns the real
    /// network (`std::mem::replace`). Handing the optimiser a clone instead would leave every
    /// parameter shared, and shared tensors must be copied (element by element on ndarray)
    /// before they can be updated.
    pub fn placeholder() -> Self {
        Mlp {
            layers: Vec::new(),
            activation: Activation::Relu,
        }
    }

    /// `[batch, d_input] → [batch, d_output]`.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = activate(self.activation, x);
            }
        }
        x
    }

    /// Hidden sizes, read back from the weights (for checking a checkpoint fits a config).
    pub fn hidden_sizes(&self) -> Vec<usize> {
        self.layers[..self.layers.len() - 1]
            .iter()
            .map(|l| l.weight.val().dims()[1])
            .collect()
    }
}

/// An [`Mlp`] prepared for many forwards without learning (rollouts, evaluation): plain
/// (non-autodiff) weights, and each bias stored already shaped `[1, d_out]` — Burn's
/// `Linear::forward` reshapes it on every call, one op of the ~8 a single-state forward
/// costs. The ops are otherwise `Linear`'s (matmul, then broadcast add), so the outputs are
/// the same bit for bit.
#[derive(Debug, Clone)]
pub struct InferenceMlp {
    layers: Vec<(Tensor<2>, Tensor<2>)>,
    activation: Activation,
}

impl InferenceMlp {
    pub fn new(mlp: &Mlp) -> Self {
        let mlp = mlp.valid();
        let layers = mlp
            .layers
            .iter()
            .map(|l| {
                let bias = l.bias.as_ref().expect("pgrl layers have biases").val();
                let d_out = bias.dims()[0];
                (l.weight.val(), bias.reshape([1, d_out]))
            })
            .collect();
        Self {
            layers,
            activation: mlp.activation,
        }
    }

    /// `[batch, d_input] → [batch, d_output]`, as [`Mlp::forward`].
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, (weight, bias)) in self.layers.iter().enumerate() {
            x = x.matmul(weight.clone()) + bias.clone();
            if i < last {
                x = activate(self.activation, x);
            }
        }
        x
    }
}

/// π(a|s,θ): an MLP whose outputs parameterise the action distribution
/// (`algo::distribution`: logits, or a Gaussian's mean and maybe log σ), and a Gaussian's
/// state-independent log σ vector where it has one; a recurrent policy's MLP reads its
/// memory's h instead of the observation.
#[derive(Module, Debug)]
pub struct PolicyNet {
    pub mlp: Mlp,
    /// `[d]`: the log σ of a Gaussian policy whose σ does not depend on the state.
    pub log_std: Option<Param<Tensor<1>>>,
    /// One run's memory (`[1, …]` parameters), if the policy is recurrent.
    pub memory: Option<Memory>,
}

/// Shape of a [`PolicyNet`].
#[derive(Config, Debug)]
pub struct PolicyNetConfig {
    pub obs_dim: usize,
    /// Width of the output layer (`PolicyHead::outputs`).
    pub outputs: usize,
    pub hidden: Vec<usize>,
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
    #[config(default = 1.0)]
    pub output_init_scale: f32,
    #[config(default = 0.0)]
    pub output_init_bias: f32,
    /// A state-independent log σ vector: its length and initial value.
    pub log_std: Option<(usize, f32)>,
    /// A log σ head (the last d outputs): d and the initial log σ added to its biases.
    pub log_std_head: Option<(usize, f32)>,
    /// A recurrent cell before the MLP.
    pub recurrent: Option<RecurrentConfig>,
}

impl PolicyNetConfig {
    /// A policy network of `outputs` outputs with the shape `net` gives (a Gaussian's log σ
    /// is added with [`Self::with_log_std`] or [`Self::with_log_std_head`]).
    pub fn from_network(obs_dim: usize, outputs: usize, net: &NetworkConfig) -> Self {
        Self::new(obs_dim, outputs, net.hidden.clone())
            .with_activation(net.activation)
            .with_output_init_scale(net.output_init_scale as f32)
            .with_output_init_bias(net.output_init_bias as f32)
            .with_recurrent(net.recurrent.clone())
    }

    /// Draws the memory (if any), then the MLP.
    pub fn init(&self, device: &Device, rng: &mut PgrlRng) -> PolicyNet {
        let (memory, d_input) = init_memory(
            self.recurrent.as_ref(),
            self.obs_dim,
            self.activation,
            device,
            rng,
        );
        let mut mlp = MlpConfig::new(d_input, self.hidden.clone(), self.outputs)
            .with_activation(self.activation)
            .with_output_init_scale(self.output_init_scale)
            .with_output_init_bias(self.output_init_bias)
            .init(device, rng);
        if let Some((d, init)) = self.log_std_head.filter(|&(_, init)| init != 0.0) {
            let last = mlp.layers.last_mut().expect("an MLP has an output layer");
            let bias = last.bias.as_ref().expect("pgrl layers have biases").val();
            let mut b: Vec<f32> = bias.into_data().try_into_vec().expect("f32");
            let n = b.len();
            b[n - d..].iter_mut().for_each(|x| *x += init);
            last.bias = Some(Param::from_data(TensorData::new(b, [n]), device));
        }
        let log_std = self
            .log_std
            .map(|(d, init)| Param::from_data(TensorData::new(vec![init; d], [d]), device));
        PolicyNet {
            mlp,
            log_std,
            memory,
        }
    }
}

/// A network's memory, drawn first, and the width its MLP then reads.
fn init_memory(
    recurrent: Option<&RecurrentConfig>,
    obs_dim: usize,
    activation: Activation,
    device: &Device,
    rng: &mut PgrlRng,
) -> (Option<Memory>, usize) {
    match recurrent {
        Some(cell) => (
            Some(cell.init(obs_dim, activation, device, rng)),
            cell.hidden,
        ),
        None => (None, obs_dim),
    }
}

impl PolicyNet {
    /// The network's outputs, `[batch, obs_dim] → [batch, outputs]`.
    pub fn logits(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mlp.forward(obs)
    }

    /// The state-independent log σ vector (before the clamp), if the policy has one.
    pub fn log_std_host(&self) -> Vec<f32> {
        self.log_std
            .as_ref()
            .map_or_else(Vec::new, |p| host(p.val()))
    }
}

/// v̂(s,w): an MLP with one output, after a memory where the value is recurrent.
#[derive(Module, Debug)]
pub struct ValueNet {
    pub mlp: Mlp,
    pub memory: Option<Memory>,
}

/// Shape of a [`ValueNet`].
#[derive(Config, Debug)]
pub struct ValueNetConfig {
    pub obs_dim: usize,
    pub hidden: Vec<usize>,
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
    #[config(default = 1.0)]
    pub output_init_scale: f32,
    #[config(default = 0.0)]
    pub output_init_bias: f32,
    pub recurrent: Option<RecurrentConfig>,
}

impl ValueNetConfig {
    pub fn from_network(obs_dim: usize, net: &NetworkConfig) -> Self {
        Self::new(obs_dim, net.hidden.clone())
            .with_activation(net.activation)
            .with_output_init_scale(net.output_init_scale as f32)
            .with_output_init_bias(net.output_init_bias as f32)
            .with_recurrent(net.recurrent.clone())
    }

    /// Draws the memory (if any), then the MLP.
    pub fn init(&self, device: &Device, rng: &mut PgrlRng) -> ValueNet {
        let (memory, d_input) = init_memory(
            self.recurrent.as_ref(),
            self.obs_dim,
            self.activation,
            device,
            rng,
        );
        let mlp = MlpConfig::new(d_input, self.hidden.clone(), 1)
            .with_activation(self.activation)
            .with_output_init_scale(self.output_init_scale)
            .with_output_init_bias(self.output_init_bias)
            .init(device, rng);
        ValueNet { mlp, memory }
    }
}

impl ValueNet {
    /// State values, `[batch, obs_dim] → [batch]`.
    pub fn values(&self, obs: Tensor<2>) -> Tensor<1> {
        let v = self.mlp.forward(obs);
        let [batch, _] = v.dims();
        v.reshape([batch])
    }
}

// ---- R runs' networks as one module ----------------------------------------------------

/// R runs' copies of one [`Mlp`] shape: every parameter gets a leading run dimension,
/// inputs are `[R, rows, d_in]`, and each layer is one batched matmul plus one broadcast
/// add for all runs.
#[derive(Module, Debug)]
pub struct StackedMlp {
    pub layers: Vec<StackedLinear>,
    #[module(skip)]
    pub activation: Activation,
}

impl StackedMlp {
    /// Stacks the runs' networks (same shapes) in order, on `device`.
    pub fn stack(mlps: &[&Mlp], device: &Device) -> Self {
        let runs = mlps.len();
        let layers = (0..mlps[0].layers.len())
            .map(|i| {
                let [d_in, d_out] = mlps[0].layers[i].weight.val().dims();
                let (mut w, mut b) = (Vec::new(), Vec::new());
                for mlp in mlps {
                    let l = &mlp.layers[i];
                    w.extend(host(l.weight.val().reshape([d_in * d_out])));
                    b.extend(host(
                        l.bias.as_ref().expect("pgrl layers have biases").val(),
                    ));
                }
                StackedLinear {
                    weight: Param::from_data(TensorData::new(w, [runs, d_in, d_out]), device),
                    bias: Param::from_data(TensorData::new(b, [runs, 1, d_out]), device),
                }
            })
            .collect();
        Self {
            layers,
            activation: mlps[0].activation,
        }
    }

    /// Run `run`'s network on its own (fresh parameter ids), on `device`.
    pub fn unstack(&self, run: usize, device: &Device) -> Mlp {
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let [runs, d_in, d_out] = l.weight.val().dims();
                let w = host(l.weight.val().reshape([runs * d_in * d_out]));
                let b = host(l.bias.val().reshape([runs * d_out]));
                let (wn, bn) = (d_in * d_out, d_out);
                Linear {
                    weight: Param::from_data(
                        TensorData::new(w[run * wn..(run + 1) * wn].to_vec(), [d_in, d_out]),
                        device,
                    ),
                    bias: Some(Param::from_data(
                        TensorData::new(b[run * bn..(run + 1) * bn].to_vec(), [d_out]),
                        device,
                    )),
                }
            })
            .collect();
        Mlp {
            layers,
            activation: self.activation,
        }
    }

    /// A network without layers, to leave behind while an optimiser owns the real one (see
    /// [`Mlp::placeholder`]).
    pub fn placeholder() -> Self {
        Self {
            layers: Vec::new(),
            activation: Activation::Relu,
        }
    }

    /// `[R, rows, d_input] → [R, rows, d_output]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        let mut x = x;
        for (i, layer) in self.layers.iter().enumerate() {
            x = x.matmul(layer.weight.val()) + layer.bias.val();
            if i < last {
                x = activate(self.activation, x);
            }
        }
        x
    }
}

/// R runs' copies of one [`PolicyNet`] shape: the stacked MLP, the stacked log σ
/// vectors `[R, 1, d]` of a Gaussian policy that has them, and the stacked memories of a
/// recurrent one.
#[derive(Module, Debug)]
pub struct StackedPolicy {
    pub mlp: StackedMlp,
    pub log_std: Option<Param<Tensor<3>>>,
    pub memory: Option<Memory>,
}

/// The runs' memories stacked, where the networks have them.
fn stack_memories<'a>(
    memories: impl Iterator<Item = Option<&'a Memory>>,
    device: &Device,
) -> Option<Memory> {
    let memories: Option<Vec<&Memory>> = memories.collect();
    memories.map(|m| Memory::stack(&m, device))
}

/// The MLP's outputs on what a memory makes of `x` (`[R, T·N, d_input]`) from `state`
/// (`[R, N, S]`), and the unrolled memory.
fn forward_with_memory(
    memory: &Memory,
    mlp: &StackedMlp,
    x: Tensor<3>,
    state: Tensor<3>,
    resets: Option<&Resets>,
    n: usize,
) -> (Tensor<3>, Unrolled) {
    let unrolled = memory.unroll(x, state, resets, n);
    (mlp.forward(unrolled.hidden.clone()), unrolled)
}

/// R runs' copies of one [`ValueNet`] shape.
#[derive(Module, Debug)]
pub struct StackedValue {
    pub mlp: StackedMlp,
    pub memory: Option<Memory>,
}

impl StackedValue {
    pub fn stack(values: &[&ValueNet], device: &Device) -> Self {
        let mlps: Vec<&Mlp> = values.iter().map(|v| &v.mlp).collect();
        Self {
            mlp: StackedMlp::stack(&mlps, device),
            memory: stack_memories(values.iter().map(|v| v.memory.as_ref()), device),
        }
    }

    pub fn unstack(&self, run: usize, device: &Device) -> ValueNet {
        ValueNet {
            mlp: self.mlp.unstack(run, device),
            memory: self.memory.as_ref().map(|m| m.unstack(run, device)),
        }
    }

    /// See [`Mlp::placeholder`].
    pub fn placeholder() -> Self {
        Self {
            mlp: StackedMlp::placeholder(),
            memory: None,
        }
    }

    /// `[R, rows, d_input] → [R, rows, 1]` (a value without memory).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.mlp.forward(x)
    }

    /// [`forward_with_memory`] of a recurrent value.
    pub fn forward_sequence(
        &self,
        x: Tensor<3>,
        state: Tensor<3>,
        resets: Option<&Resets>,
        n: usize,
    ) -> (Tensor<3>, Unrolled) {
        let memory = self.memory.as_ref().expect("a recurrent value");
        forward_with_memory(memory, &self.mlp, x, state, resets, n)
    }
}

impl StackedPolicy {
    pub fn stack(policies: &[&PolicyNet], device: &Device) -> Self {
        let mlps: Vec<&Mlp> = policies.iter().map(|p| &p.mlp).collect();
        let log_std = policies[0].log_std.as_ref().map(|first| {
            let d = first.val().dims()[0];
            let values: Vec<f32> = policies.iter().flat_map(|p| p.log_std_host()).collect();
            Param::from_data(TensorData::new(values, [policies.len(), 1, d]), device)
        });
        Self {
            mlp: StackedMlp::stack(&mlps, device),
            log_std,
            memory: stack_memories(policies.iter().map(|p| p.memory.as_ref()), device),
        }
    }

    pub fn unstack(&self, run: usize, device: &Device) -> PolicyNet {
        PolicyNet {
            mlp: self.mlp.unstack(run, device),
            log_std: self.log_std.as_ref().map(|p| {
                let [_, _, d] = p.val().dims();
                let all = self.log_std_host();
                Param::from_data(
                    TensorData::new(all[run * d..(run + 1) * d].to_vec(), [d]),
                    device,
                )
            }),
            memory: self.memory.as_ref().map(|m| m.unstack(run, device)),
        }
    }

    /// See [`Mlp::placeholder`].
    pub fn placeholder() -> Self {
        Self {
            mlp: StackedMlp::placeholder(),
            log_std: None,
            memory: None,
        }
    }

    /// `[R, rows, d_input] → [R, rows, outputs]` (a policy without memory).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.mlp.forward(x)
    }

    /// [`forward_with_memory`] of a recurrent policy.
    pub fn forward_sequence(
        &self,
        x: Tensor<3>,
        state: Tensor<3>,
        resets: Option<&Resets>,
        n: usize,
    ) -> (Tensor<3>, Unrolled) {
        let memory = self.memory.as_ref().expect("a recurrent policy");
        forward_with_memory(memory, &self.mlp, x, state, resets, n)
    }

    /// Every run's log σ vector (before the clamp), `[R·d]`; empty without one.
    pub fn log_std_host(&self) -> Vec<f32> {
        self.log_std.as_ref().map_or_else(Vec::new, |p| {
            let [r, _, d] = p.val().dims();
            host(p.val().reshape([r * d]))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::DeviceKind;

    fn weights(mlp: &Mlp) -> Vec<Vec<f32>> {
        mlp.layers
            .iter()
            .flat_map(|l| {
                [
                    l.weight.val().into_data().try_to_vec::<f32>().unwrap(),
                    l.bias
                        .as_ref()
                        .unwrap()
                        .val()
                        .into_data()
                        .try_to_vec()
                        .unwrap(),
                ]
            })
            .collect()
    }

    /// The output scale multiplies the last layer only and draws nothing more: the hidden
    /// layers are the same, the output layer is the scaled same.
    #[test]
    fn output_init_scale_and_bias_touch_the_last_layer_only() {
        let device = DeviceKind::Ndarray.device();
        let config = MlpConfig::new(6, vec![32, 16], 3);
        let plain = config.init(&device, &mut crate::rng::stream(5, 2));
        let scaled = config
            .clone()
            .with_output_init_scale(0.01)
            .init(&device, &mut crate::rng::stream(5, 2));
        let (p, s) = (weights(&plain), weights(&scaled));
        assert_eq!(p[..4], s[..4]);
        for (a, b) in p[4..].iter().flatten().zip(s[4..].iter().flatten()) {
            assert_eq!(a * 0.01, *b);
        }
        // The bias offset moves the output bias only.
        let shifted = config
            .with_output_init_bias(-100.0)
            .init(&device, &mut crate::rng::stream(5, 2));
        let o = weights(&shifted);
        assert_eq!(p[..5], o[..5]);
        for (a, b) in p[5].iter().zip(&o[5]) {
            assert_eq!(a - 100.0, *b);
        }
    }
}
