//! Export of a trained actor's deterministic action (observation -> action, with the
//! observation normalizer folded in) to ONNX, for deployment outside Rust.
//!
//! The few ONNX messages needed are declared here with their field numbers from
//! onnx.proto3 and encoded with prost (opset 17, IR version 8).

use std::path::Path;

use anyhow::{Result, bail};
use burn::module::Module;
use burn::nn::Linear;
use prost::Message;

use super::dqn::Dqn;
use super::estimator::{EstimatorConfig, EstimatorNet, EstimatorTargets, band_frequency};
use super::nn::{Mlp, values};
use super::policy::{Actor, FlowActor, ScaleBound};
use super::ppo::{HistoryNet, Ppo};

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(string, tag = "2")]
    producer_name: String,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
}

#[derive(Clone, PartialEq, Message)]
struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    name: String,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(float, tag = "2")]
    f: f32,
    #[prost(int64, tag = "3")]
    i: i64,
    /// FLOAT = 1, INT = 2.
    #[prost(int32, tag = "20")]
    r#type: i32,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    /// FLOAT = 1, INT64 = 7.
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(float, repeated, tag = "4")]
    float_data: Vec<f32>,
    #[prost(int64, repeated, tag = "7")]
    int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    name: String,
}

#[derive(Clone, PartialEq, Message)]
struct ValueInfoProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TypeProto {
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
struct Dimension {
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

/// Builds the graph node by node, naming intermediate values.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    n: usize,
}

impl Builder {
    fn fresh(&mut self, stem: &str) -> String {
        self.n += 1;
        format!("{stem}_{}", self.n)
    }

    fn constant(&mut self, stem: &str, dims: &[usize], data: Vec<f32>) -> String {
        let name = self.fresh(stem);
        self.inits.push(TensorProto {
            dims: dims.iter().map(|d| *d as i64).collect(),
            data_type: 1,
            float_data: data,
            int64_data: vec![],
            name: name.clone(),
        });
        name
    }

    fn ints(&mut self, stem: &str, data: Vec<i64>) -> String {
        let name = self.fresh(stem);
        self.inits.push(TensorProto {
            dims: vec![data.len() as i64],
            data_type: 7,
            float_data: vec![],
            int64_data: data,
            name: name.clone(),
        });
        name
    }

    fn op(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: out.clone(),
            op_type: op.into(),
            attribute: attrs,
        });
        out
    }

    /// One linear layer (x W + b) as a Gemm.
    fn linear(&mut self, l: &Linear, x: &str) -> String {
        let w = l.weight.val();
        let dims = w.dims();
        let wn = self.constant("w", &dims, values(w));
        let b = l
            .bias
            .as_ref()
            .map(|b| values(b.val()))
            .unwrap_or_else(|| vec![0.0; dims[1]]);
        let bn = self.constant("b", &[dims[1]], b);
        self.op("Gemm", &[x, &wn, &bn], vec![])
    }

    fn mlp(&mut self, net: &Mlp, x: &str) -> String {
        let n = net.layers.len();
        let mut h = x.to_string();
        for (i, l) in net.layers.iter().enumerate() {
            h = self.linear(l, &h);
            if i + 1 < n {
                h = self.op(
                    "Elu",
                    &[&h],
                    vec![AttributeProto {
                        name: "alpha".into(),
                        f: 1.0,
                        i: 0,
                        r#type: 1,
                    }],
                );
            }
        }
        h
    }

    /// Columns [from, from + len) of a [N, C] value.
    fn columns(&mut self, x: &str, from: usize, len: usize) -> String {
        let s = self.ints("starts", vec![from as i64]);
        let e = self.ints("ends", vec![(from + len) as i64]);
        let a = self.ints("axes", vec![1]);
        self.op("Slice", &[x, &s, &e, &a], vec![])
    }
}

fn value_info(name: &str, cols: usize) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: 1,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension {
                            dim_value: None,
                            dim_param: Some("batch".into()),
                        },
                        Dimension {
                            dim_value: Some(cols as i64),
                            dim_param: None,
                        },
                    ],
                }),
            }),
        }),
    }
}

