//! The fused tanh against the six Burn operations it replaces: the same values and the same
//! gradients, bit for bit, on both devices, with and without autodiff.

use burn::tensor::{Device, Tensor, TensorData};
use pgrl::fused_tanh::{composed_tanh, tanh};

/// Inputs over tanh's whole range: tiny, ordinary, saturating, ±0 and beyond exp's range.
fn inputs() -> Vec<f32> {
    let mut xs: Vec<f32> = (0..4000)
        .map(|i| {
            let u = (i as f32 * 0.618_034).fract() * 2.0 - 1.0;
            u * 10f32.powf((i % 9) as f32 - 5.0)
        })
        .collect();
    xs.extend([
        0.0, -0.0, 1e-30, -1e-30, 44.0, -44.0, 45.0, -45.0, 60.0, -60.0, 100.0, -100.0,
    ]);
    xs
}

fn bits(t: Tensor<2>) -> Vec<u32> {
    t.into_data()
        .try_to_vec::<f32>()
        .expect("f32 data")
        .iter()
        .map(|x| x.to_bits())
        .collect()
}

fn devices() -> Vec<(&'static str, Device)> {
    #[allow(deprecated)]
    let nd = Device::ndarray();
    vec![("flex", Device::flex()), ("ndarray", nd)]
}

#[test]
fn values_are_the_compositions_bits() {
    let xs = inputs();
    let n = xs.len();
    for (name, device) in devices() {
        for device in [device.clone(), device.autodiff()] {
            let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [n / 4, 4]), &device);
            assert_eq!(bits(tanh(x.clone())), bits(composed_tanh(x)), "{name}");
        }
    }
}

#[test]
fn gradients_are_the_compositions_bits() {
    let xs = inputs();
    let n = xs.len();
    // An upstream gradient that is not all ones, so each backward step's rounding shows.
    let weights: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 333.0 - 1.5)
        .collect();
    for (name, device) in devices() {
        let device = device.autodiff();
        let grad_of = |f: fn(Tensor<2>) -> Tensor<2>| {
            let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [n / 4, 4]), &device)
                .require_grad();
            let w = Tensor::<2>::from_data(TensorData::new(weights.clone(), [n / 4, 4]), &device);
            let grads = (f(x.clone()) * w).sum().backward();
            bits(Tensor::from_inner(
                x.grad(&grads).expect("x has a gradient"),
            ))
        };
        let (fused, composed) = (grad_of(tanh), grad_of(composed_tanh));
        for ((x, f), c) in xs.iter().zip(&fused).zip(&composed) {
            if (2.0 * x).exp().is_infinite() {
                // e^{2x} overflows: the composition's graph gives 0·∞ = NaN, the fused op 0.
                assert!(f32::from_bits(*c).is_nan(), "{name}: x = {x}");
                assert_eq!(f32::from_bits(*f), 0.0, "{name}: x = {x}");
            } else {
                assert_eq!(f, c, "{name}: x = {x}");
            }
        }
        assert!(
            xs.iter()
                .filter(|x| (2.0 * **x).exp().is_infinite())
                .count()
                >= 3
        );
    }
}

#[test]
fn a_strided_view_gets_the_same_bits() {
    let xs = inputs();
    let n = xs.len() / 4 * 4;
    let device = Device::flex();
    let x = Tensor::<2>::from_data(TensorData::new(xs[..n].to_vec(), [n / 4, 4]), &device);
    let view = x.transpose().narrow(1, 3, 100);
    assert_eq!(bits(tanh(view.clone())), bits(composed_tanh(view)));
}
