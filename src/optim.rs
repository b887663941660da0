//! pgrl's optimiser: Adam (or plain SGD) for one network, or for R runs' copies of it whose
//! parameters are stacked on a leading run dimension, each run with its own learning rate,
//! step count and moments, and runs that can sit a step out.
//!
//! Why not Burn's optimisers: `ModuleOptimizer` takes one scalar learning rate and updates
//! every parameter it gets a gradient for, and Burn's `Adam` issues about a dozen tensor
//! ops per parameter tensor — on networks this small that per-op overhead, not arithmetic,
//! is what an update costs (docs/performance.md, "The update"). Here the whole update of a parameter is one
//! host loop per run doing Burn 0.22's f32 operations in Burn's order, so the results are
//! **bit-identical** to `AdamConfig::init()` / `SgdConfig::init()` (tests below), and the
//! moments live on the host between steps.
//!
//! Each run may bound its gradient's global L2 norm (`max_grad_norm`), as PyTorch's
//! `clip_grad_norm_`: before the step, the gradient of all of the network's parameters is
//! multiplied by min(1, c / (‖g‖ + 1e-6)) ([`clip_coefficient`]). Per run, over that run's
//! slices only, so that a run's update does not depend on the runs stacked with it.
//!
//! Checkpoints keep Burn's optimiser record format: [`NetOptimizer::run_record`] and
//! [`NetOptimizer::load_run_record`] write and read one run's state as the record Burn's
//! `Adam` would have saved for that run's single-run network, so old checkpoints resume and
//! batched and one-run training read each other's checkpoints.

use anyhow::{Context, Result, bail};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{
    AdamState, AdaptiveMomentumState, GradientsParams, LearningRate, ModuleOptimizer, Optimizer,
    SgdConfig,
};
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

/// Adam's hyperparameters, in f32 as Burn's `AdamConfig` holds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamHyper {
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
}

/// An update rule with its hyperparameters (the learning rate is given at each step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    Adam(AdamHyper),
    /// Plain SGD, Burn's `SgdConfig::new()`: p ← p − lr·g.
    Sgd,
}

/// The moment buffers of one [`adam_update`]: existing ones to update, or buffers to
/// initialise on the first step (their old contents are ignored).
pub enum Moments<'a> {
    Update { m: &'a mut [f32], v: &'a mut [f32] },
    Init { m: &'a mut [f32], v: &'a mut [f32] },
}

/// One Adam step of `param` (in place) with gradient `grad`, for step number `time`
/// (1 for the first step, when the moments are initialised from the gradient, as Burn
/// does). Burn 0.22's `AdaptiveMomentum`, operation by operation:
/// m ← β1·m + (1−β1)·g, v ← β2·v + (1−β2)·g², p ← p − lr·(m·c)/(√v + ε·√(1−β2^t)),
/// with c = √(1−β2^t)/(1−β1^t).
pub fn adam_update(
    hyper: &AdamHyper,
    lr: LearningRate,
    time: usize,
    param: &mut [f32],
    grad: &[f32],
    moments: Moments<'_>,
) {
    let t = time as i32;
    let bias_correction2_sqrt = (1.0 - hyper.beta2.powi(t)).sqrt();
    let k = AdamStep {
        beta1: hyper.beta1,
        beta2: hyper.beta2,
        f1: 1.0 - hyper.beta1,
        f2: 1.0 - hyper.beta2,
        combined_factor: bias_correction2_sqrt / (1.0 - hyper.beta1.powi(t)),
        eps: hyper.epsilon * bias_correction2_sqrt,
        lr: lr as f32,
    };
    let (m, v, first) = match moments {
        Moments::Init { m, v } => (m, v, true),
        Moments::Update { m, v } => (m, v, false),
    };
    assert!(
        param.len() == grad.len() && m.len() == grad.len() && v.len() == grad.len(),
        "adam_update: slices of different lengths"
    );
    // The sqrt and the division dominate: 8 lanes with AVX where the CPU has it (IEEE
    // operations, so the same bits as the 4-lane SSE2 baseline).
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU supports AVX (checked just above).
        unsafe { adam_loop_avx(&k, first, param, grad, m, v) };
        return;
    }
    adam_loop(&k, first, param, grad, m, v);
}

/// The per-step constants of [`adam_update`].
struct AdamStep {
    beta1: f32,
    beta2: f32,
    f1: f32,
    f2: f32,
    combined_factor: f32,
    eps: f32,
    lr: f32,
}

