//! Hierarchical federation: team models and team priors through the object store, one region
//! merge of each per core.
//!
//! Two kinds of team object ([`Kind`]) travel the same way, each merged on its own:
//!
//! - **Team model** ([`OBJECT`], the policy). A local round that merged at least one upload
//!   makes the team's model ([`crate::operation::federation::TeamModel`]: the round's `.xfm`, the uploads
//!   merged, their mean Eq. 3 weight, the region merge it started from).
//! - **Team prior** ([`PRIOR_OBJECT`], the survivor prior). After a refit of the belief, its
//!   online-adapted prior weights (f32 `.xfm`, one `[1, 8]` tensor: exact, and 8 weights
//!   need no AASQ), `version` the belief's refit count (journaled state: a restart replays to
//!   the same count, so it never goes back), `samples` the free cells with own scans behind
//!   it (another team's scans count in that team's prior), `reliability`
//!   [`PRIOR_RELIABILITY`], `region_base` the region prior it was adapted under.
//!
//! For both:
//!
//! - **Own bucket.** The task puts the object into the object store bucket `models_<team>`
//!   (stream `OBJ_models_<team>`) on the team's own leaf, with metadata `version`, `samples`,
//!   `reliability` and `region_base`; a new put of the same name purges the old chunks, so
//!   the bucket holds the newest only. Only the team's own results are published, never a
//!   region merge: a team's agents and scans count once in the region.
//! - **Hub copy.** Each core creates on the hub a copy `OBJ_models_<team>` of its own
//!   bucket (a stream with the bucket as its one source), so a team cut off or killed stays
//!   readable (sources resume by sequence when a link returns).
//! - **Local copies.** Each core lists the hub's `OBJ_models_*` while the hub answers and
//!   creates on its own leaf a copy of each other team's hub copy. It reads the other
//!   teams' objects from those, locally: a cut team keeps the newest it had, and a restarted
//!   core re-reads them (the copies are on the leaf's disk). Copies are sourced streams, not
//!   mirrors, so that when the hub comes back the core can restart their sources at once
//!   (`recovery::Watchdog::hub_back`) instead of waiting out the server's retry back-off.
//! - **Region merge.** [`merge`]: Eq. 3 ([`xface_protocol::model::aggregate::aggregate`], weighted
//!   mean) over the teams' newest objects of the kind (own included), in team-id order,
//!   weights `samples x reliability`; architecture and finiteness checked (no update-norm
//!   bound: there is no common reference), a team that fails is skipped and named. Every core
//!   computes it from the same inputs, so all hold the same parameters without a hub process.
//!   When it is due ([`Kind::due`]) the writer journals it and installs it: a model merge
//!   (`Record::RegionMerged`) as the next global version (`GET /v1/model`, the agents' usual
//!   path), a prior merge (`Record::RegionPriorMerged`) as the belief's anchor
//!   ([`crate::operation::board::Mission::install_region_prior`]). Replay gives the same state.
//! - **Cut off.** Nothing here is needed for local rounds or refits: a cut team keeps its
//!   own, and when the link returns the copies catch up and the next tick merges again.
//!
//! A malformed object (metadata, size, model) is counted (`xface_team_models_rejected_total`,
//! `xface_team_priors_rejected_total`) and skipped until that team puts another.

use async_nats::jetstream::{self, object_store, stream};
use std::collections::{BTreeMap, HashMap};
use tokio::io::AsyncReadExt;
use tokio_stream::StreamExt;
use xface_protocol::model::params::Architecture;
use xface_protocol::picture::belief::PriorModel;

use super::region_merge::*;
use crate::operation::federation::TeamModel;
use crate::operation::region_sender::RegionMergeSender;
use crate::operation::state::Shared;

