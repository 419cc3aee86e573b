//! Federation rounds: admitting uploads, closing rounds, serving the global model.
//!
//! # Rules
//!
//! - **Numbering.** The open round carries the number of the current global model version
//!   (0 without `--model`); closing it produces version `round + 1`, which opens round
//!   `round + 1`. An agent names the round it believes open and its base model version.
//! - **Idempotency.** Each `(agent, idempotency_key)` is accepted once, and an agent counts at
//!   most once per round: a second upload from the same agent in the same open round, or a
//!   retry of an already accepted key, is answered `200 {"duplicate": true}` and not applied.
//! - **Staleness.** With `s = version - base_model_version`: `s > max_staleness` (default 2)
//!   is refused (`409 stale`); otherwise the upload joins the *open* round whatever round it
//!   names (an agent cannot know a round closed while it was training), its Eq. 3 weight
//!   divided by `1 + s`. An upload naming a round, or a base version, above the open one is
//!   refused (`409 future_round`).
//! - **Closing.** A round closes at the first of: quorum (default: every active agent has
//!   uploaded; `--quorum N`: N uploads) or the deadline (`--round-deadline-s`, default 30 s,
//!   counted from the round's first upload). A lost agent drops out of "every active agent",
//!   so it never stalls a round; the deadline covers agents silent for less than the timeout.
//! - **Aggregation.** [`xface_protocol::model::aggregate::aggregate`] with the weighted mean (Eq. 3):
//!   architecture, finiteness and update-norm validation, then `sum(w theta) / sum(w)`. Weights
//!   come from [`xface_protocol::model::aggregate::reliability_weights`] over the envelope's battery and
//!   recent return, with the communication success rate *as the core measured it*, not as the
//!   agent claims. If nothing valid is left the previous model is kept, but the version is
//!   still bumped so the round is closed.
//! - **Retention.** The newest `keep_models` global models are kept (in memory, in the journal
//!   and in snapshots); `GET /v1/model` serves the newest.
//! - **Team and region models** (`--team`/`--nats`, [`crate::teams::region_models`]). A round that
//!   merged at least one upload makes the *team model* (its model, the number of uploads it
//!   merged and their mean Eq. 3 weight), which the teams task shares. A region merge of the
//!   teams' models is installed as the next global version ([`Federation::install_region`])
//!   without closing the open round: uploads already admitted stay in it. It never becomes
//!   the team model, so a team's agents are never counted twice in the region.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use xface_protocol::model::aggregate::{
    self, Outcome, ReliabilityConfig, ReliabilityInputs, Rule, Upload, ValidationConfig,
};
use xface_protocol::model::envelope::UploadEnvelope;
use xface_protocol::model::params::ParamSet;
use xface_protocol::model::{ModelMeta, QuantModel, decode_params};

/// Round tunables.
#[derive(Clone, Debug)]
pub struct FedConfig {
    /// `None`: every active agent; `Some(n)`: n uploads.
    pub quorum: Option<usize>,
    pub deadline_ms: u64,
    pub max_staleness: u64,
    pub keep_models: usize,
}

impl Default for FedConfig {
    fn default() -> Self {
        Self {
            quorum: None,
            deadline_ms: 30_000,
            max_staleness: 2,
            keep_models: 5,
        }
    }
}

/// A decoded upload, ready for admission.
#[derive(Clone, Debug)]
pub struct Decoded {
    pub envelope: UploadEnvelope,
    pub params: ParamSet,
}

/// Why an upload was refused; `label()` names the metrics reason.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum UploadError {
    #[error("malformed envelope: {0}")]
    Envelope(String),
    #[error("malformed model: {0}")]
    Model(String),
    #[error("envelope names agent {named}, the token belongs to agent {caller}")]
    WrongAgent { named: u32, caller: u32 },
    #[error("non-finite parameter in `{0}`")]
    NonFinite(String),
    #[error("base model version {base} is {staleness} versions behind {current} (max {max})")]
    Stale {
        base: u64,
        current: u64,
        staleness: u64,
        max: u64,
    },
    #[error("round {round} / base version {base} is ahead of the open round {open}")]
    FutureRound { round: u64, base: u64, open: u64 },
}

