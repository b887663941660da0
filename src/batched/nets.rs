//! R copies of one network shape as one Burn module: every parameter gets a leading run
//! dimension (weights `[R, d_in, d_out]`, biases `[R, 1, d_out]`), inputs are `[R, rows,
//! d_in]`, and each layer is one batched matmul plus one broadcast add for all runs.
//!
//! Layer by layer this is [`Linear`](burn::nn::Linear)'s matmul-then-add on each run's
//! slice, so each run computes what its own [`Mlp`] would (tests/batched.rs checks how
//! exactly); runs share no parameter, so their gradients never mix.

use crate::config::Activation;
use crate::nets::{Mlp, activate};
use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};

/// One layer of R runs: `x @ weight + bias`, per run.
#[derive(Module, Debug)]
pub struct BatchedLinear {
    /// `[R, d_in, d_out]` (declared before the bias, as in `Linear`: the optimiser walks
    /// parameters in this order for both).
    pub weight: Param<Tensor<3>>,
    /// `[R, 1, d_out]`.
    pub bias: Param<Tensor<3>>,
}

/// R runs' copies of an [`Mlp`].
#[derive(Module, Debug)]
pub struct BatchedMlp {
    pub layers: Vec<BatchedLinear>,
    #[module(skip)]
    pub activation: Activation,
}

fn host(t: Tensor<1>) -> Vec<f32> {
    crate::algo::to_host(t)
}

impl BatchedMlp {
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
                BatchedLinear {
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
    pub fn forward(&self, mut x: Tensor<3>) -> Tensor<3> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = x.matmul(layer.weight.val()) + layer.bias.val();
            if i < last {
                x = activate(self.activation, x);
            }
        }
        x
    }
}
