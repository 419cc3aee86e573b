//! The region merge of the teams' models or priors: the kinds of team object, their metadata
//! and decoding, and Eq. 3 over the teams' newest objects. Pure, no IO: the teams task
//! computes a [`Merged`] and the writer installs it when it is still due.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use prometheus_client::metrics::counter::Counter;
use xface_protocol::model::aggregate::{self, Outcome, Rule, Upload, ValidationConfig};
use xface_protocol::model::params::{Architecture, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel, decode_params};
use xface_protocol::picture::belief::PriorModel;

use crate::metrics::Metrics;
use crate::operation::federation::{GlobalModel, RegionInput, TeamModel};
use crate::operation::state::Core;

/// The object holding a team's model in its bucket.
pub const OBJECT: &str = "team-model";
/// The object holding a team's adapted prior, in the same bucket.
pub const PRIOR_OBJECT: &str = "team-prior";
/// Eq. 3 reliability of every team prior. A team's prior is a fit to its own labels, whose
/// quality (the sensor's) is already inside their posteriors, and there is no held-out truth
/// on a live mission to score a prior against; so teams weigh by evidence alone (`samples`).
pub const PRIOR_RELIABILITY: f64 = 1.0;

/// The kinds of team object, each merged over the teams on its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// The policy: a merge is installed as the next global model version.
    Model,
    /// The survivor prior: a merge is installed as the belief's anchor.
    Prior,
}

impl Kind {
    pub const ALL: [Kind; 2] = [Kind::Model, Kind::Prior];

    /// The object's name in a team's bucket.
    pub fn object(self) -> &'static str {
        match self {
            Kind::Model => OBJECT,
            Kind::Prior => PRIOR_OBJECT,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Kind::Model => "team model",
            Kind::Prior => "team prior",
        }
    }

    /// Whether `merged` is worth installing over the last install of this kind. A model
    /// merge is, when another team's model is newer than the last one took in (the own
    /// round's model is already served, and each install is a version agents fetch). A prior
    /// merge is, when any team's prior is (own included): so every core, once no team
    /// refits, holds the merge of every team's newest prior, the same bits everywhere; an
    /// install costs one pass over the cells and is no refit, so it publishes nothing.
    pub fn due(self, core: &Core, merged: &Merged) -> bool {
        match self {
            Kind::Model => core.fed.region_due(&merged.others),
            Kind::Prior => {
                let all: Vec<(String, u64)> = merged
                    .inputs
                    .iter()
                    .map(|i| (i.team.clone(), i.version))
                    .collect();
                crate::operation::federation::region_due(core.mission.region_prior(), &all)
            }
        }
    }

    /// The version the next install of this kind gets: the next global model version, or
    /// the next region prior (counted from 1).
    pub fn next_version(self, core: &Core) -> u64 {
        match self {
            Kind::Model => core.fed.next_version(),
            Kind::Prior => core.mission.region_prior().map_or(1, |r| r.version + 1),
        }
    }

    pub(super) fn published(self, m: &Metrics) -> &Counter {
        match self {
            Kind::Model => &m.team_models_published,
            Kind::Prior => &m.team_priors_published,
        }
    }

    pub(super) fn rejected(self, m: &Metrics) -> &Counter {
        match self {
            Kind::Model => &m.team_models_rejected,
            Kind::Prior => &m.team_priors_rejected,
        }
    }
}

/// Largest model object read (the default model: 37 KB as shipped, AASQ; 217 KB as f32,
/// RESULTS.md).
pub const MAX_MODEL_BYTES: usize = 16 << 20;
/// Bound of every bucket and copy: room for a few models; copies do not see the origin's
/// purges, so they drop their oldest messages instead.
pub const BUCKET_BYTES: i64 = 64 << 20;
/// Most teams merged (as many as the map fold takes).
pub const MAX_TEAMS: usize = super::fold::MAX_TEAMS;
/// How long one object read may take.
pub const READ_TIMEOUT: Duration = Duration::from_secs(10);

/// The bucket of `team`.
pub fn bucket(team: &str) -> String {
    format!("models_{team}")
}

/// The stream behind the bucket of `team`.
pub fn bucket_stream(team: &str) -> String {
    format!("OBJ_models_{team}")
}

/// The team a bucket stream belongs to, if `name` is one.
pub fn team_of_stream(name: &str) -> Option<&str> {
    name.strip_prefix("OBJ_models_")
        .filter(|t| super::messages::valid_team(t))
}

