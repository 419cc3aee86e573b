//! What the team knows: the shared [`Picture`] folded from scan events, plus where agents
//! have stood. Baselines decide from this and the agents' own states only, never from ground
//! truth.
//!
//! Three ways to fold scans ([`Knowledge`]), chosen by the policy:
//! - `Nominal`: [`Picture::apply`] with the scenario's values taken as exact (`greedy`,
//!   `assigned`, `sweep`, `random-walk`: what a planner does that trusts its inputs);
//! - `Belief`: the shipped belief ([`xface_protocol::picture::belief`]: calibrated sensor, learned
//!   prior), what the core and the agents run (`adaptive`, `ddqn:`);
//! - `Truth`: a fixed belief built from the world's truth, the ceiling for model mismatch
//!   (`greedy-truth`, evaluation only). Only [`crate::episode`] can build it, from the world
//!   it runs; the policy itself still sees nothing but the picture.
//! - `Revealed`: the same, but each part of the placement (a hotspot, the rubble zone) is
//!   told only once a survivor of it is detected, its survivors spread uniformly until then
//!   (`greedy-revealed`, evaluation only): the ceiling of any learner that learns the
//!   placement from finds, as it learns a hotspot's exact centre and width from one find.

use std::sync::Arc;

use xface_protocol::picture::belief::{Belief, BeliefConfig, PriorModel};
use xface_protocol::picture::grid::Cell;
use xface_protocol::picture::map::Map;
use xface_protocol::picture::{Picture, ScanEffect};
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
    /// Evaluation only: see the module docs.
    Revealed,
}

impl Knowledge {
    /// Whether the world's truth is read for this knowledge (by [`crate::episode`] only).
    pub fn reads_truth(&self) -> bool {
        matches!(self, Knowledge::Truth | Knowledge::Revealed)
    }
}

/// The team's shared knowledge.
#[derive(Clone, Debug)]
pub struct TeamKnowledge {
    pub picture: Picture,
    false_alarm_prob: f64,
    belief: Option<Belief>,
    reveal: Option<Reveal>,
    /// The cells the last [`TeamKnowledge::absorb`] confirmed, with the agent whose scan did.
    confirmed_now: Vec<(usize, Cell)>,
}

/// `Knowledge::Revealed`'s view of the truth: the placement's parts, told one by one.
#[derive(Clone, Debug)]
pub(crate) struct Reveal {
    /// Per part, expected survivors per cell.
    pub parts: Vec<Vec<f64>>,
    /// Per cell, the part of the survivor there.
    pub part_of: Vec<Option<u32>>,
    pub told: Vec<bool>,
}

impl Reveal {
    /// The prior as of now: the told parts, plus the untold parts' survivors spread evenly
    /// over the free cells, as the nominal prior spreads them.
    fn prior(&self, free: &[bool]) -> Vec<f64> {
        let untold: f64 = self
            .parts
            .iter()
            .zip(&self.told)
            .filter(|&(_, &t)| !t)
            .map(|(p, _)| p.iter().sum::<f64>())
            .sum();
        let even = untold / free.iter().filter(|&&f| f).count().max(1) as f64;
        let mut prior: Vec<f64> = free.iter().map(|&f| if f { even } else { 0.0 }).collect();
        for (part, _) in self.parts.iter().zip(&self.told).filter(|&(_, &t)| t) {
            for (o, p) in prior.iter_mut().zip(part) {
                *o += p;
            }
        }
        prior
    }

    /// Tells the part of the survivor at `cell` (none: an empty cell); `true` when it was not
    /// told before.
    fn tell(&mut self, cell: usize) -> bool {
        let Some(j) = self.part_of.get(cell).copied().flatten() else {
            return false;
        };
        match self.told.get_mut(j as usize) {
            Some(t) if !*t => {
                *t = true;
                true
            }
            _ => false,
        }
    }
}

impl TeamKnowledge {
    /// The nominal knowledge: the scenario's values taken as exact.
    pub fn new(scenario: &Scenario, map: &Map) -> Self {
        Self {
            picture: Picture::new(map, scenario.prior(), scenario.confirm_rule()),
            false_alarm_prob: scenario.false_alarm_prob,
            belief: None,
            reveal: None,
            confirmed_now: Vec::new(),
        }
    }

    /// Knowledge folded through the shipped belief.
    pub fn with_belief(scenario: &Scenario, map: &Map, belief: Belief) -> Self {
        Self {
            picture: belief.picture(map, scenario.confirm_rule()),
            false_alarm_prob: scenario.false_alarm_prob,
            belief: Some(belief),
            reveal: None,
            confirmed_now: Vec::new(),
        }
    }

    /// Knowledge for `kind`; `Truth` is built by [`crate::episode`] only (see
    /// `TeamKnowledge::from_truth`) and falls back to nominal here.
    pub fn for_policy(kind: &Knowledge, scenario: &Scenario, map: &Map) -> Self {
        match kind {
            Knowledge::Belief { prior, config } => Self::with_belief(
                scenario,
                map,
                Belief::adaptive(scenario, map, prior, *config),
            ),
            Knowledge::Nominal | Knowledge::Truth | Knowledge::Revealed => Self::new(scenario, map),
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

    /// The find-driven ceiling: like [`TeamKnowledge::from_truth`], with the parts of the
    /// placement told as their survivors are detected (see [`Knowledge::Revealed`]).
    pub(crate) fn from_revealed(
        scenario: &Scenario,
        map: &Map,
        reveal: Reveal,
        pd: [f64; 3],
        fa: f64,
    ) -> Self {
        let free: Vec<bool> = map.obstacles.iter().map(|&o| !o).collect();
        let mut team = Self::from_truth(scenario, map, &reveal.prior(&free), pd, fa);
        team.reveal = Some(reveal);
        team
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

    /// The cells the last [`TeamKnowledge::absorb`] confirmed, each with the agent whose scan
    /// completed it: the team's decisions, which the mission hands to the world
    /// ([`crate::World::confirm`]) to be counted true or false.
    pub fn confirmed_now(&self) -> &[(usize, Cell)] {
        &self.confirmed_now
    }

    /// Folds a tick's scan events into the picture (the core does the same with reports).
    pub fn absorb(&mut self, events: &[Event], agents: &[AgentState]) {
        let mut told = false;
        self.confirmed_now.clear();
        for e in events {
            if let Event::Scan {
                agent,
                cell,
                detected,
            } = *e
            {
                let effect = match &mut self.belief {
                    Some(belief) => {
                        let effect =
                            belief.apply(&mut self.picture, cell, agents[agent].kind, detected);
                        // A detection of a survivor, not only its confirmation: a learner may
                        // act on a pending find, so the ceiling does too.
                        if detected && let Some(r) = &mut self.reveal {
                            told |= r.tell(self.picture.dims.index(cell));
                        }
                        effect
                    }
                    None => {
                        let pd = agents[agent].detection_prob();
                        self.picture
                            .apply(cell, detected, pd, self.false_alarm_prob)
                    }
                };
                if effect == ScanEffect::Confirmed {
                    self.confirmed_now.push((agent, cell));
                }
            }
        }
        if let Some(belief) = &mut self.belief {
            if told && let Some(r) = &self.reveal {
                belief.set_prior(&mut self.picture, &r.prior(belief.free()));
            }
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
