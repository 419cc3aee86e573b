//! The shared state handle: mission and federation behind one lock, plus recovery.
//!
//! Why a std `Mutex` rather than tokio's: every critical section is short, CPU-only work (fold a
//! report, build a status body) and never awaits, so a blocking lock is cheaper and cannot be
//! held across an `.await` by construction. The journal's writer thread takes it per command;
//! read handlers take it to copy out what they serve and serialise outside it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use xface_protocol::belief::PriorModel;

use crate::federation::{self, FedSnapshot, Federation, RegionMerge};
use crate::metrics::Metrics;
use crate::mission::{Mission, MissionSnapshot};
use crate::store::Record;

/// Mission plus federation: everything the journal rebuilds.
#[derive(Debug)]
pub struct Core {
    pub mission: Mission,
    pub fed: Federation,
}

/// What a snapshot file holds.
#[derive(Serialize, Deserialize)]
pub struct CoreSnapshot {
    pub mission: MissionSnapshot,
    pub fed: FedSnapshot,
}

/// Why recovery could not rebuild the state.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error("snapshot does not decode: {0}")]
    Snapshot(String),
    #[error("snapshot was taken for another map (scenario or seed changed)")]
    WrongMap,
    #[error("journal round {version} holds a bad model: {reason}")]
    Model { version: u64, reason: String },
    #[error("journal region prior {version} holds a bad prior model: {reason}")]
    Prior { version: u64, reason: String },
}

impl Core {
    /// Applies one journal record during recovery (the same functions the live path uses).
    pub fn replay(&mut self, record: Record) -> Result<(), RecoverError> {
        match record {
            Record::Join {
                id,
                kind,
                position,
                battery,
                at_ms,
            } => {
                let req = xface_protocol::wire::JoinRequest {
                    kind: kind.into(),
                    position: position.into(),
                    battery,
                    protocol: None,
                };
                self.mission.apply_join(id, &req, at_ms);
            }
            Record::Report { id, at_ms, report } => {
                // Only acknowledged reports are journaled; each applied once at write time.
                let _ = self.mission.apply_report(id, &report.into(), at_ms);
            }
            Record::Upload { agent, at_ms, body } => {
                let arch = self.fed.architecture();
                if let Ok(up) = federation::decode(&body, arch.as_ref()) {
                    let rate = self.comm_rate(agent);
                    let _ = self.fed.admit(agent, up, body, rate, at_ms);
                }
            }
            Record::RoundClosed {
                version,
                model,
                contributors,
                reliability,
                ..
            } => {
                self.fed
                    .replay_close(version, model, contributors.len() as u64, reliability)
                    .map_err(|e| RecoverError::Model {
                        version,
                        reason: e.to_string(),
                    })?;
            }
            Record::RegionMerged {
                version,
                teams,
                skipped,
                model,
                ..
            } => {
                let inputs = teams.into_iter().map(Into::into).collect();
                self.fed
                    .replay_region(version, model, inputs, skipped)
                    .map_err(|e| RecoverError::Model {
                        version,
                        reason: e.to_string(),
                    })?;
            }
            Record::RegionPriorMerged {
                version,
                teams,
                skipped,
                model,
                ..
            } => {
                // The same decode the live install used on the same bytes: the same weights.
                let prior = PriorModel::from_bytes(&model).map_err(|e| RecoverError::Prior {
                    version,
                    reason: e.to_string(),
                })?;
                let merge = RegionMerge {
                    version,
                    inputs: teams.into_iter().map(Into::into).collect(),
                    skipped,
                };
                self.mission.install_region_prior(prior.weights, merge);
            }
        }
        Ok(())
    }

    /// Restores from a snapshot payload.
    pub fn restore(&mut self, payload: &[u8]) -> Result<(), RecoverError> {
        let snap: CoreSnapshot =
            postcard::from_bytes(payload).map_err(|e| RecoverError::Snapshot(e.to_string()))?;
        if !self.mission.restore(snap.mission) {
            return Err(RecoverError::WrongMap);
        }
        let rates: std::collections::BTreeMap<u32, f64> = self
            .mission
            .agents()
            .values()
            .map(|a| (a.id, a.comm_success_rate()))
            .collect();
        self.fed
            .restore(snap.fed, |id| rates.get(&id).copied().unwrap_or(1.0))
            .map_err(|e| RecoverError::Snapshot(e.to_string()))
    }

    pub fn snapshot(&self) -> CoreSnapshot {
        CoreSnapshot {
            mission: self.mission.snapshot(),
            fed: self.fed.snapshot(),
        }
    }

    /// The core's view of an agent's communication success rate.
    pub fn comm_rate(&self, id: u32) -> f64 {
        self.mission
            .agents()
            .get(&id)
            .map_or(1.0, |a| a.comm_success_rate())
    }

