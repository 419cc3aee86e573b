//! Ground truth stays in the world, by construction (ARCHITECTURE.md, "Invariants").

use std::path::Path;

use xface_protocol::picture::belief::{Belief, BeliefConfig, PriorModel};
use xface_protocol::picture::map::Map;
use xface_protocol::scenario::ScenarioFile;
use xface_scenarios::knowledge::Knowledge;
use xface_scenarios::policy::{self, BASELINES};
use xface_scenarios::truth::WorldFile;

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The core links only `protocol`, whose scenario parse drops `[truth]` unread.
#[test]
fn the_core_cannot_link_the_world() {
    let manifest = std::fs::read_to_string(root().join("core-server/Cargo.toml")).unwrap();
    let doc: toml::Table = manifest.parse().unwrap();
    for table in ["dependencies", "dev-dependencies", "build-dependencies"] {
        let Some(deps) = doc.get(table).and_then(|t| t.as_table()) else {
            continue;
        };
        for name in ["xface-scenarios", "xface-agent", "xface-lab"] {
            assert!(
                !deps.contains_key(name),
                "xface-core [{table}] must not name {name}"
            );
        }
    }
}

/// Every robust file: the team's view resolves as if `[truth]` were absent; the world's view
/// differs.
#[test]
fn robust_files_hide_their_truth_from_the_team() {
    for entry in std::fs::read_dir(root().join("scenarios/robust")).unwrap() {
        let path = entry.unwrap().path();
        let src = std::fs::read_to_string(&path).unwrap();
        let cut = src
            .find("\n[truth")
            .expect("a robust file has a [truth] table");
        let told = ScenarioFile::parse(&src, "told").unwrap().resolve_seeded(5);
        let plain = ScenarioFile::parse(&src[..cut], "plain")
            .unwrap()
            .resolve_seeded(5);
        assert_eq!(told, plain, "{}", path.display());
        // The belief built from the team's view is the same with or without the truth.
        let map = Map::generate(&told, 5).unwrap();
        let prior = PriorModel::default();
        assert_eq!(
            Belief::adaptive(&told, &map, &prior, BeliefConfig::default()),
            Belief::adaptive(&plain, &map, &prior, BeliefConfig::default())
        );
        assert!(WorldFile::load(&path).is_ok(), "{}", path.display());
    }
}

/// Only the evaluation ceilings `greedy-truth` and `greedy-revealed` ask for the truth.
#[test]
fn no_other_policy_asks_for_the_truth() {
    for name in BASELINES {
        let p = policy::baseline(name).unwrap();
        assert_eq!(
            p.knowledge().reads_truth(),
            matches!(name, "greedy-truth" | "greedy-revealed"),
            "{name}"
        );
    }
    let ddqn = xface_agent::search::ddqn_policy::DdqnPolicy::load(
        &root().join("agent-client/models/default.xfm"),
    )
    .unwrap();
    assert!(matches!(
        xface_scenarios::policy::Policy::knowledge(&ddqn),
        Knowledge::Belief { .. }
    ));
}
