//! `xface-train run` configuration (TOML), validated once at start-up.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use xface_agent::search::reward::RewardWeights;

/// How the team's learners share what they learn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// One learner per agent, merged every `sync_every` agent steps (the paper's protocol).
    Federated,
    /// One learner for the whole team (an upper bound that needs a perfect link).
    Centralised,
    /// One learner per agent, never merged.
    Isolated,
}

/// The aggregation rule of a federated round.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregation {
    /// Eq. 3 with reliability weights.
    Reliability,
    /// Equal weights.
    Fedavg,
}

/// The quantization of uploads, downloads and the written model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scheme {
    Aasq,
    Uniform8,
    F32,
}

/// Training configuration. Paths are relative to the configuration file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Training scenario files, cycled episode by episode.
    pub scenarios: Vec<PathBuf>,
    pub episodes: u32,
    #[serde(default = "d_seed")]
    pub seed: u64,
    /// Side of the egocentric observation window (odd).
    #[serde(default = "d_window")]
    pub window: u16,
    /// Hidden widths of the shared trunk.
    #[serde(default = "d_trunk")]
    pub trunk: Vec<u32>,
    #[serde(default = "d_mode")]
    pub mode: Mode,
    #[serde(default = "d_aggregation")]
    pub aggregation: Aggregation,
    #[serde(default = "d_scheme")]
    pub scheme: Scheme,
    /// Team agent steps between federated rounds (Table I: 1000).
    #[serde(default = "d_sync")]
    pub sync_every: u64,
    /// Probability that an upload or a download is lost.
    #[serde(default)]
    pub link_loss: f64,
    /// Decisions of an agent between two of its learner updates.
    #[serde(default = "d_train_every")]
    pub train_every: u32,
    /// Exploration: the share of decisions taken by the teacher ("walk to the assigned target
    /// and scan"), decaying linearly from `teacher_start` to `teacher_end` over
    /// `teacher_episodes` episodes.
    #[serde(default = "d_teacher_start")]
    pub teacher_start: f64,
    #[serde(default)]
    pub teacher_end: f64,
    #[serde(default = "d_teacher_episodes")]
    pub teacher_episodes: u32,
    /// Epsilon of random valid actions, decaying linearly over `epsilon_episodes` episodes.
    #[serde(default = "d_eps_start")]
    pub epsilon_start: f64,
    #[serde(default = "d_eps_end")]
    pub epsilon_end: f64,
    #[serde(default = "d_teacher_episodes")]
    pub epsilon_episodes: u32,
    /// Weight of the large-margin imitation term towards the teacher's action (DQfD), decaying
    /// linearly from `imitation_start` to `imitation_end` over `imitation_episodes`.
    #[serde(default = "d_imitation_start")]
    pub imitation_start: f32,
    #[serde(default)]
    pub imitation_end: f32,
    #[serde(default = "d_teacher_episodes")]
    pub imitation_episodes: u32,
    /// Margin of the imitation term.
    #[serde(default = "d_margin")]
    pub imitation_margin: f32,
    #[serde(default = "d_lr")]
    pub lr: f32,
    #[serde(default = "d_gamma")]
    pub gamma: f32,
    #[serde(default = "d_batch")]
    pub batch_size: usize,
    #[serde(default = "d_replay")]
    pub replay_capacity: usize,
    /// Hard target sync every this many updates.
    #[serde(default = "d_target")]
    pub target_every: u64,
    /// Most agents of any training scenario (one learner each).
    #[serde(default = "d_max_agents")]
    pub max_agents: usize,
    #[serde(default)]
    pub reward: RewardWeights,
    /// Survivor prior of the belief the learner reads: a prior model file (relative to the
    /// configuration), `none` (uniform), or absent for the shipped prior.
    #[serde(default)]
    pub prior: Option<String>,
}