    /// Ids of the active agents.
    pub fn active_ids(&self) -> Vec<u32> {
        self.mission
            .agents()
            .values()
            .filter(|a| a.active)
            .map(|a| a.id)
            .collect()
    }
}

/// Everything handlers and the writer share.
#[derive(Debug)]
pub struct Shared {
    core: Mutex<Core>,
    pub metrics: Metrics,
    /// Set when a journal write failed: memory may be ahead of disk, writes are refused.
    pub poisoned: AtomicBool,
    /// The map version the journal holds on disk: the live views publish cells up to it.
    durable: AtomicU64,
    /// Woken when `durable` (or anything else worth publishing) moved.
    pub durable_notify: tokio::sync::Notify,
    /// The other teams (`crate::teams`), as `/status` lists them; empty without `--nats`.
    pub teams: crate::teams::Roster,
    /// How many times the state was rebuilt from the journal in process: what is not
    /// journaled (other teams' cells) must then be applied again.
    rebuilds: AtomicU64,
}

impl Shared {
    pub fn new(core: Core, metrics: Metrics) -> Arc<Self> {
        Arc::new(Self {
            core: Mutex::new(core),
            metrics,
            poisoned: AtomicBool::new(false),
            durable: AtomicU64::new(0),
            durable_notify: tokio::sync::Notify::new(),
            teams: crate::teams::Roster::default(),
            rebuilds: AtomicU64::new(0),
        })
    }

    /// The map version on disk (everything at or below it survives a crash).
    pub fn durable_version(&self) -> u64 {
        self.durable.load(Ordering::Acquire)
    }

    /// Records that the journal now holds map version `version`, and wakes the live views.
    pub fn mark_durable(&self, version: u64) {
        self.durable.fetch_max(version, Ordering::AcqRel);
        self.durable_notify.notify_one();
    }

    /// Locks the state. A poisoned lock (a panic elsewhere) still yields the data: every
    /// mutation is a sequence of plain field updates that leaves it consistent.
    pub fn lock(&self) -> MutexGuard<'_, Core> {
        self.core.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Puts a state rebuilt from the journal in place of one that ran ahead of it (after a
    /// failed write), and accepts writes again.
    pub fn recovered(&self, core: Core) {
        let version = core.mission.version();
        *self.lock() = core;
        self.durable.store(version, Ordering::Release);
        self.rebuilds.fetch_add(1, Ordering::AcqRel);
        self.poisoned.store(false, Ordering::Release);
        self.durable_notify.notify_one();
    }

    /// Counts in-process rebuilds of the state ([`Shared::recovered`]).
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds.load(Ordering::Acquire)
    }

    pub fn is_poisoned(&self) -> bool {
        self.poisoned.load(Ordering::Acquire)
    }
}