#[inline(always)]
fn adam_loop(k: &AdamStep, first: bool, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    let n = g.len();
    let (p, m, v) = (&mut p[..n], &mut m[..n], &mut v[..n]);
    if first {
        for i in 0..n {
            m[i] = g[i] * k.f1;
            v[i] = (g[i] * g[i]) * k.f2;
            p[i] -= ((m[i] * k.combined_factor) / (v[i].sqrt() + k.eps)) * k.lr;
        }
    } else {
        for i in 0..n {
            m[i] = m[i] * k.beta1 + g[i] * k.f1;
            v[i] = v[i] * k.beta2 + (g[i] * g[i]) * k.f2;
            p[i] -= ((m[i] * k.combined_factor) / (v[i].sqrt() + k.eps)) * k.lr;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn adam_loop_avx(
    k: &AdamStep,
    first: bool,
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
) {
    adam_loop(k, first, p, g, m, v)
}

/// One plain SGD step, Burn's order: p ← p − (g·lr).
pub fn sgd_update(lr: LearningRate, param: &mut [f32], grad: &[f32]) {
    let lr = lr as f32;
    for (p, &g) in param.iter_mut().zip(grad) {
        *p -= g * lr;
    }
}

/// The state of one parameter tensor, for all runs (each run owns a contiguous chunk).
#[derive(Debug, Clone)]
struct ParamState {
    /// Steps taken by each run (Adam's t).
    steps: Vec<usize>,
    /// Adam's moments, `numel` values (empty for SGD).
    m: Vec<f32>,
    v: Vec<f32>,
}

/// The optimiser of one network for `runs` runs (1 for plain, unstacked parameters).
#[derive(Debug, Clone)]
pub struct NetOptimizer {
    /// One rule per run; all of the same kind.
    rules: Vec<Rule>,
    /// Per parameter tensor, in module order (filled on the first step or load).
    params: Vec<ParamState>,
    /// Per run: the squared L2 norm of the gradient of the last step (a diagnostic).
    grad_sq_norms: Vec<f64>,
    /// Per run: the bound on the gradient's global L2 norm (`max_grad_norm`), if any.
    max_grad_norms: Vec<Option<f64>>,
}

impl NetOptimizer {
    /// An optimiser for runs with these rules (one per run, all Adam or all SGD).
    pub fn new(rules: Vec<Rule>) -> Self {
        assert!(!rules.is_empty(), "an optimiser needs at least one run");
        assert!(
            rules
                .iter()
                .all(|r| matches!(r, Rule::Sgd) == matches!(rules[0], Rule::Sgd)),
            "all runs of a batch use the same kind of optimiser"
        );
        let runs = rules.len();
        Self {
            rules,
            params: Vec::new(),
            grad_sq_norms: vec![0.0; runs],
            max_grad_norms: vec![None; runs],
        }
    }

    /// The same optimiser with each run's gradient clipped to a global L2 norm of at most
    /// `bounds[run]` before each step (`None`: not clipped).
    pub fn with_max_grad_norms(mut self, bounds: Vec<Option<f64>>) -> Self {
        assert_eq!(bounds.len(), self.runs(), "one bound per run");
        self.max_grad_norms = bounds;
        self
    }

    /// Whether updating under [`crate::subnormals::FlushSubnormals`] is harmless for every
    /// run: SGD, or Adam with ε·√(1−β2) ≥ [`crate::subnormals::MIN_ADAM_EPSILON`].
    pub fn flush_is_harmless(&self) -> bool {
        self.rules.iter().all(|rule| match rule {
            Rule::Sgd => true,
            Rule::Adam(h) => {
                f64::from(h.epsilon) * (1.0 - f64::from(h.beta2)).sqrt()
                    >= crate::subnormals::MIN_ADAM_EPSILON
            }
        })
    }

    /// The L2 norm of the gradient run `run` received in the last step, before any
    /// clipping.
    pub fn last_grad_norm(&self, run: usize) -> f64 {
        self.grad_sq_norms[run].sqrt()
    }

    pub fn runs(&self) -> usize {
        self.rules.len()
    }

    /// Steps taken so far by `run` (0 before its first update).
    pub fn steps(&self, run: usize) -> usize {
        self.params.first().map_or(0, |p| p.steps[run])
    }

    /// One step of `module`: each run `r` with `active[r]` moves its chunk of every
    /// parameter that has a gradient, with learning rate `lrs[r]` (its gradient clipped
    /// first where the run has a `max_grad_norm`); the other runs' values and state are left
    /// exactly as they are.
    pub fn step<M: Module>(
        &mut self,
        lrs: &[LearningRate],
        active: &[bool],
        module: M,
        grads: &mut GradientsParams,
    ) -> M {
        assert!(lrs.len() == self.runs() && active.len() == self.runs());
        self.grad_sq_norms.iter_mut().for_each(|n| *n = 0.0);
        let clipped = self.clip(&module, grads, active);
        module.map(&mut StepMapper {
            optimizer: self,
            lrs,
            active,
            grads,
            clipped,
            index: 0,
        })
    }

    /// Where an active run has a bound: every gradient on the host (the norm needs them all
    /// before the first parameter moves) and each run's [`clip_coefficient`] (1 for runs
    /// without a bound). `None` otherwise, and the step reads the gradients one by one.
    fn clip(
        &self,
        module: &impl Module,
        grads: &mut GradientsParams,
        active: &[bool],
    ) -> Option<Clipped> {
        let bounded: Vec<Option<f64>> = (0..self.runs())
            .map(|r| self.max_grad_norms[r].filter(|_| active[r]))
            .collect();
        if bounded.iter().all(Option::is_none) {
            return None;
        }
        struct Take<'a> {
            grads: &'a mut GradientsParams,
            host: Vec<Option<TensorData>>,
        }
        impl ModuleVisitor for Take<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let grad = self.grads.remove::<D>(param.id).map(Tensor::into_data);
                self.host.push(grad);
            }
        }
        let mut take = Take {
            grads,
            host: Vec::new(),
        };
        module.visit(&mut take);
        let runs = self.runs();
        let mut sq_norms = vec![0.0f64; runs];
        for grad in take.host.iter().flatten() {
            let grad = grad.as_slice::<f32>().expect("pgrl gradients are f32");
            let chunk = grad.len() / runs;
            for (run, sq) in sq_norms.iter_mut().enumerate() {
                if bounded[run].is_some() {
                    *sq += sum_of_squares_f64(&grad[run * chunk..(run + 1) * chunk]);
                }
            }
        }
        let scales = bounded
            .iter()
            .zip(&sq_norms)
            .map(|(bound, sq)| bound.map_or(1.0, |c| clip_coefficient(c, sq.sqrt())))
            .collect();
        Some(Clipped {
            grads: take.host,
            scales,
        })
    }

    fn update_tensor(
        &mut self,
        index: usize,
        lrs: &[LearningRate],
        active: &[bool],
        scales: Option<&[f32]>,
        mut param: TensorData,
        mut grad: TensorData,
    ) -> TensorData {
        let numel = grad.num_elements();
        let runs = self.runs();
        let chunk = numel / runs;
        if self.params.len() == index {
            self.params.push(ParamState::new(&self.rules, numel));
        }
        let state = &mut self.params[index];
        let values = param
            .as_mut_slice::<f32>()
            .expect("pgrl parameters are f32");
        let grad = grad.as_mut_slice::<f32>().expect("pgrl gradients are f32");
        for run in (0..runs).filter(|&r| active[r]) {
            let span = run * chunk..(run + 1) * chunk;
            let (p, g) = (&mut values[span.clone()], &mut grad[span.clone()]);
            // The diagnostic is the norm before clipping.
            self.grad_sq_norms[run] += sum_of_squares(g);
            if let Some(&scale) = scales.map(|s| &s[run])
                && scale != 1.0
            {
                g.iter_mut().for_each(|x| *x *= scale);
            }
            match &self.rules[run] {
                Rule::Adam(hyper) => {
                    let (m, v) = (&mut state.m[span.clone()], &mut state.v[span]);
                    let moments = if state.steps[run] == 0 {
                        Moments::Init { m, v }
                    } else {
                        Moments::Update { m, v }
                    };
                    adam_update(hyper, lrs[run], state.steps[run] + 1, p, g, moments);
                }
                Rule::Sgd => sgd_update(lrs[run], p, g),
            }
            state.steps[run] += 1;
        }
        param
    }

    /// Run `run`'s state alone: the optimiser of its one-run network.
    pub fn run_optimizer(&self, run: usize) -> NetOptimizer {
        let runs = self.runs();
        let params = self
            .params
            .iter()
            .map(|p| {
                let chunk = p.m.len() / runs;
                ParamState {
                    steps: vec![p.steps[run]],
                    m: p.m[run * chunk..(run + 1) * chunk].to_vec(),
                    v: p.v[run * chunk..(run + 1) * chunk].to_vec(),
                }
            })
            .collect();
        NetOptimizer {
            rules: vec![self.rules[run]],
            params,
            grad_sq_norms: vec![self.grad_sq_norms[run]],
            max_grad_norms: vec![self.max_grad_norms[run]],
        }
    }

    /// The optimiser of a batch from its runs' one-run optimisers, in order. A run that has
    /// not stepped yet may have no state; the others must have one per parameter.
    pub fn stack(runs: &[&NetOptimizer]) -> Result<NetOptimizer> {
        let rules: Vec<Rule> = runs.iter().map(|o| o.rules[0]).collect();
        if rules
            .iter()
            .any(|r| matches!(r, Rule::Sgd) != matches!(rules[0], Rule::Sgd))
        {
            bail!("runs of one batch must all use Adam or all SGD");
        }
        let bounds = runs.iter().map(|o| o.max_grad_norms[0]).collect();
        let Some(shape) = runs.iter().find(|o| !o.params.is_empty()) else {
            return Ok(NetOptimizer::new(rules).with_max_grad_norms(bounds));
        };
        let mut params = Vec::with_capacity(shape.params.len());
        for (i, template) in shape.params.iter().enumerate() {
            let mut p = ParamState {
                steps: Vec::new(),
                m: Vec::new(),
                v: Vec::new(),
            };
            for o in runs {
                match o.params.get(i) {
                    Some(q) if q.m.len() == template.m.len() => {
                        p.steps.push(q.steps[0]);
                        p.m.extend_from_slice(&q.m);
                        p.v.extend_from_slice(&q.v);
                    }
                    None if o.params.is_empty() => {
                        p.steps.push(0);
                        p.m.extend(std::iter::repeat_n(0.0, template.m.len()));
                        p.v.extend(std::iter::repeat_n(0.0, template.v.len()));
                    }
                    _ => bail!("runs of one batch have different network shapes"),
                }
            }
            params.push(p);
        }
        let grad_sq_norms = runs.iter().map(|o| o.grad_sq_norms[0]).collect();
        Ok(NetOptimizer {
            rules,
            params,
            grad_sq_norms,
            max_grad_norms: bounds,
        })
    }

    /// Run `run`'s state as the bytes of the optimiser record Burn's `Adam` (or `Sgd`)
    /// would have saved after training `module` — that run's own single-run network, whose
    /// parameters come in the same order as this optimiser's.
    pub fn run_record(&self, run: usize, module: &impl Module) -> Result<Vec<u8>> {
        let bytes = match self.rules[run] {
            // SGD has no state: Burn's empty record.
            Rule::Sgd => SgdConfig::new().init().into_bytes()?,
            Rule::Adam(_) => {
                let states: VecDeque<Option<HostMoments>> = self
                    .params
                    .iter()
                    .map(|p| p.run_moments(run, self.runs()))
                    .collect();
                let queue = Arc::new(Mutex::new(states));
                let mut burn_opt: ModuleOptimizer = Inject(queue.clone()).into();
                if !self.params.is_empty() {
                    // Inject hands each parameter its state and leaves its value alone.
                    let _ = burn_opt.step(0.0, module.clone(), zero_grads(module));
                }
                if !queue.lock().expect("no poisoned lock").is_empty() {
                    bail!("optimiser state does not fit the network (parameter count)");
                }
                burn_opt.into_bytes()?
            }
        };
        Ok(bytes.to_vec())
    }

    /// Loads run `run`'s state from a record written by [`Self::run_record`] (or by Burn's
    /// `Adam` for the one-run network `module`, whose parameter ids the record is keyed by).
    pub fn load_run_record(
        &mut self,
        run: usize,
        module: &impl Module,
        bytes: &[u8],
    ) -> Result<()> {
        let bytes = Bytes::from_bytes_vec(bytes.to_vec());
        if self.rules[run] == Rule::Sgd {
            // Nothing to restore, but the section must still be a readable record.
            SgdConfig::new()
                .init()
                .from_bytes(bytes)
                .context("bad optimiser record")?;
            return Ok(());
        }
        let found = Arc::new(Mutex::new(Vec::new()));
        let burn_opt: ModuleOptimizer = Extract(found.clone()).into();
        let mut burn_opt = burn_opt.from_bytes(bytes).context("bad optimiser record")?;
        let _ = burn_opt.step(0.0, module.clone(), zero_grads(module));
        let found = std::mem::take(&mut *found.lock().expect("no poisoned lock"));
        let runs = self.runs();
        if self.params.is_empty() {
            self.params = found
                .iter()
                .map(|(numel, _)| ParamState::new(&self.rules, numel * runs))
                .collect();
        }
        if found.len() != self.params.len() {
            bail!(
                "optimiser state has {} parameters, the network {}",
                found.len(),
                self.params.len()
            );
        }
        for (state, (numel, moments)) in self.params.iter_mut().zip(found) {
            if state.steps.len() * numel != state.m.len() {
                bail!("optimiser state does not fit the network (parameter size)");
            }
            let span = run * numel..(run + 1) * numel;
            match moments {
                Some(h) if h.m.len() == numel && h.v.len() == numel => {
                    state.m[span.clone()].copy_from_slice(&h.m);
                    state.v[span].copy_from_slice(&h.v);
                    state.steps[run] = h.time;
                }
                Some(_) => bail!("optimiser state does not fit the network (moment size)"),
                None => state.steps[run] = 0,
            }
        }
        Ok(())
    }
}