impl UploadError {
    pub fn label(&self) -> &'static str {
        match self {
            UploadError::Envelope(_) => "envelope",
            UploadError::Model(_) => "model",
            UploadError::WrongAgent { .. } => "wrong_agent",
            UploadError::NonFinite(_) => "non_finite",
            UploadError::Stale { .. } => "stale",
            UploadError::FutureRound { .. } => "future_round",
        }
    }
}

/// Decodes an upload body (envelope, then model); no state needed, so it runs outside locks.
pub fn decode(
    body: &[u8],
    expected: Option<&xface_protocol::model::params::Architecture>,
) -> Result<Decoded, UploadError> {
    let envelope =
        UploadEnvelope::from_bytes(body).map_err(|e| UploadError::Envelope(e.to_string()))?;
    let params =
        decode_params(&envelope.model, expected).map_err(|e| UploadError::Model(e.to_string()))?;
    for (spec, v) in params.arch.tensors.iter().zip(&params.values) {
        if v.iter().any(|x| !x.is_finite()) {
            return Err(UploadError::NonFinite(spec.name.clone()));
        }
    }
    Ok(Decoded { envelope, params })
}

/// One global model.
#[derive(Clone, Debug)]
pub struct GlobalModel {
    pub version: u64,
    /// The `.xfm` file served by `GET /v1/model`.
    pub bytes: Arc<Vec<u8>>,
    pub params: Arc<ParamSet>,
}

#[derive(Clone, Debug)]
struct Pending {
    agent: u32,
    staleness: u64,
    reliability: ReliabilityInputs,
    params: ParamSet,
    body: Vec<u8>,
    at_ms: u64,
}

/// What admission decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Admission {
    Accepted { round: u64 },
    Duplicate { round: u64 },
}

/// A round ready to be made durable and published.
#[derive(Debug)]
pub struct Closed {
    pub round: u64,
    pub model: GlobalModel,
    pub contributors: Vec<u32>,
    pub rejected: Vec<(u32, String)>,
    pub merged: bool,
    /// Mean Eq. 3 weight of the contributors (0 when none).
    pub reliability: f64,
}

/// The newest model a local round made from its agents' uploads: what the team shares.
#[derive(Clone, Debug, PartialEq)]
pub struct TeamModel {
    pub version: u64,
    /// Uploads merged into it.
    pub samples: u64,
    /// Their mean Eq. 3 weight.
    pub reliability: f64,
    /// The region merge installed when the round closed (the version it started from).
    pub region_base: Option<u64>,
    /// Its `.xfm` file (kept here: retention may drop it from the served models).
    pub bytes: Arc<Vec<u8>>,
}

/// [`TeamModel`] as a snapshot holds it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StoredTeamModel {
    pub version: u64,
    pub samples: u64,
    pub reliability: f64,
    pub region_base: Option<u64>,
    pub bytes: Vec<u8>,
}

/// One team's model as a region merge took it in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionInput {
    pub team: String,
    /// That team's own model version.
    pub version: u64,
    pub samples: u64,
    pub reliability: f64,
}

/// The last region merge installed (of the teams' models, or of their priors:
/// [`crate::operation::board::Mission::region_prior`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RegionMerge {
    /// The global version it was installed as (a region prior: its own count of installs).
    pub version: u64,
    /// The teams it merged, sorted by id.
    pub inputs: Vec<RegionInput>,
    /// Teams left out (different architecture, bad values), sorted by id.
    pub skipped: Vec<String>,
}

/// Whether `teams` (team, version) hold a team's model newer than the one merge `last` took
/// in (or a team it did not have): what makes a new region merge worth installing.
pub fn region_due(last: Option<&RegionMerge>, teams: &[(String, u64)]) -> bool {
    teams.iter().any(|(team, version)| {
        let merged = last
            .and_then(|r| r.inputs.iter().find(|i| &i.team == team))
            .map(|i| i.version);
        merged.is_none_or(|m| *version > m)
    })
}