/// Unix time in milliseconds.
pub fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::sync::Arc;

    use xface_protocol::belief::FEATURES;
    use xface_protocol::map::Map;
    use xface_protocol::params::ParamSet;
    use xface_protocol::scenario::ScenarioFile;

    use super::*;
    use crate::federation::FedConfig;
    use crate::mission::MissionConfig;
    use crate::store::layout::{StoredCell, StoredKind, StoredReport, StoredScan};
    use crate::teams::models::{Kind, TeamEntry, merge};

    const SCENARIO: &str = "name = \"unit\"\nwidth = 12\nheight = 12\nhours = 6.0\n\
        survivors = 5\ndetection_prob = 0.8\nscan_requirement = 2\nscan_range = 1\n\
        obstacle_ratio = 0.1\nbase = [0, 0]\n[agents]\nresponder = 1\n";

    fn core() -> Core {
        let scenario = ScenarioFile::parse(SCENARIO, "unit.toml")
            .unwrap()
            .resolve_seeded(1);
        let map = Map::generate(&scenario, 1).unwrap();
        let mission = Mission::new(
            scenario,
            map,
            &PriorModel::default(),
            MissionConfig::default(),
        );
        Core {
            mission,
            fed: Federation::new(FedConfig::default(), None).unwrap(),
        }
    }

    fn team(id: &str, version: u64, samples: u64, w: [f64; FEATURES]) -> TeamEntry {
        let prior = PriorModel {
            weights: w,
            version: 0,
        };
        TeamEntry {
            team: id.into(),
            version,
            samples,
            reliability: 1.0,
            params: Arc::new(prior.to_params()),
        }
    }

    /// Own scans, then a region prior of two teams, as the writer journals them.
    fn records(weights: ([f64; FEATURES], [f64; FEATURES])) -> Vec<Record> {
        let join = Record::Join {
            id: 1,
            kind: StoredKind::Responder,
            position: StoredCell { x: 0, y: 0 },
            battery: 1.0,
            at_ms: 1,
        };
        let c = core();
        let scans = c
            .mission
            .map
            .free_cells()
            .take(20)
            .map(|cell| StoredScan {
                cell: cell.into(),
                detected: false,
            })
            .collect();
        let report = Record::Report {
            id: 1,
            at_ms: 2,
            report: StoredReport {
                seq: 1,
                step: 1,
                position: StoredCell { x: 0, y: 0 },
                battery: 1.0,
                scans,
            },
        };
        let entries = [team("t2", 3, 30, weights.1), team("t1", 2, 10, weights.0)];
        let merged = merge("t1", &PriorModel::architecture(), &entries).unwrap();
        let prior = Record::RegionPriorMerged {
            version: 1,
            at_ms: 3,
            teams: merged.inputs.iter().cloned().map(Into::into).collect(),
            skipped: merged.skipped.clone(),
            model: merged.model(1).unwrap().bytes.to_vec(),
        };
        vec![join, report, prior]
    }

    #[test]
    fn a_region_prior_moves_the_anchor_and_heat_replays_and_is_not_due_twice() {
        let mut w1 = [0.0; FEATURES];
        w1[6] = -1.0;
        let mut w2 = [0.0; FEATURES];
        w2[6] = 1.0;
        w2[0] = 2.0;
        let recs = records((w1, w2));
        let kind = Kind::Prior;
        let mut live = core();
        for r in &recs[..2] {
            live.replay(r.clone()).unwrap();
        }
        let (heat, version) = (live.mission.picture().heat.clone(), live.mission.version());
        live.replay(recs[2].clone()).unwrap();
        // Eq. 3 by samples: 10 of team 1's, 30 of team 2's.
        let anchor = live.mission.belief().prior_model().1.weights;
        assert!((anchor[6] - 0.5).abs() < 1e-6, "{anchor:?}");
        assert!((anchor[0] - 1.5).abs() < 1e-6, "{anchor:?}");
        assert_ne!(
            live.mission.picture().heat,
            heat,
            "the heat follows the prior"
        );
        assert_eq!(
            live.mission.version(),
            version + 1,
            "moved cells at a new version"
        );
        assert!(!live.mission.changes_since(version).0.is_empty());
        let region = live.mission.region_prior().unwrap().clone();
        assert_eq!(region.version, 1);
        assert_eq!(
            region
                .inputs
                .iter()
                .map(|i| (i.team.as_str(), i.version, i.samples))
                .collect::<Vec<_>>(),
            [("t1", 2, 10), ("t2", 3, 30)]
        );
        // The same inputs again are not due; a newer prior of any team is.
        let again = merge(
            "t1",
            &PriorModel::architecture(),
            &[team("t1", 2, 10, w1), team("t2", 3, 30, w2)],
        )
        .unwrap();
        assert!(!kind.due(&live, &again));
        assert_eq!(kind.next_version(&live), 2);
        let newer_own = merge(
            "t1",
            &PriorModel::architecture(),
            &[team("t1", 3, 12, w1), team("t2", 3, 30, w2)],
        )
        .unwrap();
        assert!(kind.due(&live, &newer_own));

        // Replay and a snapshot give the same state, bit for bit.
        let mut replayed = core();
        for r in recs {
            replayed.replay(r).unwrap();
        }
        let bits = |c: &Core| postcard::to_stdvec(&c.mission.snapshot()).unwrap();
        assert_eq!(bits(&replayed), bits(&live));
        let mut restored = core();
        restored
            .restore(&postcard::to_stdvec(&live.snapshot()).unwrap())
            .unwrap();
        assert_eq!(restored.mission.region_prior(), Some(&region));
        assert_eq!(bits(&restored), bits(&live));
    }

    #[test]
    fn a_journaled_region_prior_that_is_no_prior_stops_recovery() {
        let mut c = core();
        let wide = ParamSet::zeros(xface_protocol::params::Architecture {
            tensors: vec![xface_protocol::params::TensorSpec::new("w", &[1, 3])],
        });
        let meta = xface_protocol::model::ModelMeta::default();
        let model = xface_protocol::model::QuantModel::f32(&wide, meta)
            .unwrap()
            .to_bytes()
            .unwrap();
        let record = Record::RegionPriorMerged {
            version: 1,
            at_ms: 0,
            teams: Vec::new(),
            skipped: Vec::new(),
            model,
        };
        assert!(matches!(
            c.replay(record),
            Err(RecoverError::Prior { version: 1, .. })
        ));
        assert!(c.mission.region_prior().is_none());
    }
}