impl ParamState {
    fn new(rules: &[Rule], numel: usize) -> Self {
        let moments = if matches!(rules[0], Rule::Adam(_)) {
            numel
        } else {
            0
        };
        Self {
            steps: vec![0; rules.len()],
            m: vec![0.0; moments],
            v: vec![0.0; moments],
        }
    }

    fn run_moments(&self, run: usize, runs: usize) -> Option<HostMoments> {
        let chunk = self.m.len() / runs;
        let span = run * chunk..(run + 1) * chunk;
        (self.steps[run] > 0).then(|| HostMoments {
            time: self.steps[run],
            m: self.m[span.clone()].to_vec(),
            v: self.v[span].to_vec(),
        })
    }
}

/// Σ x², in eight f32 lanes (so that it vectorises: it runs on every update, for the
/// gradient-norm diagnostic) summed in f64 at the end. The lanes depend only on the slice,
/// so a run's norm is the same whatever other runs share its cohort.
fn sum_of_squares(values: &[f32]) -> f64 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (lane, &x) in lanes.iter_mut().zip(chunk) {
            *lane += x * x;
        }
    }
    for (lane, &x) in lanes.iter_mut().zip(rest) {
        *lane += x * x;
    }
    lanes.iter().map(|&l| f64::from(l)).sum()
}