/// The persisted part of the federation.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct FedSnapshot {
    pub round: u64,
    pub rounds_closed: u64,
    /// `(version, .xfm bytes)`, oldest first.
    pub models: Vec<(u64, Vec<u8>)>,
    /// Envelope bodies of the open round's uploads, with agent and time.
    pub uploads: Vec<(u32, u64, Vec<u8>)>,
    pub seen: BTreeSet<(u32, u64)>,
    pub team_model: Option<StoredTeamModel>,
    pub region: Option<RegionMerge>,
}

/// Federation state.
#[derive(Debug)]
pub struct Federation {
    pub config: FedConfig,
    models: Vec<GlobalModel>,
    round: u64,
    rounds_closed: u64,
    opened_at_ms: Option<u64>,
    pending: BTreeMap<u32, Pending>,
    seen: BTreeSet<(u32, u64)>,
    team_model: Option<TeamModel>,
    region: Option<RegionMerge>,
}

impl Federation {
    /// A fresh federation, optionally seeded with the `--model` file.
    pub fn new(config: FedConfig, initial: Option<Vec<u8>>) -> Result<Self, UploadError> {
        let mut f = Self {
            config,
            models: Vec::new(),
            round: 0,
            rounds_closed: 0,
            opened_at_ms: None,
            pending: BTreeMap::new(),
            seen: BTreeSet::new(),
            team_model: None,
            region: None,
        };
        if let Some(bytes) = initial {
            let model = QuantModel::from_bytes(&bytes, None)
                .map_err(|e| UploadError::Model(e.to_string()))?;
            let version = model.meta.model_version;
            let params = model
                .dequantize()
                .map_err(|e| UploadError::Model(e.to_string()))?;
            f.round = version;
            f.models.push(GlobalModel {
                version,
                bytes: Arc::new(bytes),
                params: Arc::new(params),
            });
        }
        Ok(f)
    }

    pub fn latest(&self) -> Option<&GlobalModel> {
        self.models.last()
    }

    pub fn version(&self) -> Option<u64> {
        self.latest().map(|m| m.version)
    }

    pub fn round(&self) -> u64 {
        self.round
    }

    pub fn rounds_closed(&self) -> u64 {
        self.rounds_closed
    }

    /// The newest model made by a local round, and its bytes (kept even when retention
    /// dropped it from the served models).
    pub fn team_model(&self) -> Option<&TeamModel> {
        self.team_model.as_ref()
    }

    /// The last region merge installed.
    pub fn region(&self) -> Option<&RegionMerge> {
        self.region.as_ref()
    }

    /// Whether `others` (team, version) hold a model of another team newer than the one the
    /// last region merge took in (or a team it did not have).
    pub fn region_due(&self, others: &[(String, u64)]) -> bool {
        region_due(self.region.as_ref(), others)
    }

    /// The version a new global model gets.
    pub fn next_version(&self) -> u64 {
        self.version().map_or(self.round + 1, |v| v + 1)
    }

    pub fn pending_agents(&self) -> Vec<u32> {
        self.pending.keys().copied().collect()
    }

    /// The architecture uploads must have, once a global model exists.
    pub fn architecture(&self) -> Option<xface_protocol::model::params::Architecture> {
        self.latest().map(|m| m.params.arch.clone())
    }

