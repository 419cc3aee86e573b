//! One learning agent among companions that a baseline drives: Gymnasium's single-agent form.

use std::sync::Arc;

use xface_protocol::picture::grid::Action;

use super::search::{EnvConfig, EnvError, SearchEnv, StepEnd};
use crate::policy::Policy;
use crate::truth::WorldFile;

/// Agent 0 learns; the `companions` policy decides for the others on the same team picture.
///
/// A step is one decision of the learner: the world runs tick by tick (companions acting)
/// until the learner can decide again or the episode ends, and the reward is the learner's sum
/// over those ticks (a scan keeps it busy for several).
pub struct SoloEnv {
    env: SearchEnv,
    companions: Box<dyn Policy>,
    planned: Vec<Action>,
    rewards: Vec<f32>,
}

impl SoloEnv {
    /// The learner is agent 0 of `file`'s scenario.
    pub fn new(
        file: Arc<WorldFile>,
        label: &str,
        config: EnvConfig,
        seed: u64,
        companions: Box<dyn Policy>,
    ) -> Result<Self, EnvError> {
        let env = SearchEnv::new(file, label, config, seed)?;
        let n = env.n_agents();
        let mut solo = Self {
            env,
            companions,
            planned: vec![Action::Scan; n],
            rewards: vec![0.0; n],
        };
        solo.companions.start(&solo.env.mission_start());
        Ok(solo)
    }

    /// A new episode ([`SearchEnv::reset`]); the companions start it afresh.
    pub fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        self.env.reset(seed)?;
        self.companions.start(&self.env.mission_start());
        Ok(())
    }

    /// The learner takes `action`; returns its reward until its next decision.
    pub fn step(&mut self, action: u8) -> Result<(f32, StepEnd), EnvError> {
        let learner = Action::from_index(usize::from(action)).ok_or(EnvError::Action {
            agent: 0,
            value: i64::from(action),
        })?;
        let mut total = 0.0;
        loop {
            self.companions
                .decide(&self.env.observation(), &mut self.planned);
            self.env.actions.copy_from_slice(&self.planned);
            self.env.actions[0] = learner;
            let end = self.env.step_checked(&mut self.rewards);
            total += self.rewards[0];
            self.companions.absorb(self.env.events());
            if end.done() || self.env.agents()[0].needs_action() {
                return Ok((total, end));
            }
        }
    }

    /// The learner's observation.
    pub fn write_observation(&self, out: &mut [f32]) {
        self.env.write_observation(0, out);
    }

    /// The learner's action mask.
    pub fn write_mask(&self, out: &mut [i8]) {
        self.env.write_mask(0, out);
    }

    pub fn env(&self) -> &SearchEnv {
        &self.env
    }
}
