//! The double DQN learner: online and target dueling nets, Adam, Huber loss, global-norm
//! gradient clipping, replay and epsilon-greedy exploration (Eq. 2).
//!
//! Invariants: every buffer the update touches is allocated in [`Dqn::new`]; the target net
//! only changes by a sync (hard copy or Polyak) or a parameter import; importing writes both
//! nets so a federated merge never leaves a stale target behind.

use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use xface_protocol::model::params::{DuelingSpec, ParamSet};

use super::adam::{Adam, AdamConfig};
use super::error::LearnerError;
use super::net::{BatchActs, DuelingNet, Topology, backward};
use super::replay::ReplayBuffer;
use super::schedule::EpsilonSchedule;

/// How the target network follows the online one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TargetUpdate {
    /// Copy the online parameters every `every` updates.
    Hard { every: u64 },
    /// After every update, `target <- tau * online + (1 - tau) * target`.
    Polyak { tau: f32 },
}

/// Learner hyperparameters. [`DqnConfig::new`] gives Table I's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DqnConfig {
    pub spec: DuelingSpec,
    /// Transitions kept (Table I: 1e5).
    pub replay_capacity: usize,
    /// Transitions per update (Table I: 128).
    pub batch_size: usize,
    /// Adam learning rate (Table I: 5e-4).
    pub lr: f32,
    /// Discount (Table I: 0.95).
    pub gamma: f32,
    pub adam: AdamConfig,
    /// Huber loss threshold (1.0, as `torch.nn.HuberLoss`).
    pub huber_delta: f32,
    /// Clip the global L2 gradient norm to this (10.0); `None` disables clipping.
    pub max_grad_norm: Option<f32>,
    /// Target network sync (hard copy every 1000 updates).
    pub target_update: TargetUpdate,
    /// Exploration over actions taken through [`Dqn::act`].
    pub epsilon: EpsilonSchedule,
    /// [`Dqn::update`] does nothing until the replay holds this many transitions (1000;
    /// never fewer than `batch_size`).
    pub learning_starts: usize,
    /// Seeds initialisation, exploration and replay sampling (separate ChaCha8 streams).
    pub seed: u64,
    /// Large-margin imitation (DQfD): on transitions stored with a demonstrator's action
    /// `e`, add `weight * (max_a [Q(s,a) + margin * (a != e)] - Q(s,e))` to the loss. The
    /// weight is 0 (off) by default; [`Dqn::set_imitation_weight`] changes it during training.
    #[serde(default)]
    pub imitation: Imitation,
}

/// The large-margin imitation term's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Imitation {
    pub margin: f32,
    pub weight: f32,
}

impl Default for Imitation {
    fn default() -> Self {
        Self {
            margin: 0.8,
            weight: 0.0,
        }
    }
}

impl DqnConfig {
    /// Table I defaults around `spec`.
    pub fn new(spec: DuelingSpec) -> Self {
        Self {
            spec,
            replay_capacity: 100_000,
            batch_size: 128,
            lr: 5e-4,
            gamma: 0.95,
            adam: AdamConfig::default(),
            huber_delta: 1.0,
            max_grad_norm: Some(10.0),
            target_update: TargetUpdate::Hard { every: 1000 },
            epsilon: EpsilonSchedule::default(),
            learning_starts: 1000,
            seed: 0,
            imitation: Imitation::default(),
        }
    }

    fn validate(&self) -> Result<(), LearnerError> {
        let bad = |s: &str| Err(LearnerError::InvalidConfig(s.to_string()));
        if self.batch_size == 0 {
            return bad("batch_size must be > 0");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr must be finite and > 0");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma must be in [0, 1]");
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return bad("huber_delta must be finite and > 0");
        }
        if let Some(c) = self.max_grad_norm
            && !(c.is_finite() && c > 0.0)
        {
            return bad("max_grad_norm must be finite and > 0");
        }
        match self.target_update {
            TargetUpdate::Hard { every: 0 } => bad("target_update.every must be > 0"),
            TargetUpdate::Polyak { tau } if !(tau > 0.0 && tau <= 1.0) => {
                bad("target_update.tau must be in (0, 1]")
            }
            _ => Ok(()),
        }
    }
}

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    /// Mean Huber loss over the batch.
    pub loss: f32,
    /// Mean |Q(s,a) - y| over the batch.
    pub td_abs_mean: f32,
    /// Global L2 norm of the gradient before clipping.
    pub grad_norm: f32,
    /// Mean large-margin imitation loss over demonstrated transitions (0 without any).
    pub imitation_loss: f32,
    /// Mean Q(s,a) of the batch (a cheap over-estimation monitor).
    pub q_mean: f32,
    /// False when the gradient was not finite and the step was skipped, so a bad batch
    /// never corrupts the parameters.
    pub applied: bool,
}