    /// Decides on an upload from `caller`; on acceptance the upload joins the open round.
    pub fn admit(
        &mut self,
        caller: u32,
        up: Decoded,
        body: Vec<u8>,
        comm_rate: f64,
        at_ms: u64,
    ) -> Result<Admission, UploadError> {
        let env = &up.envelope;
        if env.agent_id != caller {
            return Err(UploadError::WrongAgent {
                named: env.agent_id,
                caller,
            });
        }
        if self.seen.contains(&(caller, env.idempotency_key)) || self.pending.contains_key(&caller)
        {
            return Ok(Admission::Duplicate { round: self.round });
        }
        let current = self.version().unwrap_or(0);
        if env.round > self.round || env.base_model_version > current {
            return Err(UploadError::FutureRound {
                round: env.round,
                base: env.base_model_version,
                open: self.round,
            });
        }
        let staleness = current - env.base_model_version;
        if staleness > self.config.max_staleness {
            return Err(UploadError::Stale {
                base: env.base_model_version,
                current,
                staleness,
                max: self.config.max_staleness,
            });
        }
        if let Some(arch) = self.architecture() {
            xface_protocol::model::check_arch(&arch, &up.params.arch)
                .map_err(|e| UploadError::Model(e.to_string()))?;
        } else if let Some(first) = self.pending.values().next() {
            xface_protocol::model::check_arch(&first.params.arch, &up.params.arch)
                .map_err(|e| UploadError::Model(e.to_string()))?;
        }
        let mut reliability = env.reliability;
        reliability.comm_success_rate = comm_rate as f32;
        self.seen.insert((caller, env.idempotency_key));
        self.opened_at_ms.get_or_insert(at_ms);
        self.pending.insert(
            caller,
            Pending {
                agent: caller,
                staleness,
                reliability,
                params: up.params,
                body,
                at_ms,
            },
        );
        Ok(Admission::Accepted { round: self.round })
    }

    /// Whether the open round should close now, given the active agents.
    pub fn due(&self, active: &[u32], now_ms: u64) -> bool {
        let Some(opened) = self.opened_at_ms else {
            return false;
        };
        if self.pending.is_empty() {
            return false;
        }
        let quorum = match self.config.quorum {
            Some(n) => self.pending.len() >= n.max(1),
            None => active.iter().all(|a| self.pending.contains_key(a)),
        };
        quorum || now_ms.saturating_sub(opened) >= self.config.deadline_ms
    }

    /// Aggregates the open round into the next global model (state unchanged until
    /// [`Self::commit`]).
    pub fn prepare_close(&self) -> Result<Closed, UploadError> {
        let inputs: Vec<ReliabilityInputs> = self.pending.values().map(|p| p.reliability).collect();
        let weights = aggregate::reliability_weights(&inputs, &ReliabilityConfig::default());
        let zeros;
        let global: &ParamSet = match (self.latest(), self.pending.values().next()) {
            (Some(m), _) => &m.params,
            (None, Some(first)) => {
                zeros = ParamSet::zeros(first.params.arch.clone());
                &zeros
            }
            (None, None) => return Err(UploadError::Model("empty round".into())),
        };
        let uploads: Vec<Upload<'_>> = self
            .pending
            .values()
            .zip(&weights)
            .map(|(p, &w)| Upload {
                agent_id: p.agent,
                params: &p.params,
                weight: w / (1.0 + p.staleness as f64),
            })
            .collect();
        let agg = aggregate::aggregate(
            global,
            &uploads,
            Rule::WeightedMean,
            &ValidationConfig::default(),
        );
        let version = self.next_version();
        let raw: BTreeMap<u32, f64> = uploads.iter().map(|u| (u.agent_id, u.weight)).collect();
        let reliability = if agg.accepted.is_empty() {
            0.0
        } else {
            agg.accepted
                .iter()
                .map(|(id, _)| raw.get(id).copied().unwrap_or(0.0))
                .sum::<f64>()
                / agg.accepted.len() as f64
        };
        let meta = ModelMeta {
            model_version: version,
            scheme: "f32".into(),
            created_by: "xface-core".into(),
            layer_sigmas: Vec::new(),
        };
        let bytes = QuantModel::f32(&agg.params, meta)
            .map_err(|e| UploadError::Model(e.to_string()))?
            .to_bytes()
            .map_err(|e| UploadError::Model(e.to_string()))?;
        Ok(Closed {
            round: self.round,
            contributors: agg.accepted.iter().map(|&(id, _)| id).collect(),
            rejected: agg
                .rejected
                .iter()
                .map(|r| (r.agent_id, r.reason.to_string()))
                .collect(),
            merged: agg.outcome == Outcome::Merged,
            reliability,
            model: GlobalModel {
                version,
                bytes: Arc::new(bytes),
                params: Arc::new(agg.params),
            },
        })
    }