/// The factor PyTorch's `clip_grad_norm_` multiplies a gradient of global L2 norm
/// `total_norm` by under the bound `max_norm`: min(1, max_norm / (total_norm + 1e-6)),
/// here in f64 and rounded once to f32 (PyTorch works in the gradient's f32). The 1e-6
/// means that a norm just below the bound (within 1e-6) is scaled too, by a factor a hair
/// below 1, as in PyTorch; a NaN norm gives NaN, as `torch.clamp` does.
pub fn clip_coefficient(max_norm: f64, total_norm: f64) -> f32 {
    let coef = max_norm / (total_norm + 1e-6);
    (if coef > 1.0 { 1.0 } else { coef }) as f32
}

/// Σ x² in f64 (each square exact), four lanes: the norm clipping divides by. In f64, not
/// the diagnostic's f32 lanes, so that entries the subnormal flush drops cannot move it.
fn sum_of_squares_f64(values: &[f32]) -> f64 {
    let mut lanes = [0.0f64; 4];
    let chunks = values.chunks_exact(4);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (lane, &x) in lanes.iter_mut().zip(chunk) {
            *lane += f64::from(x) * f64::from(x);
        }
    }
    for (lane, &x) in lanes.iter_mut().zip(rest) {
        *lane += f64::from(x) * f64::from(x);
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3])
}

/// A clipped step's gradients, taken to the host in module order (`None`: no gradient),
/// and each run's factor.
struct Clipped {
    grads: Vec<Option<TensorData>>,
    scales: Vec<f32>,
}

/// Walks a module's parameters in order and updates each one that has a gradient.
struct StepMapper<'a> {
    optimizer: &'a mut NetOptimizer,
    lrs: &'a [LearningRate],
    active: &'a [bool],
    grads: &'a mut GradientsParams,
    /// Set for a clipped step: the gradients come from here, not from `grads`.
    clipped: Option<Clipped>,
    index: usize,
}

impl ModuleMapper for StepMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let index = self.index;
        self.index += 1;
        let grad = match &mut self.clipped {
            Some(c) => c.grads.get_mut(index).and_then(Option::take),
            None => self.grads.remove::<D>(id).map(Tensor::into_data),
        };
        let Some(grad) = grad else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let tensor = tensor.inner();
        let device = tensor.device();
        let scales = self.clipped.as_ref().map(|c| c.scales.as_slice());
        let updated = self.optimizer.update_tensor(
            index,
            self.lrs,
            self.active,
            scales,
            tensor.into_data(),
            grad,
        );
        let updated = Tensor::<D>::from_data(updated, &device);
        Param::from_mapped_value(id, Tensor::from_inner(updated).require_grad(), mapper)
    }
}

