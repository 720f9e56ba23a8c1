//! The fields of [`Config`] with their documentation: what `sfcomp train
//! --help-config` prints and unknown fields are checked against.

/// Every field of [`Config`] with its documentation, in declaration order.
pub const FIELD_DOCS: [(&str, &str); 41] = [
    (
        "env",
        "Robot: `pointmass2d`, `pointer2d` or `pointmass3d`.",
    ),
    (
        "agent",
        "Agent: `sac` (baseline) or a composition agent `sfgpi`, `msf`, `sfcpi`, `dac`, `dacgpi`.",
    ),
    (
        "features",
        "Feature set of `phi`: `simple`, `regular` or `augment` (the pointer has only `regular`).",
    ),
    (
        "train_task",
        "Task trained on (rewards of SAC; weights the composite explores with): `train` or `single` (or `eval-nav`, `eval-hov`, `mixture`).",
    ),
    (
        "eval_task",
        "Task evaluated on: `mixture` (transfer experiments), `train`, `single`, `eval-nav`, `eval-hov`.",
    ),
    (
        "also_eval",
        "Further tasks evaluated at every evaluation, a list of task names (e.g. `[\"eval-nav\"]`; empty: none); their returns go to `eval_also` in metrics.jsonl.",
    ),
    (
        "seed",
        "Seed of the networks, the robots and all training noise.",
    ),
    (
        "robots",
        "Robots stepped together.",
    ),
    (
        "episodes",
        "Training length in episodes of 500 vector steps (robot-steps = episodes x 500 x robots).",
    ),
    (
        "eval_every",
        "Evaluate and checkpoint every this many episodes (0: only at the start and the end).",
    ),
    (
        "eval_robots",
        "Freshly reset robots per evaluation (each runs one 500-step episode).",
    ),
    (
        "eval_seed",
        "Seed of the evaluation robots: the same start states at every evaluation.",
    ),
    (
        "batch_size",
        "Mini-batch size of each update.",
    ),
    (
        "buffer_size",
        "Replay buffer capacity (transitions). Below batch_size it trains (mini-batches are drawn with replacement) and `train` notes it.",
    ),
    (
        "updates_per_step",
        "Learner updates per vector step (once warm-up is over).",
    ),
    (
        "warmup",
        "Robot-steps of uniform random actions at the start; learning starts after them.",
    ),
    (
        "gamma",
        "Discount factor.",
    ),
    (
        "tau",
        "Polyak rate of the target SF (Q) networks, applied after every update.",
    ),
    (
        "lr_sf",
        "Adam learning rate of the SF networks (SAC: the Q networks).",
    ),
    (
        "lr_policy",
        "Adam learning rate of the policy.",
    ),
    (
        "lr_alpha",
        "Adam learning rate of the per-head log temperatures.",
    ),
    (
        "adam_beta1",
        "Adam beta1 (all optimisers).",
    ),
    (
        "adam_beta2",
        "Adam beta2 (all optimisers).",
    ),
    (
        "adam_eps",
        "Adam epsilon (all optimisers).",
    ),
    (
        "init_log_alpha",
        "Initial `log alpha` of every head.",
    ),
    (
        "target_entropy",
        "Entropy target of every head; leave out for `-A` (minus the action size).",
    ),
    (
        "target_action",
        "Bootstrap action of the SF target: `mean` (the reference's composition agents) or `sample` (the paper's Upsilon; the reference's SAC); leave out for the method's value: `sample` for SAC, `mean` otherwise.",
    ),
    (
        "target_entropy_bonus",
        "Subtract `alpha log pi` in the target (soft target); needs `target_action = \"sample\"`.",
    ),
    (
        "entropy_tuning",
        "Learn the temperatures toward `target_entropy` (false: every `alpha` stays `exp(init_log_alpha)`).",
    ),
    (
        "dropout",
        "Dropout after each hidden Linear of the SF networks (0 = off; the paper's UTD trick).",
    ),
    (
        "prioritized_replay",
        "Sample the replay buffer in proportion to each transition's TD error (proportional prioritised replay), its loss weighted by importance weights; false: uniform.",
    ),
    (
        "per_alpha",
        "Prioritised replay: the exponent of the priorities `(|TD error| + 1e-6)^alpha` (0: uniform).",
    ),
    (
        "per_beta",
        "Prioritised replay: the importance-weight exponent at the start, annealed linearly to 1 at the end of training.",
    ),
    (
        "policy_layer_norm",
        "A LayerNorm in each hidden layer of the policy (the reference: false).",
    ),
    (
        "policy_activation",
        "Activation of the policy's hidden layers: `silu` (the reference), `relu`, `tanh` or `selu`.",
    ),
    (
        "sf_layer_norm",
        "A LayerNorm in each hidden layer of the SF (SAC: Q) networks (the reference: true).",
    ),
    (
        "sf_activation",
        "Activation of the SF (SAC: Q) networks' hidden layers: `relu` (the reference), `silu`, `tanh` or `selu`.",
    ),
    (
        "reference_compat",
        "Reference-compatible composition (`softmax(g / n)` gating, `1 / sigma` weighting).",
    ),
    (
        "sync_every",
        "Vector steps between weight copies from the learner to the rollout composers.",
    ),
    (
        "threads",
        "Worker threads (0: one per core).",
    ),
    (
        "save_buffer",
        "Save the replay buffer with each checkpoint, so that a resumed run keeps its data.",
    ),
];
/// Names of every field of [`Config`], sorted.
pub fn field_names() -> Vec<String> {
    let mut names: Vec<String> = FIELD_DOCS.iter().map(|(n, _)| (*n).to_string()).collect();
    names.sort();
    names
}

/// The field docs, one `name  doc` line each, in declaration order.
pub fn field_docs() -> String {
    FIELD_DOCS
        .iter()
        .map(|(name, doc)| format!("{name:<22} {doc}\n"))
        .collect()
}