    /// Publishes a closed round's model and opens the next round. A round that merged
    /// `samples > 0` uploads made the team model.
    pub fn commit(&mut self, model: GlobalModel, samples: u64, reliability: f64) {
        if samples > 0 {
            self.team_model = Some(TeamModel {
                version: model.version,
                samples,
                reliability,
                region_base: self.region.as_ref().map(|r| r.version),
                bytes: Arc::clone(&model.bytes),
            });
        }
        self.push_model(model);
        self.rounds_closed += 1;
        self.pending.clear();
        self.opened_at_ms = None;
    }

    fn push_model(&mut self, model: GlobalModel) {
        self.round = model.version;
        self.models.push(model);
        let excess = self
            .models
            .len()
            .saturating_sub(self.config.keep_models.max(1));
        self.models.drain(..excess);
    }

    /// Installs a region merge as the next global version. The open round stays open with
    /// its uploads (now numbered by the new version; their staleness was fixed at admission).
    pub fn install_region(
        &mut self,
        model: GlobalModel,
        inputs: Vec<RegionInput>,
        skipped: Vec<String>,
    ) {
        self.region = Some(RegionMerge {
            version: model.version,
            inputs,
            skipped,
        });
        self.push_model(model);
    }

    /// Replays a closed round from its journal record.
    pub fn replay_close(
        &mut self,
        version: u64,
        bytes: Vec<u8>,
        samples: u64,
        reliability: f64,
    ) -> Result<(), UploadError> {
        let model = Self::decoded(version, bytes)?;
        self.commit(model, samples, reliability);
        Ok(())
    }

    /// Replays a region merge from its journal record.
    pub fn replay_region(
        &mut self,
        version: u64,
        bytes: Vec<u8>,
        inputs: Vec<RegionInput>,
        skipped: Vec<String>,
    ) -> Result<(), UploadError> {
        let model = Self::decoded(version, bytes)?;
        self.install_region(model, inputs, skipped);
        Ok(())
    }

    fn decoded(version: u64, bytes: Vec<u8>) -> Result<GlobalModel, UploadError> {
        let params = decode_params(&bytes, None).map_err(|e| UploadError::Model(e.to_string()))?;
        Ok(GlobalModel {
            version,
            bytes: Arc::new(bytes),
            params: Arc::new(params),
        })
    }

    pub fn snapshot(&self) -> FedSnapshot {
        FedSnapshot {
            round: self.round,
            rounds_closed: self.rounds_closed,
            models: self
                .models
                .iter()
                .map(|m| (m.version, m.bytes.to_vec()))
                .collect(),
            uploads: self
                .pending
                .values()
                .map(|p| (p.agent, p.at_ms, p.body.clone()))
                .collect(),
            seen: self.seen.clone(),
            team_model: self.team_model.as_ref().map(|t| StoredTeamModel {
                version: t.version,
                samples: t.samples,
                reliability: t.reliability,
                region_base: t.region_base,
                bytes: t.bytes.to_vec(),
            }),
            region: self.region.clone(),
        }
    }

