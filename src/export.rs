//! `pgrl export`: a run's policy as a standard ONNX model (opset 17), everything between
//! the env's observation and the action in one graph, as `pgrl eval --greedy` computes it
//! ([`crate::policy::Policy`]):
//!
//! 1. `env.observation_scale` (a float32 `Mul`, as the env wrapper multiplies);
//! 2. the saved observation normalisation of a2c / ppo runs, in float64 as
//!    `normalize.rs` computes it: `Cast` to double, `Sub` μ, `Div` √(σ² + ε), `Clip` ±10,
//!    `Cast` back to float — the same operations, so the same bits;
//! 3. the policy MLP (`MatMul`, `Add`, and `Relu` or `Tanh`);
//! 4. the action: `ArgMax` of the logits (ties to the lowest index, as pgrl), or the
//!    Gaussian's mean squashed onto the box (low + (tanh(μ) + 1)·½·(high − low)) or clipped
//!    to it (`Max`, `Min`).
//!
//! Inputs: `observation`, float32 `[batch, obs_dim]`. Outputs: `action` (int64 `[batch]`,
//! or float32 `[batch, d]`), then `logits` (`[batch, actions]`) or `mean` and `log_std`
//! (`[batch, d]`; log σ clamped as pgrl clamps it), then `value` (v̂ of the value network,
//! float32 `[batch]`). The model's `metadata_props` say what it was exported from (keys
//! `pgrl.*`). pgrl has no action masks, frame stacking or recurrent policies, so the
//! graph has none of them.
//!
//! [`samples`] plays greedy episodes and records what the policy computes at every
//! visited observation (and at every gridworld cell), for `scripts/check_onnx.py` to
//! compare an exported file with.

use crate::algo::distribution::PolicyHead;
use crate::algo::to_host;
use crate::config::Activation;
use crate::env::{Action, ActionSpace};
use crate::nets::Mlp;
use crate::normalize::{CLIP, EPSILON};
use crate::onnx::{
    AttributeValue, DOUBLE, Dim, FLOAT, Graph, INT64, IR_VERSION, Initializer, Model, Node, OPSET,
    TensorValues, ValueInfo,
};
use crate::policy::{Distribution, Policy};
use anyhow::Result;
use burn::module::Module;
use serde::Serialize;

/// The graph under construction: nodes and constants, with generated names.
struct Builder {
    nodes: Vec<Node>,
    initializers: Vec<Initializer>,
}

impl Builder {
    /// A constant of the graph; a name given again names the constant it already has
    /// (the activations' scalars are shared by every layer).
    fn constant(&mut self, name: &str, dims: Vec<i64>, data: TensorValues) -> String {
        if let Some(known) = self.initializers.iter().find(|i| i.name == name) {
            assert_eq!(
                (&known.dims, &known.data),
                (&dims, &data),
                "constant {name}"
            );
            return name.to_string();
        }
        self.initializers.push(Initializer {
            name: name.to_string(),
            dims,
            data,
        });
        name.to_string()
    }

    fn scalar(&mut self, name: &str, v: f32) -> String {
        self.constant(name, vec![], TensorValues::Float(vec![v]))
    }

    fn vector(&mut self, name: &str, v: Vec<f32>) -> String {
        let dims = vec![v.len() as i64];
        self.constant(name, dims, TensorValues::Float(v))
    }

    /// Adds a node computing `output` (a fresh name where `None`) and returns its name.
    fn op(
        &mut self,
        op_type: &str,
        inputs: &[&str],
        attributes: Vec<(&str, AttributeValue)>,
        output: Option<&str>,
    ) -> String {
        let name = format!("{}_{}", op_type.to_lowercase(), self.nodes.len());
        let output = output.map_or_else(|| name.clone(), str::to_string);
        self.nodes.push(Node {
            name,
            op_type: op_type.to_string(),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: vec![output.clone()],
            attributes: attributes
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
        });
        output
    }

    /// An MLP of pgrl's (`nets::Mlp`), its output named `output`.
    fn mlp(&mut self, prefix: &str, mlp: &Mlp, input: &str, output: Option<&str>) -> String {
        let mlp = mlp.valid();
        let last = mlp.layers.len() - 1;
        let mut x = input.to_string();
        for (i, layer) in mlp.layers.iter().enumerate() {
            let [d_in, d_out] = layer.weight.val().dims();
            let w = self.constant(
                &format!("{prefix}.layers.{i}.weight"),
                vec![d_in as i64, d_out as i64],
                TensorValues::Float(to_host(layer.weight.val())),
            );
            let bias = layer.bias.as_ref().expect("pgrl layers have biases").val();
            let b = self.vector(&format!("{prefix}.layers.{i}.bias"), to_host(bias));
            let product = self.op("MatMul", &[&x, &w], vec![], None);
            x = self.op(
                "Add",
                &[&product, &b],
                vec![],
                if i == last { output } else { None },
            );
            if i < last {
                x = self.activation(mlp.activation, &x);
            }
        }
        x
    }