/// One parameter's Adam state of one run, on the host.
#[derive(Debug, Clone)]
struct HostMoments {
    time: usize,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Hands `edit` the gradient of every parameter of `module` that has one, as host vectors in
/// module order, and puts the edited values back (same shapes, same device).
pub fn edit_gradients(
    module: &impl Module,
    grads: &mut GradientsParams,
    edit: impl FnOnce(&mut [Vec<f32>]),
) {
    /// A gradient's parameter, shape and device.
    type Place = (ParamId, Vec<usize>, Device);
    struct Take<'a> {
        grads: &'a mut GradientsParams,
        taken: Vec<Place>,
        host: Vec<Vec<f32>>,
    }
    impl ModuleVisitor for Take<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(grad) = self.grads.remove::<D>(param.id) {
                self.taken
                    .push((param.id, grad.dims().to_vec(), grad.device()));
                self.host.push(host_vec(grad));
            }
        }
    }
    let mut take = Take {
        grads,
        taken: Vec::new(),
        host: Vec::new(),
    };
    module.visit(&mut take);
    let Take {
        grads,
        taken,
        mut host,
    } = take;
    edit(&mut host);
    struct Put<'a> {
        grads: &'a mut GradientsParams,
        values: std::vec::IntoIter<(Place, Vec<f32>)>,
    }
    impl ModuleVisitor for Put<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(((id, shape, device), values)) = self.values.as_slice().first().cloned() {
                if id != param.id {
                    return;
                }
                self.values.next();
                let data = TensorData::new(values, shape);
                self.grads
                    .register(id, Tensor::<D>::from_data(data, &device));
            }
        }
    }
    let values: Vec<_> = taken.into_iter().zip(host).collect();
    module.visit(&mut Put {
        grads,
        values: values.into_iter(),
    });
}

/// Zero gradients for every parameter of `module` (to make Burn visit each one).
fn zero_grads(module: &impl Module) -> GradientsParams {
    struct Zeros(GradientsParams);
    impl ModuleVisitor for Zeros {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.register(param.id, param.val().inner().zeros_like());
        }
    }
    let mut zeros = Zeros(GradientsParams::new());
    module.visit(&mut zeros);
    zeros.0
}

/// A Burn optimiser that leaves each parameter as it is and gives it the next state from
/// the queue: stepping a `ModuleOptimizer` around it once puts host state into Burn's own
/// (private) optimiser state, which Burn then serialises in its record format.
#[derive(Clone)]
struct Inject(Arc<Mutex<VecDeque<Option<HostMoments>>>>);

/// The reverse of [`Inject`]: records each parameter's state (and size) as Burn hands it.
#[derive(Clone)]
struct Extract(Arc<Mutex<Vec<ParamFound>>>);

/// A parameter's element count and Adam state (if it has stepped), in module order.
type ParamFound = (usize, Option<HostMoments>);

fn adam_state_to_device<const D: usize>(mut state: AdamState<D>, device: &Device) -> AdamState<D> {
    state.momentum = state.momentum.to_device(device);
    state
}

fn host_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("pgrl optimiser state is f32")
}

impl Optimizer for Inject {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        _lr: LearningRate,
        tensor: Tensor<D>,
        _grad: Tensor<D>,
        _state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let next = self
            .0
            .lock()
            .expect("no poisoned lock")
            .pop_front()
            .flatten();
        let (shape, device) = (tensor.shape(), tensor.device());
        let state = next.map(|h| {
            let t = |v: Vec<f32>| Tensor::from_data(TensorData::new(v, shape.clone()), &device);
            AdamState::new(AdaptiveMomentumState::new(h.time, t(h.m), t(h.v)))
        });
        (tensor, state)
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        adam_state_to_device(state, device)
    }
}

impl Optimizer for Extract {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        _lr: LearningRate,
        tensor: Tensor<D>,
        _grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let moments = state.clone().map(|s| HostMoments {
            time: s.momentum.time,
            m: host_vec(s.momentum.moment_1),
            v: host_vec(s.momentum.moment_2),
        });
        self.0
            .lock()
            .expect("no poisoned lock")
            .push((tensor.shape().num_elements(), moments));
        (tensor, state)
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        adam_state_to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::DeviceKind;
    use burn::nn::Linear;
    use burn::optim::AdamConfig;

    const HYPER: AdamHyper = AdamHyper {
        beta1: 0.9,
        beta2: 0.999,
        epsilon: 1e-8,
    };