/// A copy of stream `name` in domain `domain`: a stream with that one source, bounded. Not a
/// mirror: a mirror's source cannot be restarted, and after a hub restart its retry back-off
/// (tens of seconds) holds the models back; a source can be removed and added back
/// ([`super::recovery::SourceControl::restart`]), and then resumes after the last message it copied.
fn copy_of(name: &str, domain: &str) -> stream::Config {
    stream::Config {
        name: name.to_owned(),
        sources: Some(vec![super::recovery::source_in(name, domain)]),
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

/// What one other team's bucket last held of one kind.
#[derive(Debug)]
struct Seen {
    /// The object last looked at (read or refused).
    nuid: String,
    /// The team's last good object.
    entry: Option<TeamEntry>,
}

/// One kind's state in the teams task.
#[derive(Default)]
struct Channel {
    /// Own version last put (or found in the bucket).
    published: Option<u64>,
    /// The own object, decoded once per version.
    own: Option<TeamEntry>,
    others: BTreeMap<String, Seen>,
    /// The inputs changed since the last merge attempt.
    dirty: bool,
}

/// The teams task's model and prior state; kept across NATS sessions.
#[derive(Default)]
pub struct Models {
    model: Channel,
    prior: Channel,
    /// Bucket handles of this session.
    buckets: HashMap<String, object_store::ObjectStore>,
}

impl Models {
    fn channel(&mut self, kind: Kind) -> &mut Channel {
        match kind {
            Kind::Model => &mut self.model,
            Kind::Prior => &mut self.prior,
        }
    }

    /// At the start of a session: creates the team's bucket if missing and learns what it
    /// already holds.
    pub async fn start(&mut self, js: &jetstream::Context, team: &str) -> Result<(), String> {
        self.buckets.clear();
        let own = match js.get_object_store(bucket(team)).await {
            Ok(b) => b,
            Err(_) => js
                .create_object_store(object_store::Config {
                    bucket: bucket(team),
                    description: Some(format!("team {team}'s newest model and prior")),
                    max_bytes: BUCKET_BYTES,
                    storage: stream::StorageType::File,
                    ..Default::default()
                })
                .await
                .map_err(|e| e.to_string())?,
        };
        for kind in Kind::ALL {
            let ch = self.channel(kind);
            // Merge again after a reconnect: a restart may have happened in between.
            ch.dirty = true;
            let Ok(info) = own.info(kind.object()).await else {
                continue;
            };
            ch.published = parse_metadata(&info.metadata).ok().map(|m| m.0);
            // What the other teams hold of ours is the merge's own input, until a newer one:
            // a restarted core merges the same bytes as they do.
            if let Ok(e) = read(&own, kind.object(), team, &info).await {
                if ch.own.as_ref().is_none_or(|o| o.version <= e.version) {
                    ch.own = Some(e);
                }
            }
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

    /// Puts the own team model and prior when new, reads the others' new ones from the
    /// leaf's copies, and hands a region merge of each kind to the writer when it is due.
    pub async fn tick(
        &mut self,
        js: &jetstream::Context,
        shared: &Shared,
        team: &str,
        writer: &RegionMergeSender,
    ) {
        // Copies under the lock; everything else outside it.
        let (own_model, arch, prior) = {
            let core = shared.lock();
            let belief = core.mission.belief();
            (
                core.fed.team_model().cloned(),
                core.fed.architecture(),
                (
                    belief.refits(),
                    belief.labelled_cells(),
                    core.mission.region_prior().map(|r| r.version),
                    belief.prior_model().0.clone(),
                ),
            )
        };
        if let Some(own) = own_model {
            self.offer_own(Kind::Model, team, &own, shared).await;
        }
        let (refits, labelled, region_base, weights) = prior;
        // Encoded only when new (a refit since the last look) or not yet put (a failed put
        // is retried every tick, as the model's is).
        let ch = &self.prior;
        let stale = ch.own.as_ref().is_none_or(|e| e.version != refits)
            || ch.published.is_none_or(|p| p < refits);
        if refits > 0 && stale {
            match team_prior(refits, labelled, region_base, &weights) {
                Ok(Some(own)) => self.offer_own(Kind::Prior, team, &own, shared).await,
                Ok(None) => {}
                Err(e) => tracing::error!(error = %e, "own team prior does not encode"),
            }
        }
        self.refresh(js, team, shared).await;
        self.offer_merge(Kind::Model, team, arch, shared, writer)
            .await;
        self.offer_merge(
            Kind::Prior,
            team,
            Some(PriorModel::architecture()),
            shared,
            writer,
        )
        .await;
    }

    /// Publishes the own object of `kind` when new, and takes it as the merge's own input.
    async fn offer_own(&mut self, kind: Kind, team: &str, own: &TeamModel, shared: &Shared) {
        self.publish(kind, team, own, shared).await;
        let ch = self.channel(kind);
        if ch.own.as_ref().is_none_or(|e| e.version != own.version) {
            let meta = (own.version, own.samples, own.reliability);
            match decode(team, meta, &own.bytes) {
                Ok(e) => ch.own = Some(e),
                Err(e) => {
                    tracing::error!(error = %e, kind = kind.label(), "own object does not decode")
                }
            }
            ch.dirty = true;
        }
    }

    /// Merges the teams' objects of `kind` when its inputs changed, and hands the merge to
    /// the writer when it is due.
    async fn offer_merge(
        &mut self,
        kind: Kind,
        team: &str,
        arch: Option<Architecture>,
        shared: &Shared,
        writer: &RegionMergeSender,
    ) {
        let ch = self.channel(kind);
        if !ch.dirty {
            return;
        }
        let entries: Vec<TeamEntry> = ch
            .own
            .iter()
            .cloned()
            .chain(ch.others.values().filter_map(|s| s.entry.clone()))
            .collect();
        if !entries.iter().any(|e| e.team != team) {
            ch.dirty = false;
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
                tracing::warn!(error = %e, kind = kind.label(), "no region merge");
                ch.dirty = false;
                return;
            }
            Err(e) => {
                tracing::error!(error = %e, "region merge task failed");
                return;
            }
        };
        if !kind.due(&shared.lock(), &merged) {
            ch.dirty = false;
            return;
        }
        // `None`: not durable (a failing disk) or overtaken; the next tick tries again while
        // it is still due.
        if writer.install(kind, merged).await.is_some() {
            ch.dirty = false;
        }
    }

    async fn publish(&mut self, kind: Kind, team: &str, own: &TeamModel, shared: &Shared) {
        if self
            .channel(kind)
            .published
            .is_some_and(|p| p >= own.version)
        {
            return;
        }
        let Some(b) = self.buckets.get(team) else {
            return;
        };
        let meta = object_store::ObjectMetadata {
            name: kind.object().into(),
            description: Some(format!("team {team}, {} {}", kind.label(), own.version)),
            metadata: metadata(own),
            ..Default::default()
        };
        let mut data: &[u8] = &own.bytes;
        let put = tokio::time::timeout(READ_TIMEOUT, b.put(meta, &mut data)).await;
        match put {
            Ok(Ok(_)) => {
                tracing::info!(
                    kind = kind.label(),
                    version = own.version,
                    samples = own.samples,
                    "published"
                );
                self.channel(kind).published = Some(own.version);
                kind.published(&shared.metrics).inc();
            }
            Ok(Err(e)) => tracing::warn!(error = %e, kind = kind.label(), "not published yet"),
            Err(_) => tracing::warn!(kind = kind.label(), "put timed out"),
        }
    }

    /// Reads the other teams' newest objects from this leaf's copies.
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
            for kind in Kind::ALL {
                let ch = match kind {
                    Kind::Model => &mut self.model,
                    Kind::Prior => &mut self.prior,
                };
                refresh_one(b, kind, &t, ch, shared).await;
            }
        }
    }
}

/// Reads team `t`'s object of `kind` if it changed since the last look.
async fn refresh_one(
    b: &object_store::ObjectStore,
    kind: Kind,
    t: &str,
    ch: &mut Channel,
    shared: &Shared,
) {
    // Nothing put yet (or not copied yet): look again next tick.
    let Ok(info) = b.info(kind.object()).await else {
        return;
    };
    if ch.others.get(t).is_some_and(|s| s.nuid == info.nuid) {
        return;
    }
    // A refused object leaves the team's last good one in the merge.
    let last_good = ch.others.get(t).and_then(|s| s.entry.clone());
    let entry = match read(b, kind.object(), t, &info).await {
        Ok(e) => Some(e),
        Err(ModelError::Read(e)) => {
            // Perhaps not all chunks are copied yet: try again next tick.
            tracing::debug!(team = %t, kind = kind.label(), error = %e, "not readable yet");
            return;
        }
        Err(e) => {
            tracing::warn!(team = %t, kind = kind.label(), error = %e, "refused");
            kind.rejected(&shared.metrics).inc();
            None
        }
    };
    if let Some(e) = &entry {
        tracing::info!(team = %t, kind = kind.label(), version = e.version, "received");
        ch.dirty = true;
    }
    let entry = entry.or(last_good);
    ch.others.insert(
        t.to_owned(),
        Seen {
            nuid: info.nuid,
            entry,
        },
    );
}

async fn read(
    b: &object_store::ObjectStore,
    object: &str,
    team: &str,
    info: &object_store::ObjectInfo,
) -> Result<TeamEntry, ModelError> {
    let meta = parse_metadata(&info.metadata)?;
    if info.size > MAX_MODEL_BYTES {
        return Err(ModelError::TooLarge(info.size));
    }
    let mut object = b
        .get(object)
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
    use std::sync::Arc;

    use super::*;
    use xface_protocol::model::params::{ParamSet, TensorSpec};
    use xface_protocol::model::{ModelMeta, QuantModel};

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

    /// A team prior as another core reads it: its metadata parsed, its bytes decoded.
    fn received(team: &str, t: &TeamModel) -> Result<TeamEntry, ModelError> {
        decode(team, parse_metadata(&metadata(t))?, &t.bytes)
    }

    fn prior(w: [f64; 8]) -> PriorModel {
        PriorModel {
            weights: w,
            version: 4,
        }
    }

    #[test]
    fn team_priors_merge_by_their_labelled_cells() {
        assert!(team_prior(0, 5, None, &prior([1.0; 8])).unwrap().is_none());
        let mut w1 = [0.0; 8];
        w1[3] = 1.0;
        let mut w2 = [0.0; 8];
        w2[3] = -1.0;
        w2[6] = 0.5;
        let t1 = team_prior(3, 30, Some(1), &prior(w1)).unwrap().unwrap();
        let t2 = team_prior(5, 10, None, &prior(w2)).unwrap().unwrap();
        assert_eq!((t1.version, t1.samples, t1.reliability), (3, 30, 1.0));
        assert_eq!(metadata(&t1)["region_base"], "1");
        let entries = [received("t2", &t2).unwrap(), received("t1", &t1).unwrap()];
        let m = merge("t1", &PriorModel::architecture(), &entries).unwrap();
        let back = PriorModel::from_bytes(&m.model(2).unwrap().bytes).unwrap();
        // Weights 30 and 10: (30 * 1 - 10) / 40 and 10 * 0.5 / 40.
        assert!((back.weights[3] - 0.5).abs() < 1e-6, "{:?}", back.weights);
        assert!((back.weights[6] - 0.125).abs() < 1e-6, "{:?}", back.weights);
        assert_eq!(back.weights[0], 0.0);
        assert_eq!(m.others, [("t2".to_owned(), 5)]);
        // f32 exactly: what a team puts is what the others merge.
        assert_eq!(entries[1].params.values[0][3], 1.0);
    }

    #[test]
    fn a_malformed_team_prior_is_skipped_and_named() {
        let good = team_prior(2, 8, None, &prior([0.25; 8])).unwrap().unwrap();
        // A policy model put under the prior's name: decodes, but is not [1, 8].
        let policy = TeamModel {
            bytes: Arc::new(
                QuantModel::f32(&ParamSet::zeros(arch(3)), ModelMeta::default())
                    .unwrap()
                    .to_bytes()
                    .unwrap(),
            ),
            ..good.clone()
        };
        // A prior behind no labelled cell.
        let empty = TeamModel {
            samples: 0,
            ..good.clone()
        };
        let entries = [
            received("t1", &good).unwrap(),
            received("t3", &policy).unwrap(),
            received("t4", &empty).unwrap(),
        ];
        let m = merge("t1", &PriorModel::architecture(), &entries).unwrap();
        assert_eq!(m.skipped, ["t3"]);
        // The empty one is taken in with weight 0: it changes nothing.
        assert_eq!(m.params.values[0], [0.25; 8]);
        // Refused before the merge: bytes that are no model, metadata that does not parse.
        let garbage = TeamModel {
            bytes: Arc::new(b"not a model".to_vec()),
            ..good.clone()
        };
        assert!(matches!(
            received("t5", &garbage),
            Err(ModelError::Decode(_))
        ));
        let mut meta = metadata(&good);
        meta.insert("samples".into(), "many".into());
        assert!(matches!(
            parse_metadata(&meta),
            Err(ModelError::Metadata("samples"))
        ));
        assert_eq!(Kind::Prior.object(), "team-prior");
        assert_ne!(Kind::Prior.object(), Kind::Model.object());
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
