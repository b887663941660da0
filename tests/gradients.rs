//! Burn's gradients of the two algorithms' losses against central finite differences, and
//! the direction of one plain SGD step of each network.

use burn::module::{Module, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use pgrl::algo::reinforce::{Trajectory, losses as reinforce_losses};
use pgrl::algo::{actor_critic, tensor2, to_host};
use pgrl::config::Activation;
use pgrl::device::DeviceKind;
use pgrl::nets::{Mlp, PolicyNet, PolicyNetConfig, ValueNet, ValueNetConfig};
use pgrl::rng::stream;

const OBS: usize = 3;
const ACTIONS: usize = 3;

fn device() -> Device {
    DeviceKind::Ndarray.autodiff()
}

fn nets(activation: Activation) -> (PolicyNet, ValueNet) {
    let mut rng = stream(3, 2);
    let dev = device();
    let p = PolicyNetConfig::new(OBS, ACTIONS, vec![5, 4])
        .with_activation(activation)
        .init(&dev, &mut rng);
    let v = ValueNetConfig::new(OBS, vec![6])
        .with_activation(activation)
        .init(&dev, &mut rng);
    (p, v)
}

/// Every parameter of an MLP as (layer, is_bias, host values).
fn params(mlp: &Mlp) -> Vec<(usize, bool, Vec<f32>)> {
    let mut out = Vec::new();
    for (i, l) in mlp.layers.iter().enumerate() {
        out.push((i, false, to_host(l.weight.val())));
        out.push((i, true, to_host(l.bias.as_ref().unwrap().val())));
    }
    out
}

/// A copy of `mlp` with element `k` of one parameter moved by `eps`.
fn perturbed(mlp: &Mlp, layer: usize, bias: bool, k: usize, eps: f32) -> Mlp {
    let mut m = mlp.clone();
    let dev = device();
    let l = &mut m.layers[layer];
    if bias {
        let mut v = to_host(l.bias.as_ref().unwrap().val());
        v[k] += eps;
        let n = v.len();
        l.bias = Some(Param::from_data(TensorData::new(v, [n]), &dev));
    } else {
        let dims = l.weight.val().dims();
        let mut v = to_host(l.weight.val());
        v[k] += eps;
        l.weight = Param::from_data(TensorData::new(v, dims), &dev);
    }
    m
}

/// Burn's gradient of a loss w.r.t. each parameter element of `mlp`, in `params` order.
fn burn_grads(mlp: &Mlp, loss: Tensor<1>) -> Vec<Vec<f32>> {
    let mut grads = loss.backward();
    let g = GradientsParams::from_module(&mut grads, mlp);
    mlp.layers
        .iter()
        .flat_map(|l| {
            let w = g
                .get::<2>(l.weight.id)
                .map(to_host)
                .unwrap_or_else(|| vec![0.0; l.weight.val().dims().iter().product()]);
            let b = g
                .get::<1>(l.bias.as_ref().unwrap().id)
                .map(to_host)
                .unwrap();
            [w, b]
        })
        .collect()
}

/// Checks `analytic` against central differences of `loss_of` over every element.
fn check(mlp: &Mlp, analytic: Vec<Vec<f32>>, loss_of: impl Fn(&Mlp) -> f64) {
    let eps = 1e-2f32;
    let mut checked = 0;
    for ((layer, bias, values), grad) in params(mlp).into_iter().zip(analytic) {
        assert_eq!(values.len(), grad.len());
        for (k, &g) in grad.iter().enumerate() {
            let g = g as f64;
            let up = loss_of(&perturbed(mlp, layer, bias, k, eps));
            let down = loss_of(&perturbed(mlp, layer, bias, k, -eps));
            let fd = (up - down) / (2.0 * eps as f64);
            assert!(
                (fd - g).abs() <= 2e-3 + 1e-2 * fd.abs(),
                "layer {layer} bias {bias} elem {k}: burn {g} vs fd {fd}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 25, "only {checked} elements checked");
}

fn scalar(t: Tensor<1>) -> f64 {
    to_host(t)[0] as f64
}

fn batch() -> Trajectory {
    Trajectory {
        states: vec![
            0.1, -0.4, 0.7, 0.9, 0.2, -0.3, -0.5, 0.5, 0.05, 0.3, 0.3, -0.8,
        ],
        actions: vec![0, 2, 1, 2],
        raw: Vec::new(),
        masks: Vec::new(),
        returns: vec![1.5, -0.7, 2.0, 0.4],
        actor_weights: vec![1.0, 0.9, 0.81, 0.729],
    }
}

#[test]
fn reinforce_critic_gradient_matches_finite_differences() {
    for act in [Activation::Relu, Activation::Tanh] {
        let (p, v) = nets(act);
        let dev = device();
        let (critic, _) = reinforce_losses(&p, &v, &batch(), 0.0, &dev);
        let analytic = burn_grads(&v.mlp, critic);
        check(&v.mlp, analytic, |m| {
            let v2 = ValueNet {
                mlp: m.clone(),
                memory: None,
            };
            scalar(reinforce_losses(&p, &v2, &batch(), 0.0, &dev).0)
        });
    }
}

#[test]
fn reinforce_actor_gradient_matches_finite_differences() {
    for entropy in [0.0, 0.1] {
        let (p, v) = nets(Activation::Tanh);
        let dev = device();
        let (_, actor) = reinforce_losses(&p, &v, &batch(), entropy, &dev);
        let analytic = burn_grads(&p.mlp, actor);
        // δ_t depends only on the value network: perturbing θ leaves it constant, as it should.
        check(&p.mlp, analytic, |m| {
            let p2 = PolicyNet {
                mlp: m.clone(),
                log_std: None,
                memory: None,
            };
            scalar(reinforce_losses(&p2, &v, &batch(), entropy, &dev).1)
        });
    }
}

fn ac_losses(
    p: &PolicyNet,
    v: &ValueNet,
    s: &[f32],
    s_next: &[f32],
    bootstrap: f64,
) -> (Tensor<1>, Tensor<1>) {
    let dev = device();
    let logits = p.logits(tensor2(s.to_vec(), 1, OBS, &dev));
    let values = v.values(tensor2([s, s_next].concat(), 2, OBS, &dev));
    actor_critic::losses(logits, values, 1, -0.3, bootstrap, 0.8, 0.05)
}

#[test]
fn actor_critic_gradients_match_finite_differences() {
    let (p, v) = nets(Activation::Tanh);
    let (s, s2) = ([0.2f32, -0.6, 0.4], [0.25f32, -0.5, 0.3]);
    for bootstrap in [0.99, 0.0] {
        let (critic, actor) = ac_losses(&p, &v, &s, &s2, bootstrap);
        // Semi-gradient: the target R + γ v̂(S′) is a constant, so the finite difference
        // holds it at its unperturbed value.
        let dev = device();
        let target = -0.3
            + bootstrap
                * to_host(v.valid().values(tensor2(
                    s2.to_vec(),
                    1,
                    OBS,
                    &dev.clone().without_autodiff(),
                )))[0] as f64;
        let analytic = burn_grads(&v.mlp, critic);
        check(&v.mlp, analytic, |m| {
            let v_s = to_host(
                ValueNet {
                    mlp: m.clone(),
                    memory: None,
                }
                .values(tensor2(s.to_vec(), 1, OBS, &dev)),
            )[0] as f64;
            0.5 * (target - v_s) * (target - v_s)
        });
        let analytic = burn_grads(&p.mlp, actor);
        check(&p.mlp, analytic, |m| {
            scalar(
                ac_losses(
                    &PolicyNet {
                        mlp: m.clone(),
                        log_std: None,
                        memory: None,
                    },
                    &v,
                    &s,
                    &s2,
                    bootstrap,
                )
                .1,
            )
        });
    }
}

#[test]
fn one_sgd_step_moves_value_to_target_and_raises_good_actions() {
    use burn::optim::SgdConfig;
    let (p, v) = nets(Activation::Relu);
    let dev = device();
    let plain = dev.clone().without_autodiff();
    let (s, s2) = ([0.2f32, -0.6, 0.4], [0.25f32, -0.5, 0.3]);
    let v_of =
        |v: &ValueNet| to_host(v.valid().values(tensor2(s.to_vec(), 1, OBS, &plain)))[0] as f64;
    let pi_of = |p: &PolicyNet| {
        let l = to_host(p.valid().logits(tensor2(s.to_vec(), 1, OBS, &plain)));
        pgrl::algo::softmax_host(&l)[1]
    };
    let (v0, pi0) = (v_of(&v), pi_of(&p));
    let target =
        -0.3 + 0.99 * to_host(v.valid().values(tensor2(s2.to_vec(), 1, OBS, &plain)))[0] as f64;
    let delta = target - v0;
    let (critic, actor) = ac_losses(&p, &v, &s, &s2, 0.99);
    let mut grads = (critic + actor).backward();
    let gp = GradientsParams::from_module(&mut grads, &p);
    let gv = GradientsParams::from_module(&mut grads, &v);
    let mut opt_p = SgdConfig::new().init();
    let mut opt_v = SgdConfig::new().init();
    let p1 = opt_p.step(1e-2, p, gp);
    let v1 = opt_v.step(1e-2, v, gv);
    let (v1s, pi1) = (v_of(&v1), pi_of(&p1));
    assert!(
        (target - v1s).abs() < (target - v0).abs(),
        "v̂(S) {v0} -> {v1s}, target {target}"
    );
    // The action taken was 1; π(1|S) rises iff δ > 0 (modulo the small entropy term).
    if delta > 0.05 {
        assert!(pi1 > pi0, "δ = {delta}: π(A|S) {pi0} -> {pi1}");
    } else if delta < -0.05 {
        assert!(pi1 < pi0, "δ = {delta}: π(A|S) {pi0} -> {pi1}");
    }
    assert!(
        delta.abs() > 0.05,
        "test transition should have a clear δ, got {delta}"
    );
}