    fn linear(device: &Device) -> Linear {
        let w: Vec<f32> = (0..12)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.13)
            .collect();
        Linear {
            weight: Param::from_data(TensorData::new(w, [4, 3]), device),
            bias: Some(Param::from_data(
                TensorData::new(vec![0.1f32, -0.2, 0.3], [3]),
                device,
            )),
        }
    }

    fn values(l: &Linear) -> Vec<u32> {
        let mut out = host_vec(l.weight.val());
        out.extend(host_vec(l.bias.as_ref().unwrap().val()));
        out.into_iter().map(f32::to_bits).collect()
    }

    fn grads(l: &Linear, step: usize, device: &Device) -> GradientsParams {
        let x = Tensor::<2>::from_data(
            TensorData::new(
                (0..8)
                    .map(|i| (i as f32 - 3.5) * (step as f32 + 0.7))
                    .collect(),
                [2, 4],
            ),
            device,
        );
        GradientsParams::from_grads(l.forward(x).square().sum().backward(), l)
    }

    /// Several steps with varied gradients give Burn's results bit for bit (both rules,
    /// both devices), and the state round-trips through Burn's record: Burn's Adam loaded
    /// from our record and we loaded from Burn's continue identically.
    #[test]
    fn bit_identical_to_burn_and_record_compatible() {
        for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
            let device = kind.autodiff();
            for rule in [Rule::Adam(HYPER), Rule::Sgd] {
                let mut ours = NetOptimizer::new(vec![rule]);
                let mut theirs = match rule {
                    Rule::Adam(_) => AdamConfig::new().with_epsilon(1e-8).init(),
                    Rule::Sgd => SgdConfig::new().init(),
                };
                let (mut a, mut b) = (linear(&device), linear(&device));
                for step in 0..6 {
                    let (mut ga, gb) = (grads(&a, step, &device), grads(&b, step, &device));
                    a = ours.step(&[3e-3], &[true], a, &mut ga);
                    b = theirs.step(3e-3, b, gb);
                    assert_eq!(values(&a), values(&b), "{kind:?} {rule:?} step {step}");
                }
                let mut theirs_from_ours = theirs
                    .clone()
                    .from_bytes(Bytes::from_bytes_vec(ours.run_record(0, &a).unwrap()))
                    .unwrap();
                let mut ours_from_theirs = NetOptimizer::new(vec![rule]);
                ours_from_theirs
                    .load_run_record(0, &b, &theirs.into_bytes().unwrap())
                    .unwrap();
                let (a2, b2) = (a.clone(), b.clone());
                let a3 = theirs_from_ours.step(1e-3, a2, grads(&a, 9, &device));
                let b3 = ours_from_theirs.step(&[1e-3], &[true], b2, &mut grads(&b, 9, &device));
                assert_eq!(values(&a3), values(&b3), "{kind:?} {rule:?} after reload");
            }
        }
    }

    /// Half the units' gradients stop after 50 steps (a ReLU that no longer fires), the
    /// rest shrink geometrically: over 20,000 Adam steps the moments go subnormal, the
    /// guarded update flushes them (its v is 0 where the exact v is subnormal) and still
    /// gives the exact update's parameters bit for bit; the controls come back on drop.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn flushing_subnormals_leaves_parameters_exact() {
        let hyper = AdamHyper {
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
        };
        let n = 37;
        let init: Vec<f32> = (0..n).map(|i| (i as f32 - 18.0) * 0.037 + 0.01).collect();
        let (mut p_fast, mut m_fast, mut v_fast) = (init.clone(), vec![0.0; n], vec![0.0; n]);
        let (mut p_exact, mut m_exact, mut v_exact) = (init, vec![0.0; n], vec![0.0; n]);
        let mut flushed_somewhere = false;
        let controls = |word: u32| word & !0x3f; // the low six bits are sticky flags
        let before = crate::subnormals::read_mxcsr();
        for step in 1..=20_000usize {
            let g: Vec<f32> = (0..n)
                .map(|i| match (i % 2, step) {
                    (0, s) if s > 50 => 0.0,
                    (0, s) => ((i + s) as f32).sin() * 1e-15,
                    _ => ((i * 3 + step) as f32).cos() * 0.5f32.powi((step / 400) as i32),
                })
                .collect();
            let moments = |m, v| match step {
                1 => Moments::Init { m, v },
                _ => Moments::Update { m, v },
            };
            {
                let _flush = crate::subnormals::FlushSubnormals::new();
                assert_eq!(
                    controls(crate::subnormals::read_mxcsr()),
                    controls(before) | 0x8040
                );
                let fast = moments(&mut m_fast, &mut v_fast);
                adam_update(&hyper, 1e-3, step, &mut p_fast, &g, fast);
            }
            let exact = moments(&mut m_exact, &mut v_exact);
            adam_update(&hyper, 1e-3, step, &mut p_exact, &g, exact);
            let bits = |x: &[f32]| x.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&p_fast), bits(&p_exact), "step {step}");
            flushed_somewhere |= v_exact
                .iter()
                .zip(&v_fast)
                .any(|(e, f)| e.is_subnormal() && *f == 0.0);
        }
        assert!(
            flushed_somewhere,
            "the test never reached subnormal moments"
        );
        assert_eq!(
            controls(crate::subnormals::read_mxcsr()),
            controls(before),
            "controls restored"
        );
    }

    /// The gradient of a [`linear`]'s weight and bias, given on the host.
    fn given_grads(l: &Linear, weight: &[f32], bias: &[f32], device: &Device) -> GradientsParams {
        let plain = device.clone().without_autodiff();
        let mut grads = GradientsParams::new();
        let w = TensorData::new(weight.to_vec(), [4, 3]);
        grads.register(l.weight.id, Tensor::<2>::from_data(w, &plain));
        let b = TensorData::new(bias.to_vec(), [3]);
        grads.register(
            l.bias.as_ref().unwrap().id,
            Tensor::<1>::from_data(b, &plain),
        );
        grads
    }

    /// A clipped step equals, bit for bit, the computation by hand: the global norm ‖g‖
    /// over weight and bias in f64, g · min(1, c/(‖g‖ + 1e-6)) with the factor rounded to
    /// f32, then the rule (SGD: p − g·lr; Adam: [`adam_update`], itself Burn's bit for bit)
    /// — over several steps, on both devices. The gradients are multiples of 1/8, so that
    /// Σg² is exact in any order. The diagnostic keeps the norm before clipping.
    #[test]
    fn clipped_step_is_the_hand_computation() {
        let bound = 0.75;
        for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
            let device = kind.autodiff();
            for rule in [Rule::Adam(HYPER), Rule::Sgd] {
                let mut opt = NetOptimizer::new(vec![rule]).with_max_grad_norms(vec![Some(bound)]);
                let mut l = linear(&device);
                let mut expected: Vec<f32> = values(&l).into_iter().map(f32::from_bits).collect();
                let (mut m, mut v) = (vec![0.0f32; 15], vec![0.0f32; 15]);
                for step in 1..=4usize {
                    let g: Vec<f32> = (0..15)
                        .map(|i| ((i * 5 + step * 3) % 13) as f32 / 8.0 - 0.75)
                        .collect();
                    let norm = g.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>().sqrt();
                    let factor = (bound / (norm + 1e-6)).min(1.0) as f32;
                    assert!(factor < 0.5, "the test should clip");
                    let clipped: Vec<f32> = g.iter().map(|&x| x * factor).collect();
                    let lr = 1e-2;
                    match rule {
                        Rule::Sgd => {
                            for (p, &x) in expected.iter_mut().zip(&clipped) {
                                *p -= x * lr as f32;
                            }
                        }
                        Rule::Adam(h) => {
                            // Weight and bias are separate tensors: one update each.
                            for span in [0..12, 12..15] {
                                let moments = match step {
                                    1 => Moments::Init {
                                        m: &mut m[span.clone()],
                                        v: &mut v[span.clone()],
                                    },
                                    _ => Moments::Update {
                                        m: &mut m[span.clone()],
                                        v: &mut v[span.clone()],
                                    },
                                };
                                adam_update(
                                    &h,
                                    lr,
                                    step,
                                    &mut expected[span.clone()],
                                    &clipped[span],
                                    moments,
                                );
                            }
                        }
                    }
                    let mut grads = given_grads(&l, &g[..12], &g[12..], &device);
                    l = opt.step(&[lr], &[true], l, &mut grads);
                    let bits: Vec<u32> = expected.iter().map(|x| x.to_bits()).collect();
                    assert_eq!(values(&l), bits, "{kind:?} {rule:?} step {step}");
                    assert_eq!(opt.last_grad_norm(0), sum_of_squares(&g).sqrt());
                }
            }
        }
    }

    /// A bound above the norm (by more than the 1e-6) changes nothing bit for bit, with
    /// Burn's own gradients on both devices and both rules; a bound just below it scales.
    #[test]
    fn a_norm_below_the_bound_is_not_touched() {
        for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
            let device = kind.autodiff();
            for rule in [Rule::Adam(HYPER), Rule::Sgd] {
                let mut plain = NetOptimizer::new(vec![rule]);
                let mut loose = NetOptimizer::new(vec![rule]);
                let mut tight = NetOptimizer::new(vec![rule]);
                let (mut a, mut b, mut c) = (linear(&device), linear(&device), linear(&device));
                for step in 0..5 {
                    let mut ga = grads(&a, step, &device);
                    let norm = {
                        let mut probe = NetOptimizer::new(vec![Rule::Sgd]);
                        let _ =
                            probe.step(&[0.0], &[true], a.clone(), &mut grads(&a, step, &device));
                        probe.last_grad_norm(0)
                    };
                    loose = loose.with_max_grad_norms(vec![Some(norm * 1.001 + 1e-5)]);
                    tight = tight.with_max_grad_norms(vec![Some(norm * 0.999)]);
                    a = plain.step(&[3e-3], &[true], a, &mut ga);
                    let (mut gb, mut gc) = (grads(&b, step, &device), grads(&c, step, &device));
                    b = loose.step(&[3e-3], &[true], b, &mut gb);
                    c = tight.step(&[3e-3], &[true], c, &mut gc);
                    assert_eq!(values(&a), values(&b), "{kind:?} {rule:?} step {step}");
                    // (Adam's step is nearly invariant to the gradient's scale: SGD shows it.)
                    if rule == Rule::Sgd {
                        assert_ne!(values(&a), values(&c), "{kind:?} step {step}");
                    }
                    assert_eq!(plain.last_grad_norm(0), loose.last_grad_norm(0));
                }
            }
        }
    }

    /// On pgrl's stacked network (two runs of a two-hidden-layer MLP, six parameter
    /// tensors), the clipped step equals scaling each run's slice of every gradient by the
    /// factor computed by hand from all six, then the unclipped step: the norm spans the
    /// whole network, and only the run's own slices.
    #[test]
    fn stacked_network_clipping_equals_scaled_gradients() {
        use crate::nets::{MlpConfig, StackedMlp};
        struct Gather<'a>(&'a GradientsParams, Vec<Vec<f32>>);
        impl ModuleVisitor for Gather<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.1.push(host_vec(self.0.get::<D>(param.id).unwrap()));
            }
        }
        struct Scale<'a>(&'a GradientsParams, &'a [f32], GradientsParams);
        impl ModuleVisitor for Scale<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let g = self.0.get::<D>(param.id).unwrap();
                let (shape, device) = (g.shape(), g.device());
                let mut v = host_vec(g);
                let chunk = v.len() / self.1.len();
                for (i, x) in v.iter_mut().enumerate() {
                    *x *= self.1[i / chunk];
                }
                let t = Tensor::<D>::from_data(TensorData::new(v, shape), &device);
                self.2.register(param.id, t);
            }
        }
        let bounds = [0.3, 1e6];
        for kind in [DeviceKind::Ndarray, DeviceKind::Flex] {
            let device = kind.autodiff();
            let mlps: Vec<_> = (0..2)
                .map(|k| {
                    MlpConfig::new(4, vec![8, 6], 2).init(&device, &mut crate::rng::init_rng(k))
                })
                .collect();
            let make = || StackedMlp::stack(&mlps.iter().collect::<Vec<_>>(), &device);
            let (mut ours, mut reference) = (make(), make());
            let mut clipped = NetOptimizer::new(vec![Rule::Adam(HYPER); 2])
                .with_max_grad_norms(bounds.iter().map(|&b| Some(b)).collect());
            let mut plain = NetOptimizer::new(vec![Rule::Adam(HYPER); 2]);
            for step in 0..4 {
                let x: Vec<f32> = (0..40)
                    .map(|i| ((i * 7 + step) % 9) as f32 * 0.4 - 1.5)
                    .collect();
                let x = Tensor::<3>::from_data(TensorData::new(x, [2, 5, 4]), &device);
                let loss = |net: &StackedMlp| net.forward(x.clone()).square().sum();
                let mut g_ours = GradientsParams::from_grads(loss(&ours).backward(), &ours);
                let g_ref = GradientsParams::from_grads(loss(&reference).backward(), &reference);
                let mut gather = Gather(&g_ref, Vec::new());
                reference.visit(&mut gather);
                assert_eq!(gather.1.len(), 6);
                let factors: Vec<f32> = (0..2)
                    .map(|run| {
                        let sq: f64 = gather
                            .1
                            .iter()
                            .map(|g| {
                                let chunk = g.len() / 2;
                                g[run * chunk..(run + 1) * chunk]
                                    .iter()
                                    .map(|&x| f64::from(x).powi(2))
                                    .sum::<f64>()
                            })
                            .sum();
                        (bounds[run] / (sq.sqrt() + 1e-6)).min(1.0) as f32
                    })
                    .collect();
                assert!(factors[0] < 1.0 && factors[1] == 1.0, "{factors:?}");
                let mut scale = Scale(&g_ref, &factors, GradientsParams::new());
                reference.visit(&mut scale);
                let mut g_scaled = scale.2;
                ours = clipped.step(&[1e-2; 2], &[true; 2], ours, &mut g_ours);
                reference = plain.step(&[1e-2; 2], &[true; 2], reference, &mut g_scaled);
                let params = |net: &StackedMlp| -> Vec<u32> {
                    net.layers
                        .iter()
                        .flat_map(|l| {
                            let mut v = host_vec(l.weight.val());
                            v.extend(host_vec(l.bias.val()));
                            v
                        })
                        .map(f32::to_bits)
                        .collect()
                };
                assert_eq!(params(&ours), params(&reference), "{kind:?} step {step}");
            }
        }
    }

    /// Stacked runs are clipped each by its own norm: every run of a cohort (one clipped,
    /// one under its bound, one without a bound, one sitting the step out) ends exactly
    /// where it ends alone.
    #[test]
    fn clipping_is_per_run() {
        let device = DeviceKind::Flex.autodiff();
        let plain = device.clone().without_autodiff();
        let param = |w: Vec<f32>, rows: usize| -> Param<Tensor<2>> {
            Param::from_data(TensorData::new(w, [rows, 3]), &device)
        };
        let grads_for = |p: &Param<Tensor<2>>, g: Vec<f32>, rows: usize| {
            let mut grads = GradientsParams::new();
            grads.register(
                p.id,
                Tensor::<2>::from_data(TensorData::new(g, [rows, 3]), &plain),
            );
            grads
        };
        let w = [
            [0.5f32, -1.0, 2.0],
            [0.25, 0.75, -0.5],
            [1.5, 0.1, -0.3],
            [0.0, 0.2, 0.4],
        ];
        let g = [
            [3.0f32, -4.0, 1.0],
            [0.01, 0.02, -0.03],
            [2.0, 2.0, -1.0],
            [5.0, 5.0, 5.0],
        ];
        let bounds = vec![Some(0.5), Some(10.0), None, Some(0.1)];
        let active = [true, true, true, false];
        for rule in [Rule::Adam(HYPER), Rule::Sgd] {
            let mut opt = NetOptimizer::new(vec![rule; 4]).with_max_grad_norms(bounds.clone());
            let mut p = param(w.concat(), 4);
            for _ in 0..3 {
                let mut grads = grads_for(&p, g.concat(), 4);
                p = opt.step(&[1e-2; 4], &active, p, &mut grads);
            }
            let stacked = host_vec(p.val());
            for run in 0..4 {
                let mut alone =
                    NetOptimizer::new(vec![rule]).with_max_grad_norms(vec![bounds[run]]);
                let mut q = param(w[run].to_vec(), 1);
                for _ in 0..opt.steps(run) {
                    let mut grads = grads_for(&q, g[run].to_vec(), 1);
                    q = alone.step(&[1e-2], &[true], q, &mut grads);
                }
                assert_eq!(
                    host_vec(q.val()),
                    stacked[run * 3..run * 3 + 3],
                    "{rule:?} run {run}"
                );
            }
            assert_eq!(stacked[9..], w[3], "the idle run did not move");
        }
    }

    /// Two runs stacked in one tensor: each moves as it would alone, an inactive run does
    /// not move at all, and each run's learning rate only affects that run.
    #[test]
    fn runs_are_independent() {
        let device = DeviceKind::Flex.autodiff();
        let plain = device.clone().without_autodiff();
        let param = |w: Vec<f32>, dims: Vec<usize>| -> Param<Tensor<2>> {
            Param::from_data(TensorData::new(w, dims), &device)
        };
        let grads_for = |p: &Param<Tensor<2>>, g: Vec<f32>, dims: Vec<usize>| {
            let mut grads = GradientsParams::new();
            grads.register(
                p.id,
                Tensor::<2>::from_data(TensorData::new(g, dims), &plain),
            );
            grads
        };
        let (w, g) = (
            [[0.5f32, -1.0, 2.0], [0.25, 0.75, -0.5]],
            [[0.1f32, -0.3, 0.2], [-0.4, 0.05, 0.6]],
        );
        let lrs = [1e-2, 3e-2];
        let mut opt = NetOptimizer::new(vec![Rule::Adam(HYPER); 2]);
        let mut p = param(w.concat(), vec![2, 3]);
        let schedule = [[true, true], [true, false], [true, true]];
        for active in &schedule {
            let mut grads = grads_for(&p, g.concat(), vec![2, 3]);
            p = opt.step(&lrs, active, p, &mut grads);
        }
        assert_eq!((opt.steps(0), opt.steps(1)), (3, 2));
        let stacked = host_vec(p.val());
        for run in 0..2 {
            let mut alone = NetOptimizer::new(vec![Rule::Adam(HYPER)]);
            let mut q = param(w[run].to_vec(), vec![1, 3]);
            for _ in 0..opt.steps(run) {
                let mut grads = grads_for(&q, g[run].to_vec(), vec![1, 3]);
                q = alone.step(&lrs[run..=run], &[true], q, &mut grads);
            }
            assert_eq!(
                host_vec(q.val()),
                stacked[run * 3..run * 3 + 3],
                "run {run}"
            );
        }
    }
}