/// Preallocated batch state for one update.
#[derive(Clone, Debug)]
struct Workspace {
    batch: usize,
    /// `[input, 2 * batch]`: states in the first `batch` columns, next states after, so the
    /// online net evaluates both in one pass.
    x: DMatrix<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    dones: Vec<f32>,
    experts: Vec<u8>,
    online: BatchActs,
    target: BatchActs,
    dz: Vec<DMatrix<f32>>,
    touched: Vec<bool>,
    grads: Vec<f32>,
}

impl Workspace {
    fn new(topo: &Topology, batch: usize) -> Self {
        Self {
            batch,
            x: DMatrix::zeros(topo.input, 2 * batch),
            actions: vec![0; batch],
            rewards: vec![0.0; batch],
            dones: vec![0.0; batch],
            experts: vec![super::replay::NO_EXPERT; batch],
            online: BatchActs::new(topo, 2 * batch),
            target: BatchActs::new(topo, batch),
            dz: topo
                .layers
                .iter()
                .map(|l| DMatrix::zeros(l.fan_out, batch))
                .collect(),
            touched: vec![false; topo.layers.len()],
            grads: vec![0.0; topo.n_params],
        }
    }
}

/// Huber loss and its derivative at `td`.
#[inline]
fn huber(td: f32, delta: f32) -> (f32, f32) {
    if td.abs() <= delta {
        (0.5 * td * td, td)
    } else {
        (delta * (td.abs() - 0.5 * delta), delta * td.signum())
    }
}

#[inline]
fn argmax(xs: &[f32]) -> usize {
    // First maximum wins, as torch.argmax.
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}

/// A dueling double DQN agent's learner.
#[derive(Clone, Debug)]
pub struct Dqn {
    cfg: DqnConfig,
    online: DuelingNet,
    target: DuelingNet,
    adam: Adam,
    replay: ReplayBuffer,
    ws: Workspace,
    explore_rng: ChaCha8Rng,
    sample_rng: ChaCha8Rng,
    acts_taken: u64,
    updates: u64,
    lr: f32,
}

impl Dqn {
    /// Builds online and target nets (identical at start), Adam state, the replay buffer and
    /// every update buffer.
    pub fn new(cfg: DqnConfig) -> Result<Self, LearnerError> {
        cfg.validate()?;
        let topo = Topology::new(&cfg.spec)?;
        let stream = |s: u64| {
            let mut r = ChaCha8Rng::seed_from_u64(cfg.seed);
            r.set_stream(s);
            r
        };
        let params = topo.init_params(&mut stream(0));
        let online = DuelingNet::from_parts(topo.clone(), params.clone());
        let target = DuelingNet::from_parts(topo.clone(), params);
        let adam = Adam::new(cfg.adam, topo.n_params);
        let replay = ReplayBuffer::new(cfg.replay_capacity, topo.input)?;
        let ws = Workspace::new(&topo, cfg.batch_size);
        Ok(Self {
            lr: cfg.lr,
            explore_rng: stream(1),
            sample_rng: stream(2),
            cfg,
            online,
            target,
            adam,
            replay,
            ws,
            acts_taken: 0,
            updates: 0,
        })
    }

    pub fn config(&self) -> &DqnConfig {
        &self.cfg
    }

    pub fn online(&self) -> &DuelingNet {
        &self.online
    }

