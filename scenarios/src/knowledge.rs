//! What the team knows: the shared [`Picture`] folded from scan events, plus where agents
//! have stood. Baselines decide from this and the agents' own states only, never from ground
//! truth.
//!
//! Three ways to fold scans ([`Knowledge`]), chosen by the policy:
//! - `Nominal`: [`Picture::apply`] with the scenario's values taken as exact (`greedy`,
//!   `assigned`, `sweep`, `random-walk`: what a planner does that trusts its inputs);
//! - `Belief`: the shipped belief ([`xface_protocol::belief`]: calibrated sensor, learned
//!   prior), what the core and the agents run (`adaptive`, `ddqn:`);
//! - `Truth`: a fixed belief built from the world's truth, the ceiling for model mismatch
//!   (`greedy-truth`, evaluation only). Only [`crate::mission`] can build it, from the world
//!   it runs; the policy itself still sees nothing but the picture.

use std::sync::Arc;

use xface_protocol::belief::{Belief, BeliefConfig, PriorModel};
use xface_protocol::map::Map;
use xface_protocol::picture::Picture;
use xface_protocol::scenario::Scenario;

use crate::world::{AgentState, Event};

/// How a policy wants the team's scans folded.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum Knowledge {
    #[default]
    Nominal,
    Belief {
        prior: Arc<PriorModel>,
        config: BeliefConfig,
    },
    /// Evaluation only: see the module docs.
    Truth,
}

/// The team's shared knowledge.
#[derive(Clone, Debug)]
pub struct TeamKnowledge {
    pub picture: Picture,
    false_alarm_prob: f64,
    belief: Option<Belief>,
}

impl TeamKnowledge {
    /// The nominal knowledge: the scenario's values taken as exact.
    pub fn new(scenario: &Scenario, map: &Map) -> Self {
        Self {
            picture: Picture::new(map, scenario.prior(), scenario.scan_requirement),
            false_alarm_prob: scenario.false_alarm_prob,
            belief: None,
        }
    }

    /// Knowledge folded through the shipped belief.
    pub fn with_belief(scenario: &Scenario, map: &Map, belief: Belief) -> Self {
        Self {
            picture: belief.picture(map, scenario.scan_requirement),
            false_alarm_prob: scenario.false_alarm_prob,
            belief: Some(belief),
        }
    }

    /// Knowledge for `kind`; `Truth` is built by [`crate::mission`] only (see
    /// [`TeamKnowledge::from_truth`]) and falls back to nominal here.
    pub fn for_policy(kind: &Knowledge, scenario: &Scenario, map: &Map) -> Self {
        match kind {
            Knowledge::Belief { prior, config } => Self::with_belief(
                scenario,
                map,
                Belief::adaptive(scenario, map, prior, *config),
            ),
            Knowledge::Nominal | Knowledge::Truth => Self::new(scenario, map),
        }
    }

    /// The evaluation ceiling: a fixed belief holding the world's real sensor values and the
    /// density its survivors were drawn from.
    pub(crate) fn from_truth(
        scenario: &Scenario,
        map: &Map,
        density: &[f64],
        pd: [f64; 3],
        fa: f64,
    ) -> Self {
        let belief = Belief::fixed(map, density.to_vec(), pd, fa);
        Self::with_belief(scenario, map, belief)
    }

    /// The belief behind the picture, when it is not the nominal rule.
    pub fn belief(&self) -> Option<&Belief> {
        self.belief.as_ref()
    }

    /// The detection probability the team assumes for `agent`'s scans.
    pub fn detection_prob(&self, agent: &AgentState) -> f64 {
        match &self.belief {
            Some(b) => b.pd(agent.kind),
            None => agent.detection_prob(),
        }
    }

    /// Folds a tick's scan events into the picture (the core does the same with reports).
    pub fn absorb(&mut self, events: &[Event], agents: &[AgentState]) {
        for e in events {
            if let Event::Scan {
                agent,
                cell,
                detected,
            } = *e
            {
                match &mut self.belief {
                    Some(belief) => {
                        belief.apply(&mut self.picture, cell, agents[agent].kind, detected);
                    }
                    None => {
                        let pd = agents[agent].detection_prob();
                        self.picture
                            .apply(cell, detected, pd, self.false_alarm_prob);
                    }
                }
            }
        }
        if let Some(belief) = &mut self.belief {
            belief.maybe_refit(&mut self.picture);
        }
    }
}

/// What a policy sees when it decides.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    pub tick: u32,
    pub mission_ticks: u32,
    pub map: &'a Map,
    pub agents: &'a [AgentState],
    pub team: &'a TeamKnowledge,
}
