//! Hierarchical federation: team models through the object store, one region merge per core.
//!
//! - **Team model.** A local round that merged at least one upload makes the team's model
//!   ([`crate::federation::TeamModel`]: the round's `.xfm`, the uploads merged, their mean
//!   Eq. 3 weight, the region merge it started from). The task puts it into the object
//!   store bucket `models_<team>` (stream `OBJ_models_<team>`) on the team's own leaf, as
//!   the object [`OBJECT`] with metadata `version`, `samples`, `reliability` and
//!   `region_base`; a new put of the same name purges the old chunks, so the bucket holds
//!   the newest only. Only models of local rounds are published, never a region merge: a
//!   team's agents count once in the region.
//! - **Hub copy.** Each core creates on the hub a copy `OBJ_models_<team>` of its own
//!   bucket (a stream with the bucket as its one source), so a team cut off or killed stays
//!   readable (sources resume by sequence when a link returns).
//! - **Local copies.** Each core lists the hub's `OBJ_models_*` while the hub answers and
//!   creates on its own leaf a copy of each other team's hub copy. It reads the other
//!   teams' models from those, locally: a cut team keeps the newest it had, and a restarted
//!   core re-reads them (the copies are on the leaf's disk). Copies are sourced streams, not
//!   mirrors, so that when the hub comes back the core can restart their sources at once
//!   (`Watchdog::restart_sources`) instead of waiting out the server's retry back-off.
//! - **Region merge.** [`merge`]: Eq. 3 ([`xface_protocol::aggregate::aggregate`], weighted
//!   mean) over the teams' newest models (own included), in team-id order, weights
//!   `samples x reliability`; architecture and finiteness checked (no update-norm bound:
//!   there is no common reference), a team that fails is skipped and named. Every core
//!   computes it from the same inputs, so all hold the same parameters without a hub
//!   process. When it takes in another team's model newer than the last merge did, the
//!   writer journals it (`Record::RegionMerged`) and installs it as the next global version
//!   (`GET /v1/model`, the agents' usual path); replay gives the same model.
//! - **Cut off.** Nothing here is needed for local rounds: a cut team keeps closing its own,
//!   and when the link returns the copies catch up and the next tick merges again.
//!
//! A malformed object (metadata, size, model) is counted
//! (`xface_team_models_rejected_total`) and skipped until that team puts another.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::Duration;

use async_nats::jetstream::{self, object_store, stream};
use tokio::io::AsyncReadExt;
use tokio::sync::{mpsc, oneshot};
use tokio_stream::StreamExt;
use xface_protocol::aggregate::{self, Outcome, Rule, Upload, ValidationConfig};
use xface_protocol::model::{ModelMeta, QuantModel, decode_params};
use xface_protocol::params::{Architecture, ParamSet};

use crate::federation::{GlobalModel, RegionInput, TeamModel};
use crate::state::Shared;
use crate::writer::Command;

/// The object holding a team's model in its bucket.
pub const OBJECT: &str = "team-model";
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
        .filter(|t| super::wire::valid_team(t))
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
    /// installing ([`crate::federation::Federation::region_due`]).
    pub others: Vec<(String, u64)>,
}

