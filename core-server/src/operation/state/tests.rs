//! Tests of the state: replay of every record kind, snapshots and their restore.

#![allow(clippy::unwrap_used)]

use std::sync::Arc;

use xface_protocol::model::params::ParamSet;
use xface_protocol::picture::belief::FEATURES;
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::ScenarioFile;

use super::*;
use crate::operation::board::MissionConfig;
use crate::operation::federation::FedConfig;
use crate::store::layout::{StoredCell, StoredKind, StoredReport, StoredScan};
use crate::teams::region_merge::{Kind, TeamEntry, merge};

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
    let bits = |c: &Core| xface_protocol::codec::encode_body(&c.mission.snapshot()).unwrap();
    assert_eq!(bits(&replayed), bits(&live));
    let mut restored = core();
    restored
        .restore(&xface_protocol::codec::encode_body(&live.snapshot()).unwrap())
        .unwrap();
    assert_eq!(restored.mission.region_prior(), Some(&region));
    assert_eq!(bits(&restored), bits(&live));
}

#[test]
fn a_journaled_region_prior_that_is_no_prior_stops_recovery() {
    let mut c = core();
    let wide = ParamSet::zeros(xface_protocol::model::params::Architecture {
        tensors: vec![xface_protocol::model::params::TensorSpec::new("w", &[1, 3])],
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