    /// pgrl's hidden activation (`nets::activate`). tanh is the standard `Tanh`: pgrl's
    /// own 1 − 2/(e^{2x} + 1) is within a few ulp of it, less than the rounding of the
    /// matrix products' other orders, and the six ops it takes made a CartPole policy's
    /// onnxruntime call 1.6 times as long (docs/performance.md).
    fn activation(&mut self, activation: Activation, x: &str) -> String {
        match activation {
            Activation::Relu => self.op("Relu", &[x], vec![], None),
            Activation::Tanh => self.op("Tanh", &[x], vec![], None),
        }
    }
}

fn info(name: &str, elem_type: i32, shape: Vec<Dim>, doc: &str) -> ValueInfo {
    ValueInfo {
        name: name.to_string(),
        elem_type,
        shape,
        doc: doc.to_string(),
    }
}

fn batch() -> Dim {
    Dim::Param("batch".to_string())
}

/// The ONNX model of `policy`, as `pgrl eval --greedy` plays it (see the module's doc).
pub fn model(policy: &Policy) -> Model {
    let agent = policy.agent();
    let mut b = Builder {
        nodes: Vec::new(),
        initializers: Vec::new(),
    };
    let n = policy.observation_dim();
    let mut x = "observation".to_string();
    if let Some(scale) = policy.observation_scale() {
        let s = b.vector("observation_scale", scale.to_vec());
        x = b.op("Mul", &[&x, &s], vec![], None);
    }
    if let Some(stats) = &agent.observation_stats {
        let mean = b.constant(
            "normalization.mean",
            vec![n as i64],
            TensorValues::Double(stats.mean.clone()),
        );
        let std = b.constant(
            "normalization.std",
            vec![n as i64],
            TensorValues::Double(stats.var.iter().map(|v| (v + EPSILON).sqrt()).collect()),
        );
        let lo = b.constant(
            "normalization.min",
            vec![],
            TensorValues::Double(vec![-CLIP]),
        );
        let hi = b.constant(
            "normalization.max",
            vec![],
            TensorValues::Double(vec![CLIP]),
        );
        let wide = b.op(
            "Cast",
            &[&x],
            vec![("to", AttributeValue::Int(DOUBLE.into()))],
            None,
        );
        let centred = b.op("Sub", &[&wide, &mean], vec![], None);
        let scaled = b.op("Div", &[&centred, &std], vec![], None);
        let clipped = b.op("Clip", &[&scaled, &lo, &hi], vec![], None);
        x = b.op(
            "Cast",
            &[&clipped],
            vec![("to", AttributeValue::Int(FLOAT.into()))],
            Some("normalized_observation"),
        );
    }
    let mut outputs = Vec::new();
    match &agent.head {
        PolicyHead::MultiCategorical { .. } => {
            unreachable!("pgrl export refuses multi-discrete policies")
        }
        PolicyHead::Categorical { actions } => {
            b.mlp("policy", &agent.policy.mlp, &x, Some("logits"));
            b.op(
                "ArgMax",
                &["logits"],
                vec![
                    ("axis", AttributeValue::Int(1)),
                    ("keepdims", AttributeValue::Int(0)),
                    ("select_last_index", AttributeValue::Int(0)),
                ],
                Some("action"),
            );
            outputs.push(info(
                "action",
                INT64,
                vec![batch()],
                "the greedy action: the arg-max of the logits (ties to the lowest index)",
            ));
            outputs.push(info(
                "logits",
                FLOAT,
                vec![batch(), Dim::Fixed(*actions as i64)],
                "the policy's logits (π = softmax)",
            ));
        }
        PolicyHead::Gaussian(g) => {
            let d = g.dim as i64;
            let row = b.mlp(
                "policy",
                &agent.policy.mlp,
                &x,
                (!g.state_dependent).then_some("mean"),
            );
            let raw_log_std = if g.state_dependent {
                let slice = |b: &mut Builder, name: &str, from: i64, to: i64, out: Option<&str>| {
                    let starts = b.constant(
                        &format!("{name}.starts"),
                        vec![1],
                        TensorValues::Int64(vec![from]),
                    );
                    let ends = b.constant(
                        &format!("{name}.ends"),
                        vec![1],
                        TensorValues::Int64(vec![to]),
                    );
                    let axes = b.constant(
                        &format!("{name}.axes"),
                        vec![1],
                        TensorValues::Int64(vec![1]),
                    );
                    b.op("Slice", &[&row, &starts, &ends, &axes], vec![], out)
                };
                slice(&mut b, "mean_slice", 0, d, Some("mean"));
                slice(&mut b, "log_std_slice", d, 2 * d, None)
            } else {
                let v = b.constant(
                    "policy.log_std",
                    vec![1, d],
                    TensorValues::Float(agent.policy.log_std_host()),
                );
                let shape = b.op("Shape", &["mean"], vec![], None);
                b.op("Expand", &[&v, &shape], vec![], None)
            };
            let lo = b.scalar("log_std.min", g.log_std_min);
            let hi = b.scalar("log_std.max", g.log_std_max);
            b.op("Clip", &[&raw_log_std, &lo, &hi], vec![], Some("log_std"));
            let low = b.vector("action.low", g.low.clone());
            if g.squash {
                let range: Vec<f32> = g.low.iter().zip(&g.high).map(|(l, h)| h - l).collect();
                let range = b.vector("action.range", range);
                let one = b.scalar("const.one", 1.0);
                let half = b.scalar("const.half", 0.5);
                let t = b.op("Tanh", &["mean"], vec![], None);
                let t1 = b.op("Add", &[&t, &one], vec![], None);
                let h = b.op("Mul", &[&t1, &half], vec![], None);
                let r = b.op("Mul", &[&h, &range], vec![], None);
                b.op("Add", &[&low, &r], vec![], Some("action"));
            } else {
                let high = b.vector("action.high", g.high.clone());
                let above = b.op("Max", &["mean", &low], vec![], None);
                b.op("Min", &[&above, &high], vec![], Some("action"));
            }
            let doc = if g.squash {
                "the greedy action: the mean squashed onto the box, low + (tanh(mean) + 1)/2 (high - low)"
            } else {
                "the greedy action: the mean clipped to the box"
            };
            outputs.push(info("action", FLOAT, vec![batch(), Dim::Fixed(d)], doc));
            outputs.push(info(
                "mean",
                FLOAT,
                vec![batch(), Dim::Fixed(d)],
                "the Gaussian's mean (before the squash or clip)",
            ));
            outputs.push(info(
                "log_std",
                FLOAT,
                vec![batch(), Dim::Fixed(d)],
                "the Gaussian's log σ (clamped to the config's bounds)",
            ));
        }
    }
    let v = b.mlp("value", &agent.value.mlp, &x, None);
    let flat = b.constant("value.shape", vec![1], TensorValues::Int64(vec![-1]));
    b.op("Reshape", &[&v, &flat], vec![], Some("value"));
    outputs.push(info(
        "value",
        FLOAT,
        vec![batch()],
        "the value network's v̂(s)",
    ));
    let config = policy.config();
    Model {
        ir_version: IR_VERSION,
        opsets: vec![(String::new(), OPSET)],
        producer_name: "pgrl".to_string(),
        producer_version: env!("CARGO_PKG_VERSION").to_string(),
        doc: format!(
            "{} run {}: the policy as `pgrl eval --greedy` plays it",
            config.name,
            policy.run()
        ),
        graph: Graph {
            name: config.name.clone(),
            doc: String::new(),
            nodes: b.nodes,
            initializers: b.initializers,
            inputs: vec![info(
                "observation",
                FLOAT,
                vec![batch(), Dim::Fixed(n as i64)],
                "the env's observation (before observation_scale and normalisation)",
            )],
            outputs,
        },
        metadata: metadata(policy),
    }
}