fn d_seed() -> u64 {
    1
}
fn d_window() -> u16 {
    9
}
fn d_trunk() -> Vec<u32> {
    vec![128, 64]
}
fn d_mode() -> Mode {
    Mode::Federated
}
fn d_aggregation() -> Aggregation {
    Aggregation::Reliability
}
fn d_scheme() -> Scheme {
    Scheme::Aasq
}
fn d_sync() -> u64 {
    1000
}
fn d_train_every() -> u32 {
    4
}
fn d_teacher_start() -> f64 {
    0.9
}
fn d_teacher_episodes() -> u32 {
    50
}
fn d_eps_start() -> f64 {
    0.2
}
fn d_eps_end() -> f64 {
    0.02
}
fn d_imitation_start() -> f32 {
    1.0
}
fn d_margin() -> f32 {
    0.8
}
fn d_lr() -> f32 {
    5e-4
}
fn d_gamma() -> f32 {
    0.95
}
fn d_batch() -> usize {
    128
}
fn d_replay() -> usize {
    100_000
}
fn d_target() -> u64 {
    500
}
fn d_max_agents() -> usize {
    8
}

/// A bad configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{file}: cannot read")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {reason}")]
    Invalid { file: String, reason: String },
}

impl TrainConfig {
    /// Loads and validates a configuration; scenario paths become relative to its folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: file.clone(),
            source,
        })?;
        let invalid = |reason: String| ConfigError::Invalid {
            file: file.clone(),
            reason,
        };
        let mut cfg: TrainConfig = toml::from_str(&src).map_err(|e| {
            let line = e
                .span()
                .map(|s| src[..s.start.min(src.len())].matches('\n').count() + 1)
                .unwrap_or(1);
            invalid(format!("line {line}: {}", e.message().trim()))
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for s in &mut cfg.scenarios {
            if s.is_relative() {
                *s = base.join(&*s);
            }
        }
        if let Some(p) = &mut cfg.prior
            && p != "none"
            && Path::new(p.as_str()).is_relative()
        {
            *p = base.join(p.as_str()).display().to_string();
        }
        cfg.validate().map_err(invalid)?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.scenarios.is_empty() {
            return Err("`scenarios` must name at least one scenario file".into());
        }
        if self.episodes == 0 {
            return Err("`episodes` must be at least 1".into());
        }
        if self.window % 2 == 0 || !(3..=31).contains(&self.window) {
            return Err("`window` must be odd and in [3, 31]".into());
        }
        if self.trunk.is_empty() || self.trunk.iter().any(|&h| h == 0 || h > 4096) {
            return Err("`trunk` needs 1+ hidden widths in [1, 4096]".into());
        }
        for (name, v) in [
            ("link_loss", self.link_loss),
            ("teacher_start", self.teacher_start),
            ("teacher_end", self.teacher_end),
            ("epsilon_start", self.epsilon_start),
            ("epsilon_end", self.epsilon_end),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("`{name}` must be in [0, 1]"));
            }
        }
        if self.sync_every == 0 || self.train_every == 0 || self.target_every == 0 {
            return Err("`sync_every`, `train_every` and `target_every` must be at least 1".into());
        }
        if !(0.0..=100.0).contains(&self.imitation_start)
            || !(0.0..=100.0).contains(&self.imitation_end)
            || !(0.0..=100.0).contains(&self.imitation_margin)
        {
            return Err("`imitation_*` values must be in [0, 100]".into());
        }
        if self.max_agents == 0 || self.max_agents > 64 {
            return Err("`max_agents` must be in [1, 64]".into());
        }
        if self.batch_size == 0 || self.replay_capacity < self.batch_size {
            return Err("`replay_capacity` must hold at least one batch".into());
        }
        Ok(())
    }
}

/// Linear decay from `start` to `end` over `over` episodes.
pub fn linear(start: f64, end: f64, over: u32, episode: u32) -> f64 {
    if over == 0 {
        return end;
    }
    let t = (f64::from(episode) / f64::from(over)).min(1.0);
    start + (end - start) * t
}