    /// Rebuilds the state from a snapshot; uploads are decoded and admitted again.
    pub fn restore(
        &mut self,
        snap: FedSnapshot,
        comm_rate: impl Fn(u32) -> f64,
    ) -> Result<(), UploadError> {
        self.models.clear();
        for (version, bytes) in snap.models {
            let params =
                decode_params(&bytes, None).map_err(|e| UploadError::Model(e.to_string()))?;
            self.models.push(GlobalModel {
                version,
                bytes: Arc::new(bytes),
                params: Arc::new(params),
            });
        }
        self.round = snap.round;
        self.rounds_closed = snap.rounds_closed;
        self.team_model = snap.team_model.map(|t| TeamModel {
            version: t.version,
            samples: t.samples,
            reliability: t.reliability,
            region_base: t.region_base,
            bytes: Arc::new(t.bytes),
        });
        self.region = snap.region;
        self.pending.clear();
        self.opened_at_ms = None;
        self.seen = BTreeSet::new();
        for (agent, at_ms, body) in snap.uploads {
            let arch = self.architecture();
            if let Ok(up) = decode(&body, arch.as_ref()) {
                let _ = self.admit(agent, up, body, comm_rate(agent), at_ms);
            }
        }
        self.seen = snap.seen;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::model::envelope::idempotency_key;
    use xface_protocol::model::params::{Architecture, TensorSpec};

    fn params(v: f32) -> ParamSet {
        let arch = Architecture {
            tensors: vec![TensorSpec::new("w", &[1, 3])],
        };
        ParamSet::new(arch, vec![vec![v; 3]]).unwrap()
    }

    fn bytes(p: &ParamSet, version: u64) -> Vec<u8> {
        let meta = ModelMeta {
            model_version: version,
            ..ModelMeta::default()
        };
        QuantModel::f32(p, meta).unwrap().to_bytes().unwrap()
    }

    fn upload(agent: u32, version: u64, v: f32) -> (Decoded, Vec<u8>) {
        let body = UploadEnvelope {
            agent_id: agent,
            round: version,
            base_model_version: version,
            steps_since_sync: 10,
            reliability: ReliabilityInputs {
                comm_success_rate: 1.0,
                battery: 1.0,
                recent_return: 1.0,
            },
            idempotency_key: idempotency_key(agent, version, version),
            model: bytes(&params(v), version),
        }
        .to_bytes()
        .unwrap();
        (decode(&body, None).unwrap(), body)
    }

    #[test]
    fn a_region_merge_is_a_new_version_that_keeps_the_open_round_and_is_never_the_team_model() {
        let config = FedConfig {
            quorum: Some(2),
            ..FedConfig::default()
        };
        let mut f = Federation::new(config, Some(bytes(&params(0.0), 5))).unwrap();
        let (d, b) = upload(1, 5, 1.0);
        f.admit(1, d, b, 1.0, 10).unwrap();
        assert!(f.region_due(&[("t2".into(), 1)]));
        let region = GlobalModel {
            version: f.next_version(),
            bytes: Arc::new(bytes(&params(2.0), 6)),
            params: Arc::new(params(2.0)),
        };
        let input = RegionInput {
            team: "t2".into(),
            version: 1,
            samples: 1,
            reliability: 1.0,
        };
        f.install_region(region, vec![input], Vec::new());
        assert_eq!(f.version(), Some(6));
        assert_eq!(f.pending_agents(), [1], "the open round keeps its uploads");
        assert!(
            f.team_model().is_none(),
            "a region merge is not a team model"
        );
        assert!(!f.region_due(&[("t2".into(), 1)]));
        assert!(f.region_due(&[("t2".into(), 2)]));
        assert!(f.region_due(&[("t3".into(), 1)]));
        // An upload based on the region merge completes the round: the team model.
        let (d, b) = upload(2, 6, 3.0);
        f.admit(2, d, b, 1.0, 20).unwrap();
        assert!(f.due(&[1, 2], 20));
        let closed = f.prepare_close().unwrap();
        assert_eq!(closed.contributors, [1, 2]);
        assert!(
            (closed.reliability - 1.0).abs() < 1e-12,
            "{}",
            closed.reliability
        );
        assert!(closed.model.params.flat().all(|v| (v - 2.0).abs() < 1e-6));
        f.commit(closed.model, 2, closed.reliability);
        let t = f.team_model().unwrap();
        assert_eq!((t.version, t.samples, t.region_base), (7, 2, Some(6)));
        // A snapshot keeps both.
        let mut g = Federation::new(FedConfig::default(), None).unwrap();
        g.restore(f.snapshot(), |_| 1.0).unwrap();
        assert_eq!(g.team_model(), f.team_model());
        assert_eq!(g.region(), f.region());
    }
}