/// The hash of a run's config as `pgrl.config_hash` gives it: FNV-1a 64 of the JSON of
/// the keys that change what the run computes (`Config::trained_value`).
pub fn config_hash(config: &crate::config::Config) -> String {
    let json = serde_json::to_vec(&config.trained_value()).expect("a config serialises");
    format!("fnv1a64:{:016x}", crate::util::fnv1a(&json))
}

fn metadata(policy: &Policy) -> Vec<(String, String)> {
    let config = policy.config();
    let agent = policy.agent();
    let (distribution, action) = match &agent.head {
        PolicyHead::Categorical { .. } | PolicyHead::MultiCategorical { .. } => {
            ("categorical", "argmax".to_string())
        }
        PolicyHead::Gaussian(g) if g.squash => {
            ("gaussian", "mean, tanh-squashed onto the box".into())
        }
        PolicyHead::Gaussian(_) => ("gaussian", "mean, clipped to the box".into()),
    };
    let action_space = match policy.action_space() {
        ActionSpace::Discrete(n) => serde_json::json!({"type": "discrete", "n": n}),
        ActionSpace::MultiDiscrete(nvec) => {
            serde_json::json!({"type": "multi_discrete", "nvec": nvec})
        }
        ActionSpace::Box { low, high } => {
            serde_json::json!({"type": "box", "low": low, "high": high})
        }
    };
    let entries: Vec<(&str, String)> = vec![
        ("pgrl.version", env!("CARGO_PKG_VERSION").to_string()),
        ("pgrl.experiment", config.name.clone()),
        ("pgrl.run", policy.run().to_string()),
        ("pgrl.trained_episodes", policy.trained_episodes().to_string()),
        ("pgrl.env", config.env.label()),
        ("pgrl.env_title", config.env.title()),
        ("pgrl.algorithm", config.algorithm.as_str().to_string()),
        (
            "pgrl.observation_space",
            serde_json::json!({"type": "box", "dtype": "float32", "shape": [policy.observation_dim()]})
                .to_string(),
        ),
        ("pgrl.action_space", action_space.to_string()),
        ("pgrl.distribution", distribution.to_string()),
        ("pgrl.action", action),
        (
            "pgrl.observation_scale",
            serde_json::to_string(&policy.observation_scale()).expect("floats serialise"),
        ),
        (
            "pgrl.observation_normalization",
            agent.observation_stats.is_some().to_string(),
        ),
        ("pgrl.config_hash", config_hash(config)),
        ("pgrl.config", config.trained_value().to_string()),
    ];
    entries
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
}