    /// The online net, e.g. to run [`DuelingNet::forward_one`] then read
    /// [`DuelingNet::layer_outputs`].
    pub fn online_mut(&mut self) -> &mut DuelingNet {
        &mut self.online
    }

    pub fn target(&self) -> &DuelingNet {
        &self.target
    }

    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Updates applied so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Actions chosen through [`Dqn::act`] so far (the epsilon clock).
    pub fn acts_taken(&self) -> u64 {
        self.acts_taken
    }

    /// Epsilon for the next [`Dqn::act`].
    pub fn epsilon(&self) -> f32 {
        self.cfg.epsilon.value(self.acts_taken)
    }

    pub fn lr(&self) -> f32 {
        self.lr
    }

    /// Changes the learning rate (for schedules driven by the caller).
    pub fn set_lr(&mut self, lr: f32) {
        self.lr = lr;
    }

    /// Online Q-values of one state.
    pub fn q_values(&mut self, state: &[f32]) -> Result<&[f32], LearnerError> {
        self.online.forward_one(state)
    }

    /// `argmax_a Q(state, a)` of the online net.
    pub fn greedy_action(&mut self, state: &[f32]) -> Result<usize, LearnerError> {
        Ok(argmax(self.online.forward_one(state)?))
    }

    /// Epsilon-greedy action; advances the epsilon clock.
    pub fn act(&mut self, state: &[f32]) -> Result<usize, LearnerError> {
        if state.len() != self.online.topo.input {
            return Err(LearnerError::StateLen {
                expected: self.online.topo.input,
                got: state.len(),
            });
        }
        let eps = self.epsilon();
        self.acts_taken += 1;
        if self.explore_rng.random::<f32>() < eps {
            Ok(self.explore_rng.random_range(0..self.online.topo.actions))
        } else {
            self.greedy_action(state)
        }
    }

    /// Changes the weight of the large-margin imitation term (0 turns it off).
    pub fn set_imitation_weight(&mut self, weight: f32) {
        self.cfg.imitation.weight = weight.max(0.0);
    }

    /// Stores a transition with a demonstrator's action `expert` for its state.
    pub fn push_demo(
        &mut self,
        state: &[f32],
        action: usize,
        reward: f32,
        next_state: &[f32],
        done: bool,
        expert: usize,
    ) -> Result<(), LearnerError> {
        let (a, e) = (self.action_code(action)?, self.action_code(expert)?);
        self.replay
            .push_with_expert(state, a, reward, next_state, done, e)
    }

    /// Stores a transition. `done` means terminal (no bootstrap); pass `false` on a
    /// time-limit truncation.
    pub fn push(
        &mut self,
        state: &[f32],
        action: usize,
        reward: f32,
        next_state: &[f32],
        done: bool,
    ) -> Result<(), LearnerError> {
        let a = self.action_code(action)?;
        self.replay.push(state, a, reward, next_state, done)
    }

    /// `action` as stored in the replay, or an error when the network has no such action.
    fn action_code(&self, action: usize) -> Result<u8, LearnerError> {
        let actions = self.online.topo.actions;
        u8::try_from(action)
            .ok()
            .filter(|_| action < actions)
            .ok_or(LearnerError::Action { action, actions })
    }

    /// One gradient step on a uniformly sampled batch, or `None` while the replay holds
    /// fewer than `max(learning_starts, batch_size)` transitions. Allocation-free.
    pub fn update(&mut self) -> Option<UpdateStats> {
        if self.replay.len() < self.cfg.learning_starts.max(self.cfg.batch_size) {
            return None;
        }
        let ws = &mut self.ws;
        let (s, s2) =
            ws.x.as_mut_slice()
                .split_at_mut(self.replay.dim() * ws.batch);
        self.replay.sample_into(
            &mut self.sample_rng,
            s,
            s2,
            &mut ws.actions,
            &mut ws.rewards,
            &mut ws.dones,
            &mut ws.experts,
        );
        Some(self.train_step())
    }