/// Why a team model could not be used, or a merge not made.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("metadata `{0}` is missing or malformed")]
    Metadata(&'static str),
    #[error("object of {0} bytes is larger than {MAX_MODEL_BYTES}")]
    TooLarge(usize),
    #[error("model: {0}")]
    Decode(#[from] xface_protocol::codec::DecodeError),
    #[error("reading the object: {0}")]
    Read(String),
    #[error("no team model is usable ({0} skipped)")]
    Nothing(usize),
    #[error("encoding the merge: {0}")]
    Encode(String),
}

/// One team's newest model, decoded.
#[derive(Clone, Debug)]
pub struct TeamEntry {
    pub team: String,
    pub version: u64,
    pub samples: u64,
    pub reliability: f64,
    pub params: Arc<ParamSet>,
}

impl TeamEntry {
    /// Eq. 3's weight of a team: its uploads times their mean reliability.
    pub fn weight(&self) -> f64 {
        self.samples as f64 * self.reliability
    }
}

/// A region merge, ready for the writer.
#[derive(Debug)]
pub struct Merged {
    pub params: ParamSet,
    /// The teams merged, sorted by id.
    pub inputs: Vec<RegionInput>,
    /// Teams skipped (architecture, weight or values), sorted by id.
    pub skipped: Vec<String>,
    /// The merged teams other than this one, with their versions: what makes it worth
    /// installing ([`crate::operation::federation::Federation::region_due`]).
    pub others: Vec<(String, u64)>,
}

impl Merged {
    /// The merge as an f32 `.xfm` of `version`: a global model (like a round's), or a
    /// region prior.
    pub fn model(&self, version: u64) -> Result<GlobalModel, ModelError> {
        let meta = ModelMeta {
            model_version: version,
            scheme: "f32".into(),
            created_by: "xface-core region merge".into(),
            layer_sigmas: Vec::new(),
        };
        let bytes = QuantModel::f32(&self.params, meta)
            .map_err(|e| ModelError::Encode(e.to_string()))?
            .to_bytes()
            .map_err(|e| ModelError::Encode(e.to_string()))?;
        Ok(GlobalModel {
            version,
            bytes: Arc::new(bytes),
            params: Arc::new(self.params.clone()),
        })
    }
}

/// Eq. 3 over the teams' models, in team-id order (so every core gets the same bits from the
/// same inputs), against architecture `arch`; `own` is this core's team.
pub fn merge(own: &str, arch: &Architecture, entries: &[TeamEntry]) -> Result<Merged, ModelError> {
    let mut sorted: Vec<&TeamEntry> = entries.iter().collect();
    sorted.sort_by(|a, b| a.team.cmp(&b.team));
    sorted.dedup_by(|a, b| a.team == b.team);
    let uploads: Vec<Upload<'_>> = sorted
        .iter()
        .enumerate()
        .map(|(i, e)| Upload {
            agent_id: i as u32,
            params: &e.params,
            weight: e.weight(),
        })
        .collect();
    // Team models are rounds' results, already validated; there is no common reference for
    // a norm bound, so only architecture, weight and finiteness are checked.
    let cfg = ValidationConfig {
        max_update_ratio: f64::INFINITY,
        min_reference_norm: 0.0,
    };
    let agg = aggregate::aggregate(
        &ParamSet::zeros(arch.clone()),
        &uploads,
        Rule::WeightedMean,
        &cfg,
    );
    let mut skipped: Vec<String> = agg
        .rejected
        .iter()
        .map(|r| sorted[r.agent_id as usize].team.clone())
        .collect();
    skipped.sort();
    if agg.outcome != Outcome::Merged {
        return Err(ModelError::Nothing(skipped.len()));
    }
    let inputs: Vec<RegionInput> = agg
        .accepted
        .iter()
        .map(|&(i, _)| {
            let e = sorted[i as usize];
            RegionInput {
                team: e.team.clone(),
                version: e.version,
                samples: e.samples,
                reliability: e.reliability,
            }
        })
        .collect();
    let others = inputs
        .iter()
        .filter(|i| i.team != own)
        .map(|i| (i.team.clone(), i.version))
        .collect();
    Ok(Merged {
        params: agg.params,
        inputs,
        skipped,
        others,
    })
}

/// The object metadata of a team model or prior.
pub(super) fn metadata(t: &TeamModel) -> HashMap<String, String> {
    let mut m = HashMap::new();
    m.insert("version".into(), t.version.to_string());
    m.insert("samples".into(), t.samples.to_string());
    m.insert("reliability".into(), t.reliability.to_string());
    if let Some(b) = t.region_base {
        m.insert("region_base".into(), b.to_string());
    }
    m
}

/// Version, samples and reliability from an object's metadata.
pub fn parse_metadata(m: &HashMap<String, String>) -> Result<(u64, u64, f64), ModelError> {
    let version = m
        .get("version")
        .and_then(|v| v.parse().ok())
        .ok_or(ModelError::Metadata("version"))?;
    let samples = m
        .get("samples")
        .and_then(|v| v.parse().ok())
        .ok_or(ModelError::Metadata("samples"))?;
    let reliability = m
        .get("reliability")
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|r| r.is_finite() && *r >= 0.0)
        .ok_or(ModelError::Metadata("reliability"))?;
    Ok((version, samples, reliability))
}

/// Decodes a team object's bytes (any architecture: the merge checks it).
pub fn decode(team: &str, meta: (u64, u64, f64), bytes: &[u8]) -> Result<TeamEntry, ModelError> {
    let params = decode_params(bytes, None)?;
    Ok(TeamEntry {
        team: team.to_owned(),
        version: meta.0,
        samples: meta.1,
        reliability: meta.2,
        params: Arc::new(params),
    })
}

/// The team's own adapted prior `model` as it is shared, version `refits` (`None` before the
/// first refit), behind `labelled` own cells, adapted under region prior `region_base`.
pub fn team_prior(
    refits: u64,
    labelled: u64,
    region_base: Option<u64>,
    model: &PriorModel,
) -> Result<Option<TeamModel>, ModelError> {
    if refits == 0 {
        return Ok(None);
    }
    let meta = ModelMeta {
        model_version: refits,
        scheme: "f32".into(),
        created_by: "xface-core team prior".into(),
        layer_sigmas: Vec::new(),
    };
    let bytes = QuantModel::f32(&model.to_params(), meta)
        .map_err(|e| ModelError::Encode(e.to_string()))?
        .to_bytes()
        .map_err(|e| ModelError::Encode(e.to_string()))?;
    Ok(Some(TeamModel {
        version: refits,
        samples: labelled,
        reliability: PRIOR_RELIABILITY,
        region_base,
        bytes: Arc::new(bytes),
    }))
}
