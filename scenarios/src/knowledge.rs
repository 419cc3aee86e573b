//! What the team knows: the shared [`Picture`] folded from scan events, plus where agents
//! have stood. Baselines decide from this and the agents' own states only, never from ground
//! truth.

use xface_protocol::map::Map;
use xface_protocol::picture::Picture;
use xface_protocol::scenario::Scenario;

use crate::world::{AgentState, Event};

/// The team's shared knowledge.
#[derive(Clone, Debug)]
pub struct TeamKnowledge {
    pub picture: Picture,
    false_alarm_prob: f64,
}

impl TeamKnowledge {
    pub fn new(scenario: &Scenario, map: &Map) -> Self {
        Self {
            picture: Picture::new(map, scenario.prior(), scenario.scan_requirement),
            false_alarm_prob: scenario.false_alarm_prob,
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
                let pd = agents[agent].detection_prob();
                self.picture
                    .apply(cell, detected, pd, self.false_alarm_prob);
            }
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
