//! The smallest pieces of pgrl's networks, shared by the MLPs (`nets`) and the recurrent
//! memories (`recurrent`): the hidden-layer activation, a layer of R runs, and host ⇄
//! tensor copies.

use crate::config::Activation;
use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

/// The hidden-layer activation, for tensors of any rank. tanh is computed as
/// 1 − 2 / (e^{2x} + 1) by one fused operation ([`crate::fused_tanh`]): Burn's CPU devices
/// call the C library's scalar `tanhf` per element, which made tanh most of a PPO update's
/// time (docs/performance.md, "Rollout algorithms"); the composition is exact to within a
/// few ulp of tanh (saturating correctly: e^{2x} = ∞ gives 1, 0 gives −1), and the fused
/// operation computes its bits, forward and backward, in one pass each way.
pub fn activate<const D: usize>(activation: Activation, x: Tensor<D>) -> Tensor<D> {
    match activation {
        Activation::Relu => relu(x),
        Activation::Tanh => crate::fused_tanh::tanh(x),
    }
}

/// One layer of R runs: `x @ weight + bias`, per run. Layer by layer this is
/// [`Linear`]'s matmul-then-add on each run's slice, so each run computes what its own
/// [`Mlp`] would; runs share no parameter, so their gradients never mix.
#[derive(Module, Debug)]
pub struct StackedLinear {
    /// `[R, d_in, d_out]` (declared before the bias, as in `Linear`: the optimiser walks
    /// parameters in this order for both).
    pub weight: Param<Tensor<3>>,
    /// `[R, 1, d_out]`.
    pub bias: Param<Tensor<3>>,
}

/// A `[n]` tensor's values on the host.
pub fn host(t: Tensor<1>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("pgrl tensors are float32")
}

/// A `[rows, cols]` float tensor from host data.
pub fn tensor2(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// A `[runs, rows, cols]` float tensor from host data.
pub fn tensor3(
    data: Vec<f32>,
    runs: usize,
    rows: usize,
    cols: usize,
    device: &Device,
) -> Tensor<3> {
    Tensor::from_data(TensorData::new(data, [runs, rows, cols]), device)
}

/// A `[n]` float tensor from host data.
pub fn tensor1(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

/// Copies a tensor's values to the host.
pub fn to_host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("pgrl tensors are float32")
}