impl Merged {
    /// The merge as global model `version` (f32, like a round's model).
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

/// The object metadata of a team model.
fn metadata(t: &TeamModel) -> HashMap<String, String> {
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

/// Decodes a team model's bytes (any architecture: the merge checks it).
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

/// A copy of stream `name` in domain `domain`: a stream with that one source, bounded. Not a
/// mirror: a mirror's source cannot be restarted, and after a hub restart its retry back-off
/// (tens of seconds) holds the models back; a source can be removed and added back
/// ([`super::restart_source`]), and then resumes after the last message it copied.
fn copy_of(name: &str, domain: &str) -> stream::Config {
    stream::Config {
        name: name.to_owned(),
        sources: Some(vec![super::source_in(name, domain)]),
        max_bytes: BUCKET_BYTES,
        discard: stream::DiscardPolicy::Old,
        storage: stream::StorageType::File,
        ..Default::default()
    }
}

/// The other teams (at most [`MAX_TEAMS`]) whose model bucket streams `ctx` holds.
pub(super) async fn other_teams(ctx: &jetstream::Context, team: &str) -> Vec<String> {
    let mut names = ctx.stream_names();
    let mut teams = Vec::new();
    while let Some(Ok(name)) = names.next().await {
        if let Some(t) = team_of_stream(&name) {
            if t != team && teams.len() < MAX_TEAMS {
                teams.push(t.to_owned());
            }
        }
    }
    teams
}

/// What one other team's bucket last held.
#[derive(Debug)]
struct Seen {
    /// The object last looked at (read or refused).
    nuid: String,
    /// The team's last good model.
    entry: Option<TeamEntry>,
}

/// The teams task's model state; kept across NATS sessions.
#[derive(Default)]
pub struct Models {
    /// Own team model version last put (or found in the bucket).
    published: Option<u64>,
    /// The own team model, decoded once per version.
    own: Option<TeamEntry>,
    others: BTreeMap<String, Seen>,
    /// The inputs changed since the last merge attempt.
    dirty: bool,
    /// Bucket handles of this session.
    buckets: HashMap<String, object_store::ObjectStore>,
}

impl Models {
    /// At the start of a session: creates the team's bucket if missing and learns what it
    /// already holds.
    pub async fn start(&mut self, js: &jetstream::Context, team: &str) -> Result<(), String> {
        self.buckets.clear();
        // Merge again after a reconnect: a restart may have happened in between.
        self.dirty = true;
        let own = match js.get_object_store(bucket(team)).await {
            Ok(b) => b,
            Err(_) => js
                .create_object_store(object_store::Config {
                    bucket: bucket(team),
                    description: Some(format!("team {team}'s newest model")),
                    max_bytes: BUCKET_BYTES,
                    storage: stream::StorageType::File,
                    ..Default::default()
                })
                .await
                .map_err(|e| e.to_string())?,
        };
        if let Ok(info) = own.info(OBJECT).await {
            self.published = parse_metadata(&info.metadata).ok().map(|m| m.0);
        }
        self.buckets.insert(team.to_owned(), own);
        Ok(())
    }

    /// While the hub answers: its copy of our bucket, and our copies of the others'.
    pub async fn discover(
        &mut self,
        hub: &jetstream::Context,
        js: &jetstream::Context,
        team: &str,
        hub_domain: &str,
    ) {
        let ours = bucket_stream(team);
        if hub.get_stream(&ours).await.is_err() {
            if let Err(e) = hub.create_stream(copy_of(&ours, team)).await {
                tracing::debug!(error = %e, "cannot create the hub's copy of our models yet");
            }
        }
        for t in other_teams(hub, team).await {
            let name = bucket_stream(&t);
            if js.get_stream(&name).await.is_err() {
                match js.create_stream(copy_of(&name, hub_domain)).await {
                    Ok(_) => tracing::info!(team = %t, "copying the team's models"),
                    Err(e) => tracing::debug!(error = %e, team = %t, "cannot copy models yet"),
                }
            }
        }
    }

    /// Puts a new own team model, reads the others' new ones from the leaf's copies, and
    /// hands a region merge to the writer when it brings another team's newer model.
    pub async fn tick(
        &mut self,
        js: &jetstream::Context,
        shared: &Shared,
        team: &str,
        writer: &mpsc::Sender<Command>,
    ) {
        // Copies under the lock; everything else outside it.
        let (own, arch) = {
            let core = shared.lock();
            (core.fed.team_model().cloned(), core.fed.architecture())
        };
        if let Some(own) = own {
            self.publish(team, &own, shared).await;
            if self.own.as_ref().is_none_or(|e| e.version != own.version) {
                let meta = (own.version, own.samples, own.reliability);
                match decode(team, meta, &own.bytes) {
                    Ok(e) => self.own = Some(e),
                    Err(e) => tracing::error!(error = %e, "own team model does not decode"),
                }
                self.dirty = true;
            }
        }
        self.refresh(js, team, shared).await;
        if !self.dirty {
            return;
        }
        let entries: Vec<TeamEntry> = self
            .own
            .iter()
            .cloned()
            .chain(self.others.values().filter_map(|s| s.entry.clone()))
            .collect();
        if !entries.iter().any(|e| e.team != team) {
            self.dirty = false;
            return;
        }
        let Some(arch) = arch.or_else(|| entries.first().map(|e| e.params.arch.clone())) else {
            return;
        };
        let merged = match tokio::task::spawn_blocking({
            let team = team.to_owned();
            move || merge(&team, &arch, &entries)
        })
        .await
        {
            Ok(Ok(m)) => m,
            Ok(Err(e)) => {
                tracing::warn!(error = %e, "no region merge");
                self.dirty = false;
                return;
            }
            Err(e) => {
                tracing::error!(error = %e, "region merge task failed");
                return;
            }
        };
        if !shared.lock().fed.region_due(&merged.others) {
            self.dirty = false;
            return;
        }
        let (tx, rx) = oneshot::channel();
        let cmd = Command::RegionMerge {
            merge: Box::new(merged),
            reply: tx,
        };
        if writer.send(cmd).await.is_err() {
            return;
        }
        // `None`: not durable (a failing disk) or overtaken; the next tick tries again while
        // it is still due.
        if let Ok(Some(_)) = rx.await {
            self.dirty = false;
        }
    }

    async fn publish(&mut self, team: &str, own: &TeamModel, shared: &Shared) {
        if self.published.is_some_and(|p| p >= own.version) {
            return;
        }
        let Some(b) = self.buckets.get(team) else {
            return;
        };
        let meta = object_store::ObjectMetadata {
            name: OBJECT.into(),
            description: Some(format!("team {team}, round result {}", own.version)),
            metadata: metadata(own),
            ..Default::default()
        };
        let mut data: &[u8] = &own.bytes;
        match tokio::time::timeout(READ_TIMEOUT, b.put(meta, &mut data)).await {
            Ok(Ok(_)) => {
                tracing::info!(
                    version = own.version,
                    samples = own.samples,
                    "team model published"
                );
                self.published = Some(own.version);
                shared.metrics.team_models_published.inc();
            }
            Ok(Err(e)) => tracing::warn!(error = %e, "team model not published yet"),
            Err(_) => tracing::warn!("team model put timed out"),
        }
    }

    /// Reads the other teams' newest models from this leaf's copies.
    async fn refresh(&mut self, js: &jetstream::Context, team: &str, shared: &Shared) {
        for t in other_teams(js, team).await {
            if !self.buckets.contains_key(&t) {
                match js.get_object_store(bucket(&t)).await {
                    Ok(b) => {
                        self.buckets.insert(t.clone(), b);
                    }
                    Err(_) => continue,
                }
            }
            let Some(b) = self.buckets.get(&t) else {
                continue;
            };
            // Nothing put yet (or not copied yet): look again next tick.
            let Ok(info) = b.info(OBJECT).await else {
                continue;
            };
            if self.others.get(&t).is_some_and(|s| s.nuid == info.nuid) {
                continue;
            }
            // A refused object leaves the team's last good model in the merge.
            let last_good = self.others.get(&t).and_then(|s| s.entry.clone());
            let entry = match read(b, &t, &info).await {
                Ok(e) => Some(e),
                Err(ModelError::Read(e)) => {
                    // Perhaps not all chunks are copied yet: try again next tick.
                    tracing::debug!(team = %t, error = %e, "team model not readable yet");
                    continue;
                }
                Err(e) => {
                    tracing::warn!(team = %t, error = %e, "team model refused");
                    shared.metrics.team_models_rejected.inc();
                    None
                }
            };
            if let Some(e) = &entry {
                tracing::info!(team = %t, version = e.version, "team model received");
                self.dirty = true;
            }
            let entry = entry.or(last_good);
            self.others.insert(
                t,
                Seen {
                    nuid: info.nuid,
                    entry,
                },
            );
        }
    }
}

async fn read(
    b: &object_store::ObjectStore,
    team: &str,
    info: &object_store::ObjectInfo,
) -> Result<TeamEntry, ModelError> {
    let meta = parse_metadata(&info.metadata)?;
    if info.size > MAX_MODEL_BYTES {
        return Err(ModelError::TooLarge(info.size));
    }
    let mut object = b
        .get(OBJECT)
        .await
        .map_err(|e| ModelError::Read(e.to_string()))?;
    let mut bytes = Vec::with_capacity(info.size);
    match tokio::time::timeout(READ_TIMEOUT, object.read_to_end(&mut bytes)).await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => return Err(ModelError::Read(e.to_string())),
        Err(_) => return Err(ModelError::Read("timed out".into())),
    }
    if object.info().nuid != info.nuid {
        return Err(ModelError::Read("replaced while reading".into()));
    }
    decode(team, meta, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::params::TensorSpec;

    fn arch(n: u32) -> Architecture {
        Architecture {
            tensors: vec![TensorSpec::new("w", &[1, n])],
        }
    }

    fn entry(team: &str, values: Vec<f32>, samples: u64, reliability: f64) -> TeamEntry {
        let n = values.len() as u32;
        TeamEntry {
            team: team.into(),
            version: 3,
            samples,
            reliability,
            params: Arc::new(ParamSet::new(arch(n), vec![values]).unwrap()),
        }
    }

    #[test]
    fn the_merge_weighs_teams_by_samples_times_reliability() {
        let a = entry("a", vec![0.0, 1.0], 1, 1.0);
        let b = entry("b", vec![3.0, 5.0], 3, 0.5);
        let m = merge("a", &arch(2), &[b, a]).unwrap();
        // Weights 1 and 1.5.
        let expect = [(0.0 + 1.5 * 3.0) / 2.5, (1.0 + 1.5 * 5.0) / 2.5];
        for (got, want) in m.params.values[0].iter().zip(expect) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert_eq!(
            m.inputs.iter().map(|i| i.team.as_str()).collect::<Vec<_>>(),
            ["a", "b"]
        );
        assert_eq!(m.others, [("b".to_owned(), 3)]);
        assert!(m.skipped.is_empty());
    }

    #[test]
    fn a_mismatched_or_non_finite_team_is_skipped_and_named() {
        let a = entry("a", vec![1.0, 1.0], 1, 1.0);
        let wide = entry("c", vec![1.0, 2.0, 3.0], 5, 1.0);
        let nan = entry("d", vec![f32::NAN, 0.0], 5, 1.0);
        let b = entry("b", vec![3.0, 3.0], 1, 1.0);
        let m = merge("a", &arch(2), &[nan, wide, b, a]).unwrap();
        assert_eq!(m.skipped, ["c", "d"]);
        assert_eq!(m.params.values[0], [2.0, 2.0]);
        let none = merge("a", &arch(2), &[entry("c", vec![1.0; 3], 1, 1.0)]);
        assert!(matches!(none, Err(ModelError::Nothing(1))));
        // No weight at all: nothing to merge either.
        let zero = merge("a", &arch(2), &[entry("b", vec![1.0; 2], 0, 1.0)]);
        assert!(zero.is_err());
    }

    #[test]
    fn the_merge_does_not_depend_on_the_order_of_its_inputs() {
        let teams = [
            entry("t3", vec![0.1, -0.7], 2, 0.9),
            entry("t1", vec![0.3, 0.2], 5, 0.4),
            entry("t2", vec![-1.1, 0.25], 1, 1.0),
        ];
        let one = merge("t1", &arch(2), &teams).unwrap();
        let mut rev = teams.to_vec();
        rev.reverse();
        let two = merge("t2", &arch(2), &rev).unwrap();
        let bits = |m: &Merged| {
            m.params.values[0]
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&one), bits(&two));
        assert_eq!(one.inputs, two.inputs);
        assert_eq!(one.model(7).unwrap().bytes, one.model(7).unwrap().bytes);
    }

    #[test]
    fn metadata_round_trips_and_bad_metadata_is_refused() {
        let t = TeamModel {
            version: 4,
            samples: 2,
            reliability: 0.82,
            region_base: Some(3),
            bytes: Arc::new(Vec::new()),
        };
        assert_eq!(parse_metadata(&metadata(&t)).unwrap(), (4, 2, 0.82));
        for (k, v) in [("version", "x"), ("samples", "-1"), ("reliability", "NaN")] {
            let mut m = metadata(&t);
            m.insert(k.into(), v.into());
            assert!(parse_metadata(&m).is_err(), "{k}={v}");
        }
        assert!(decode("b", (1, 1, 1.0), b"not a model").is_err());
        assert_eq!(team_of_stream("OBJ_models_t2"), Some("t2"));
        assert_eq!(team_of_stream("OBJ_models_T2"), None);
        assert_eq!(team_of_stream("MAP_t2"), None);
    }
}
