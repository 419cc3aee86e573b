//! Many missions stepped in one call, into buffers the caller allocated once.
//!
//! Autoreset is Gymnasium's `NEXT_STEP`: the step that ends a mission reports its last
//! observation with `terminated` or `truncated` set; the next step ignores that mission's
//! actions, resets it (the next mission of its seed sequence) and reports the first
//! observation with zero rewards and both flags clear.

use std::sync::Arc;

use xface_protocol::picture::grid::Action;
use xface_protocol::seed;

use super::search::{EnvConfig, EnvError, SearchEnv};
use crate::truth::WorldFile;

/// `n_envs` missions of one scenario; mission `e` starts from seed `seed::derive(seed, e)`.
#[derive(Clone, Debug)]
pub struct VecEnv {
    envs: Vec<SearchEnv>,
    pending_reset: Vec<bool>,
    n_agents: usize,
    obs_len: usize,
}

/// The buffers a step fills, each `n_envs · n_agents` rows (row `e · n_agents + i`).
pub struct Buffers<'a> {
    pub observations: &'a mut [f32],
    pub action_masks: &'a mut [i8],
    pub rewards: &'a mut [f32],
    pub terminals: &'a mut [bool],
    pub truncations: &'a mut [bool],
}

impl VecEnv {
    pub fn new(
        file: Arc<WorldFile>,
        label: &str,
        config: EnvConfig,
        n_envs: usize,
        seed: u64,
    ) -> Result<Self, EnvError> {
        if n_envs == 0 {
            return Err(EnvError::Config("n_envs must be at least 1".into()));
        }
        let first = SearchEnv::new(file.clone(), label, config, seed::derive(seed, 0))?;
        let n_agents = first.n_agents();
        let obs_len = config.obs_len();
        let mut envs = Vec::with_capacity(n_envs);
        envs.push(first);
        for e in 1..n_envs {
            envs.push(SearchEnv::new(
                file.clone(),
                label,
                config,
                seed::derive(seed, e as u64),
            )?);
        }
        Ok(Self {
            pending_reset: vec![false; n_envs],
            envs,
            n_agents,
            obs_len,
        })
    }

    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn n_agents(&self) -> usize {
        self.n_agents
    }

    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    pub fn envs(&self) -> &[SearchEnv] {
        &self.envs
    }

    fn check(&self, b: &Buffers<'_>) -> Result<(), EnvError> {
        let rows = self.envs.len() * self.n_agents;
        let ok = b.observations.len() == rows * self.obs_len
            && b.action_masks.len() == rows * Action::COUNT
            && b.rewards.len() == rows
            && b.terminals.len() == rows
            && b.truncations.len() == rows;
        if ok {
            Ok(())
        } else {
            Err(EnvError::Config(format!(
                "buffers do not fit {} envs x {} agents",
                self.envs.len(),
                self.n_agents
            )))
        }
    }

    /// Resets every mission (mission `e` to `seed::derive(seed, e)`, or each to its next
    /// mission without a seed) and writes the first observations.
    pub fn reset(&mut self, seed: Option<u64>, b: Buffers<'_>) -> Result<(), EnvError> {
        self.check(&b)?;
        for (e, env) in self.envs.iter_mut().enumerate() {
            env.reset(seed.map(|s| seed::derive(s, e as u64)))?;
        }
        self.pending_reset.fill(false);
        b.rewards.fill(0.0);
        b.terminals.fill(false);
        b.truncations.fill(false);
        self.write(b.observations, b.action_masks);
        Ok(())
    }

    /// Steps every mission with `actions` (`n_envs · n_agents` indices into [`Action::ALL`]);
    /// nothing changes when an action is out of range.
    pub fn step(&mut self, actions: &[u8], b: Buffers<'_>) -> Result<(), EnvError> {
        self.check(&b)?;
        let n = self.n_agents;
        if actions.len() != self.envs.len() * n {
            return Err(EnvError::ActionCount {
                expected: self.envs.len() * n,
                got: actions.len(),
            });
        }
        if let Some(k) = actions
            .iter()
            .position(|&a| usize::from(a) >= Action::COUNT)
        {
            return Err(EnvError::Action {
                agent: k % n,
                value: i64::from(actions[k]),
            });
        }
        let per_env = n * self.obs_len;
        // Each mission is stepped and read out while its data is in cache.
        for (e, ((env, obs), masks)) in self
            .envs
            .iter_mut()
            .zip(b.observations.chunks_exact_mut(per_env))
            .zip(b.action_masks.chunks_exact_mut(n * Action::COUNT))
            .enumerate()
        {
            let rows = e * n..(e + 1) * n;
            if self.pending_reset[e] {
                env.reset(None)?;
                self.pending_reset[e] = false;
                b.rewards[rows.clone()].fill(0.0);
                b.terminals[rows.clone()].fill(false);
                b.truncations[rows].fill(false);
            } else {
                for (slot, &a) in env.actions.iter_mut().zip(&actions[rows.clone()]) {
                    *slot = Action::ALL[usize::from(a)];
                }
                let end = env.step_checked(&mut b.rewards[rows.clone()]);
                b.terminals[rows.clone()].fill(end.terminated);
                b.truncations[rows].fill(end.truncated);
                self.pending_reset[e] = end.done();
            }
            write_env(env, self.obs_len, obs, masks);
        }
        Ok(())
    }

    fn write(&self, observations: &mut [f32], masks: &mut [i8]) {
        let per_env = self.n_agents * self.obs_len;
        for ((env, obs), mask) in self
            .envs
            .iter()
            .zip(observations.chunks_exact_mut(per_env))
            .zip(masks.chunks_exact_mut(self.n_agents * Action::COUNT))
        {
            write_env(env, self.obs_len, obs, mask);
        }
    }
}

/// One mission's observations and masks into its rows.
fn write_env(env: &SearchEnv, obs_len: usize, obs: &mut [f32], masks: &mut [i8]) {
    for (i, (o, m)) in obs
        .chunks_exact_mut(obs_len)
        .zip(masks.chunks_exact_mut(Action::COUNT))
        .enumerate()
    {
        env.write_observation(i, o);
        env.write_mask(i, m);
    }
}

/// Buffers owned in Rust, for native runs of a [`VecEnv`] (benchmarks, the native side of
/// `python -m xface.bench`).
#[derive(Clone, Debug, Default)]
pub struct OwnedBuffers {
    pub observations: Vec<f32>,
    pub action_masks: Vec<i8>,
    pub rewards: Vec<f32>,
    pub terminals: Vec<bool>,
    pub truncations: Vec<bool>,
}

impl OwnedBuffers {
    pub fn for_env(v: &VecEnv) -> Self {
        let rows = v.n_envs() * v.n_agents();
        Self {
            observations: vec![0.0; rows * v.obs_len()],
            action_masks: vec![0; rows * Action::COUNT],
            rewards: vec![0.0; rows],
            terminals: vec![false; rows],
            truncations: vec![false; rows],
        }
    }

    pub fn view(&mut self) -> Buffers<'_> {
        Buffers {
            observations: &mut self.observations,
            action_masks: &mut self.action_masks,
            rewards: &mut self.rewards,
            terminals: &mut self.terminals,
            truncations: &mut self.truncations,
        }
    }
}