/// What the policy computed at a set of observations, for comparing an exported file with
/// (`scripts/check_onnx.py`): floats as float64 holding the float32 values exactly.
#[derive(Debug, Default, Serialize)]
pub struct SampleSet {
    pub observations: Vec<Vec<f64>>,
    /// The greedy actions: indices, or the box's components.
    pub actions: Vec<serde_json::Value>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub logits: Vec<Vec<f64>>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub mean: Vec<Vec<f64>>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub log_std: Vec<Vec<f64>>,
    pub value: Vec<f64>,
}

/// [`SampleSet`]s of a run: the observations its greedy episodes visit, and on a
/// gridworld every cell where the agent acts.
#[derive(Debug, Serialize)]
pub struct Samples {
    pub experiment: String,
    pub run: usize,
    /// The seed of the greedy episodes (`pgrl eval --seed`'s streams).
    pub seed: u64,
    pub episodes: usize,
    pub visited: SampleSet,
    /// A gridworld: the one-hot observation of every cell where the agent acts, in cell
    /// order, with `pgrl eval`'s greedy action there.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grid_cells: Option<SampleSet>,
}

fn wide(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

impl SampleSet {
    fn push(&mut self, policy: &Policy, observation: &[f32]) -> Result<Action> {
        let e = policy.evaluate(observation)?;
        self.observations.push(wide(observation));
        self.actions.push(match &e.action {
            Action::Discrete(a) => serde_json::json!(a),
            Action::MultiDiscrete(a) => serde_json::json!(a),
            Action::Box(v) => serde_json::json!(wide(v)),
        });
        match &e.distribution {
            Distribution::Categorical { logits } => self.logits.push(wide(logits)),
            Distribution::Gaussian { mean, log_std } => {
                self.mean.push(wide(mean));
                self.log_std.push(wide(log_std));
            }
        }
        self.value.push(f64::from(e.value));
        Ok(e.action)
    }
}

/// At least `count` observations that `policy`'s greedy episodes visit (whole episodes on
/// `pgrl eval --seed seed`'s env stream, at most `count` of them), with what the policy
/// computes at each.
pub fn samples(policy: &Policy, count: usize, seed: u64) -> Result<Samples> {
    let mut env = policy.make_env()?;
    let mut env_rng = crate::eval::eval_env_rng(seed);
    let mut visited = SampleSet::default();
    let mut episodes = 0;
    while visited.observations.len() < count && episodes < count.max(1) {
        let mut obs = env.reset(&mut env_rng)?;
        loop {
            let action = visited.push(policy, &obs)?;
            let step = env.act(&action)?;
            obs = step.observation;
            if step.terminated || step.truncated {
                break;
            }
        }
        episodes += 1;
    }
    let grid_cells = match policy.config().env.grid_world() {
        Some(world) => {
            let mut set = SampleSet::default();
            let n = world.num_cells();
            for i in (0..n).filter(|&i| world.cell_type(i).is_decision()) {
                let mut onehot = vec![0.0f32; n];
                onehot[i] = 1.0;
                set.push(policy, &onehot)?;
            }
            Some(set)
        }
        None => None,
    };
    Ok(Samples {
        experiment: policy.config().name.clone(),
        run: policy.run(),
        seed,
        episodes,
        visited,
        grid_cells,
    })
}