    /// One gradient step on a given batch (row `j` of each slice is transition `j`; states
    /// are `batch_size * input` values, sample-major). For fixed datasets and tests.
    pub fn update_with(
        &mut self,
        states: &[f32],
        actions: &[u8],
        rewards: &[f32],
        next_states: &[f32],
        dones: &[bool],
    ) -> Result<UpdateStats, LearnerError> {
        let b = self.ws.batch;
        let d = self.online.topo.input;
        for n in [actions.len(), rewards.len(), dones.len()] {
            if n != b {
                return Err(LearnerError::BatchLen {
                    expected: b,
                    got: n,
                });
            }
        }
        for st in [states, next_states] {
            if st.len() != b * d {
                return Err(LearnerError::StateLen {
                    expected: b * d,
                    got: st.len(),
                });
            }
        }
        let na = self.online.topo.actions;
        if let Some(&a) = actions.iter().find(|&&a| usize::from(a) >= na) {
            return Err(LearnerError::Action {
                action: a.into(),
                actions: na,
            });
        }
        let ws = &mut self.ws;
        let (s, s2) = ws.x.as_mut_slice().split_at_mut(d * b);
        s.copy_from_slice(states);
        s2.copy_from_slice(next_states);
        ws.actions.copy_from_slice(actions);
        ws.rewards.copy_from_slice(rewards);
        for (o, &dn) in ws.dones.iter_mut().zip(dones) {
            *o = f32::from(u8::from(dn));
        }
        ws.experts.fill(super::replay::NO_EXPERT);
        Ok(self.train_step())
    }

    /// Gradient of the last update (after clipping), flat in architecture order.
    pub fn last_grads(&self) -> &[f32] {
        &self.ws.grads
    }

    fn train_step(&mut self) -> UpdateStats {
        let ws = &mut self.ws;
        let topo = &self.online.topo;
        let b = ws.batch;
        let na = topo.actions;
        ws.online
            .forward(topo, &self.online.params, ws.x.as_slice());
        let next_states = &ws.x.as_slice()[topo.input * b..];
        ws.target.forward(topo, &self.target.params, next_states);

        // Eq. 2: the online net picks a' at s', the target net evaluates it.
        let inv_b = 1.0 / b as f32;
        let inv_a = 1.0 / na as f32;
        let (mut loss, mut td_abs, mut q_sum) = (0.0f64, 0.0f64, 0.0f64);
        let (mut imitation, mut demos) = (0.0f64, 0u32);
        let q_on = ws.online.q.as_slice();
        let q_tg = ws.target.q.as_slice();
        for i in 0..b {
            let a_star = argmax(&q_on[(b + i) * na..(b + i + 1) * na]);
            let next = q_tg[i * na + a_star];
            let y = ws.rewards[i] + self.cfg.gamma * (1.0 - ws.dones[i]) * next;
            let a = usize::from(ws.actions[i]);
            let qsa = q_on[i * na + a];
            let td = qsa - y;
            let (l, g) = huber(td, self.cfg.huber_delta);
            loss += f64::from(l);
            td_abs += f64::from(td.abs());
            q_sum += f64::from(qsa);
            // dQ(s,a) flows to V directly and to A through the mean subtraction.
            let g = g * inv_b;
            ws.dz[topo.value_out][(0, i)] = g;
            for k in 0..na {
                let onehot = if k == a { 1.0 } else { 0.0 };
                ws.dz[topo.adv_out][(k, i)] = g * (onehot - inv_a);
            }
            // Large-margin term: push Q(s, e) above every other action by `margin`. Its dQ is
            // +c at the violating action and -c at e; the two cancel in V and in mean(A).
            let e = usize::from(ws.experts[i]);
            let lambda = self.cfg.imitation.weight;
            if lambda > 0.0 && e < na {
                let q = &q_on[i * na..(i + 1) * na];
                let margin = self.cfg.imitation.margin;
                let mut best = (f32::NEG_INFINITY, e);
                for (k, &qk) in q.iter().enumerate() {
                    let v = qk + if k == e { 0.0 } else { margin };
                    if v > best.0 {
                        best = (v, k);
                    }
                }
                demos += 1;
                if best.1 != e {
                    imitation += f64::from(best.0 - q[e]);
                    let c = lambda * inv_b;
                    ws.dz[topo.adv_out][(best.1, i)] += c;
                    ws.dz[topo.adv_out][(e, i)] -= c;
                }
            }
        }
        backward(
            topo,
            &self.online.params,
            ws.x.as_slice(),
            &ws.online,
            &mut ws.dz,
            &mut ws.touched,
            &mut ws.grads,
        );
        let norm = ws
            .grads
            .iter()
            .map(|&g| f64::from(g) * f64::from(g))
            .sum::<f64>()
            .sqrt() as f32;
        let stats = UpdateStats {
            loss: (loss / b as f64) as f32,
            td_abs_mean: (td_abs / b as f64) as f32,
            grad_norm: norm,
            imitation_loss: if demos == 0 {
                0.0
            } else {
                (imitation / f64::from(demos)) as f32
            },
            q_mean: (q_sum / b as f64) as f32,
            applied: norm.is_finite(),
        };
        if !stats.applied {
            return stats;
        }
        if let Some(max) = self.cfg.max_grad_norm {
            // As torch.nn.utils.clip_grad_norm_.
            let coef = max / (norm + 1e-6);
            if coef < 1.0 {
                ws.grads.iter_mut().for_each(|g| *g *= coef);
            }
        }
        self.adam.step(self.lr, &mut self.online.params, &ws.grads);
        self.updates += 1;
        match self.cfg.target_update {
            TargetUpdate::Hard { every } => {
                if self.updates % every == 0 {
                    self.sync_target();
                }
            }
            TargetUpdate::Polyak { tau } => {
                for (t, &o) in self.target.params.iter_mut().zip(&self.online.params) {
                    *t += tau * (o - *t);
                }
            }
        }
        stats
    }