/// Writes `path`: input `obs` [batch, obs_dim] (raw, as the env gives it), output
/// `action` [batch, act_dim], equal to `Ppo::act_deterministic`.
pub fn export_actor(ppo: &Ppo, path: &Path) -> Result<()> {
    let (od, ad) = (ppo.obs_norm.dim(), ppo.act_dim);
    let mut g = Builder::default();
    // The graph is built in the order the actor computes; value names number the nodes
    // in that order.
    let mut x = normalizer_nodes(&mut g, ppo, od);
    let model = ppo.model.valid();
    let normalized = x.clone();
    let mut feat_dim = od;
    if let Some(h) = &model.history {
        (x, feat_dim) = history_nodes(&mut g, h, &x, od);
    }
    if let (Some(net), Some(t), Some(cfg)) =
        (&model.estimator, &ppo.estimator_targets, &ppo.cfg.estimator)
    {
        x = estimator_nodes(&mut g, net, t, cfg, &x, &normalized);
        feat_dim += t.feature_dim(cfg);
    }
    let out = match &model.actor {
        Actor::Gaussian(a) => g.mlp(&a.mean, &x),
        Actor::Flow(f) => flow_nodes(&mut g, f, &x, feat_dim, ad),
    };
    let last = g.op("Identity", &[&out], vec![]);
    if let Some(n) = g.nodes.last_mut() {
        n.output = vec!["action".into()];
    } else {
        bail!("empty graph");
    }
    let _ = last;
    crate::core::files::write(path, actor_model(g, od, ad).encode_to_vec())
}

/// Writes `path`: the selector's Q-values for inputs `obs` [batch, obs_dim] (the raw actor
/// observation, normalized inside by the goal-tracking policy's normalizer, as
/// `selector_obs` does) and `previous` [batch, 1] (the previous choice, -1 at an
/// episode's start); output `q` [batch, options], equal to the selector's Q-network.
pub fn export_selector(dqn: &Dqn, goal: &Ppo, path: &Path) -> Result<()> {
    let od = goal.obs_norm.dim();
    let mut g = Builder::default();
    let x = normalizer_nodes(&mut g, goal, od);
    let mut h = g.op("Concat", &[&x, "previous"], concat_columns());
    let layers = dqn.online.layers();
    for (i, l) in layers.iter().enumerate() {
        h = g.linear(l, &h);
        if i + 1 < layers.len() {
            h = g.op("Relu", &[&h], vec![]);
        }
    }
    if let Some(n) = g.nodes.last_mut() {
        n.output = vec!["q".into()];
    }
    let model = model_of(
        g,
        "selector",
        vec![value_info("obs", od), value_info("previous", 1)],
        value_info("q", dqn.cfg.actions),
    );
    crate::core::files::write(path, model.encode_to_vec())
}

/// The running normalizer, folded in: clip((x - mean) / std, -5, 5), when the actor
/// normalizes and the statistics exist; returns the normalized value's name.
fn normalizer_nodes(g: &mut Builder, ppo: &Ppo, od: usize) -> String {
    let mut x = "obs".to_string();
    if ppo.cfg.normalize_obs && ppo.obs_norm.count >= 2.0 {
        let n = &ppo.obs_norm;
        let mean: Vec<f32> = n.mean.iter().map(|m| *m as f32).collect();
        let inv: Vec<f32> =
            n.m2.iter()
                .map(|s| (1.0 / (s / n.count + 1e-8).sqrt()) as f32)
                .collect();
        let m = g.constant("mean", &[od], mean);
        let k = g.constant("inv_std", &[od], inv);
        let lo = g.constant("lo", &[], vec![-n.clip as f32]);
        let hi = g.constant("hi", &[], vec![n.clip as f32]);
        let c = g.op("Sub", &[&x, &m], vec![]);
        let c = g.op("Mul", &[&c, &k], vec![]);
        x = g.op("Clip", &[&c, &lo, &hi], vec![]);
    }
    x
}

/// HWC-LoCo A.5's history encoder and merger: [current frame, merged history] and its
/// width.
fn history_nodes(g: &mut Builder, h: &HistoryNet, x: &str, od: usize) -> (String, usize) {
    let frame = od / h.frames.max(1);
    let enc_out = h
        .encoder
        .layers
        .last()
        .map_or(0, |l| l.weight.val().dims()[1]);
    let merged_out = h
        .merger
        .layers
        .last()
        .map_or(0, |l| l.weight.val().dims()[1]);
    let per = g.ints("shape", vec![-1, frame as i64]);
    let frames = g.op("Reshape", &[x, &per], vec![]);
    let enc = g.mlp(&h.encoder, &frames);
    let all = g.ints("shape", vec![-1, (h.frames * enc_out) as i64]);
    let flat = g.op("Reshape", &[&enc, &all], vec![]);
    let merged = g.mlp(&h.merger, &flat);
    let current = g.columns(x, 0, frame);
    let x = g.op("Concat", &[&current, &merged], concat_columns());
    (x, frame + merged_out)
}