    /// Copies the online parameters into the target net.
    pub fn sync_target(&mut self) {
        self.target.params.copy_from_slice(&self.online.params);
    }

    /// The online net's parameters (names and shapes from [`DuelingSpec::architecture`]).
    pub fn export_params(&self) -> ParamSet {
        net_to_params(&self.online)
    }

    /// Loads parameters (e.g. a federated global model) into the online AND target nets.
    /// Adam moments are kept: the merged model is close to the local one and the moments
    /// still describe the loss surface; call [`Dqn::reset_optimizer`] to drop them.
    pub fn import_params(&mut self, p: &ParamSet) -> Result<(), LearnerError> {
        params_into(&mut self.online, p)?;
        self.sync_target();
        Ok(())
    }

    /// Loads parameters into the target net only (tools and tests).
    pub fn import_target_params(&mut self, p: &ParamSet) -> Result<(), LearnerError> {
        params_into(&mut self.target, p)
    }

    pub fn reset_optimizer(&mut self) {
        self.adam.reset();
    }
}

/// A net's parameters as a [`ParamSet`].
pub fn net_to_params(net: &DuelingNet) -> ParamSet {
    let mut off = 0;
    let values = net
        .topo
        .arch
        .tensors
        .iter()
        .map(|t| {
            let v = net.params[off..off + t.len()].to_vec();
            off += t.len();
            v
        })
        .collect();
    ParamSet {
        arch: net.topo.arch.clone(),
        values,
    }
}

/// Overwrites a net's parameters after checking names, shapes, lengths and finiteness.
pub fn params_into(net: &mut DuelingNet, p: &ParamSet) -> Result<(), LearnerError> {
    p.check_same_arch(&net.topo.arch)?;
    if p.values.len() != p.arch.tensors.len() {
        return Err(xface_protocol::model::params::LayoutError::TensorCount {
            expected: p.arch.tensors.len(),
            got: p.values.len(),
        }
        .into());
    }
    for (t, v) in p.arch.tensors.iter().zip(&p.values) {
        if v.len() != t.len() {
            return Err(xface_protocol::model::params::LayoutError::TensorLen {
                name: t.name.clone(),
                expected: t.len(),
                got: v.len(),
            }
            .into());
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(LearnerError::NonFinite {
                name: t.name.clone(),
            });
        }
    }
    let mut off = 0;
    for v in &p.values {
        net.params[off..off + v.len()].copy_from_slice(v);
        off += v.len();
    }
    Ok(())
}