/// HWC-LoCo 4.3's estimator: [plain estimates, sin and cos of the ZMP estimates'
/// bands, latent mean] after the observation features `x`
/// (`EstimatorNet::policy_features`); the estimator reads the normalized observation.
fn estimator_nodes(
    g: &mut Builder,
    net: &EstimatorNet,
    t: &EstimatorTargets,
    cfg: &EstimatorConfig,
    x: &str,
    normalized: &str,
) -> String {
    let (e, l, bands) = (t.columns.len(), cfg.latent, cfg.fourier_bands);
    let split = t.encoded_from.min(e);
    let enc = g.mlp(&net.encoder, normalized);
    let mut parts = vec![x.to_string(), g.columns(&enc, 0, split)];
    if split < e && bands > 0 {
        let m = e - split;
        // angles = zmp_estimates @ F, F[i, i * bands + k] = 2^k pi.
        let mut f = vec![0.0f32; m * m * bands];
        for i in 0..m {
            for k in 0..bands {
                f[i * m * bands + i * bands + k] = band_frequency(k);
            }
        }
        let fm = g.constant("bands", &[m, m * bands], f);
        let zmp = g.columns(&enc, split, m);
        let angles = g.op("MatMul", &[&zmp, &fm], vec![]);
        parts.push(g.op("Sin", &[&angles], vec![]));
        parts.push(g.op("Cos", &[&angles], vec![]));
    }
    parts.push(g.columns(&enc, e, l));
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    g.op("Concat", &refs, concat_columns())
}

/// The flow actor's deterministic action: z = 0, then the couplings inverted in
/// reverse order.
fn flow_nodes(g: &mut Builder, f: &FlowActor, x: &str, feat_dim: usize, ad: usize) -> String {
    let zeros = g.constant("zeros", &[feat_dim, ad], vec![0.0; feat_dim * ad]);
    let mut a = g.op("MatMul", &[x, &zeros], vec![]);
    for c in f.couplings.iter().rev() {
        let mask = values(c.mask.clone());
        let free: Vec<f32> = mask.iter().map(|m| 1.0 - m).collect();
        let mn = g.constant("mask", &[ad], mask);
        let fr = g.constant("free", &[ad], free);
        let kept = g.op("Mul", &[&a, &mn], vec![]);
        let inp = g.op("Concat", &[&kept, x], concat_columns());
        let o = g.mlp(&c.net, &inp);
        let s = g.columns(&o, 0, ad);
        let t = g.columns(&o, ad, ad);
        let s = bounded_scale(g, f, s);
        let s = g.op("Mul", &[&s, &fr], vec![]);
        let t = g.op("Mul", &[&t, &fr], vec![]);
        let d = g.op("Sub", &[&a, &t], vec![]);
        let ns = g.op("Neg", &[&s], vec![]);
        let e = g.op("Exp", &[&ns], vec![]);
        a = g.op("Mul", &[&d, &e], vec![]);
    }
    a
}

/// A coupling's log-scale `s` under the flow's bound (as `FlowActor` applies it).
fn bounded_scale(g: &mut Builder, f: &FlowActor, s: String) -> String {
    let l = f.limit as f32;
    match f.bound {
        ScaleBound::None => s,
        ScaleBound::Clip => {
            let lo = g.constant("lo", &[], vec![-l]);
            let hi = g.constant("hi", &[], vec![l]);
            g.op("Clip", &[&s, &lo, &hi], vec![])
        }
        ScaleBound::Tanh => {
            let th = g.op("Tanh", &[&s], vec![]);
            let k = g.constant("limit", &[], vec![l]);
            g.op("Mul", &[&th, &k], vec![])
        }
        ScaleBound::NoScale => {
            let z = g.constant("zero", &[], vec![0.0]);
            g.op("Mul", &[&s, &z], vec![])
        }
    }
}

/// The attributes of a Concat along the columns (axis 1).
fn concat_columns() -> Vec<AttributeProto> {
    vec![AttributeProto {
        name: "axis".into(),
        f: 0.0,
        i: 1,
        r#type: 2,
    }]
}

/// The finished actor graph as a model.
fn actor_model(g: Builder, od: usize, ad: usize) -> ModelProto {
    model_of(
        g,
        "actor",
        vec![value_info("obs", od)],
        value_info("action", ad),
    )
}

/// A finished graph as a model: opset 17, IR version 8.
fn model_of(
    g: Builder,
    name: &str,
    input: Vec<ValueInfoProto>,
    output: ValueInfoProto,
) -> ModelProto {
    ModelProto {
        ir_version: 8,
        producer_name: "hwcpipe".into(),
        graph: Some(GraphProto {
            node: g.nodes,
            name: name.into(),
            initializer: g.inits,
            input,
            output: vec![output],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: 17,
        }],
    }
}
