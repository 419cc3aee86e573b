//! The learned search policy for evaluation: a dueling Q-network choosing, per agent, the
//! best valid action on the shared observation encoding. Every agent of the team runs the
//! same global model, as after a federated round.

use std::path::Path;
use std::sync::Arc;

use thiserror::Error;
use xface_protocol::model::QuantModel;
use xface_protocol::model::params::{DuelingSpec, ParamSet};
use xface_protocol::picture::belief::{BeliefConfig, PriorModel};
use xface_protocol::picture::grid::Action;
use xface_scenarios::knowledge::{Knowledge, Observation};
use xface_scenarios::policy::{MissionStart, Policy};

use super::brain::{Brain, masked_argmax};
use super::observation::{CHANNELS, ObsConfig, SCALARS};
use crate::learner::DuelingNet;
use crate::learner::dqn::params_into;

/// Why a model could not become a policy.
#[derive(Debug, Error)]
pub enum ModelLoadError {
    #[error("{file}: cannot read")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {reason}")]
    Invalid { file: String, reason: String },
}

/// The observation window a network with `input` inputs was built for.
pub fn window_for_input(input: u32) -> Option<ObsConfig> {
    let cells = (input as usize).checked_sub(SCALARS)?;
    if cells % CHANNELS != 0 {
        return None;
    }
    let side = (cells / CHANNELS).isqrt();
    (side * side * CHANNELS == cells && side % 2 == 1 && side <= 99).then_some(ObsConfig {
        window: side as u16,
    })
}

/// Builds a network from a parameter set of a dueling architecture.
pub fn net_from_params(params: &ParamSet) -> Result<(DuelingNet, ObsConfig), String> {
    let spec = DuelingSpec::from_architecture(&params.arch)
        .ok_or("not a dueling Q-network architecture")?;
    if spec.actions as usize != Action::COUNT {
        return Err(format!(
            "the network has {} actions, the search has {}",
            spec.actions,
            Action::COUNT
        ));
    }
    let obs = window_for_input(spec.input).ok_or_else(|| {
        format!(
            "input of {} values fits no observation window ({CHANNELS} channels, {SCALARS} scalars)",
            spec.input
        )
    })?;
    let mut rng = xface_protocol::seed::rng(0, xface_protocol::seed::Stream::Learner);
    let mut net = DuelingNet::new(&spec, &mut rng).map_err(|e| e.to_string())?;
    params_into(&mut net, params).map_err(|e| e.to_string())?;
    Ok((net, obs))
}

/// A trained model playing every agent of the team, on the shipped belief.
#[derive(Clone, Debug)]
pub struct DdqnPolicy {
    name: String,
    knowledge: Knowledge,
    net: DuelingNet,
    config: ObsConfig,
    brain: Option<Brain>,
    obs_buf: Vec<f32>,
}

impl DdqnPolicy {
    pub fn new(name: String, net: DuelingNet, config: ObsConfig) -> Self {
        Self {
            obs_buf: vec![0.0; config.input_len()],
            knowledge: Knowledge::Belief {
                prior: Arc::new(PriorModel::default()),
                config: BeliefConfig::default(),
            },
            name,
            net,
            config,
            brain: None,
        }
    }

    /// The same model on the belief with survivor prior `prior` and tunables `config`.
    pub fn with_belief(mut self, prior: Arc<PriorModel>, config: BeliefConfig) -> Self {
        self.knowledge = Knowledge::Belief { prior, config };
        self
    }

    /// Loads a `.xfm` model file.
    pub fn load(path: &Path) -> Result<Self, ModelLoadError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ModelLoadError::Io {
            file: file.clone(),
            source,
        })?;
        Self::from_bytes(&bytes, &file)
    }

    /// A model from the bytes of a `.xfm` file, named `ddqn:{file}`.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<Self, ModelLoadError> {
        let invalid = |reason: String| ModelLoadError::Invalid {
            file: file.to_owned(),
            reason,
        };
        let model = QuantModel::from_bytes(bytes, None).map_err(|e| invalid(e.to_string()))?;
        let params = model.dequantize().map_err(|e| invalid(e.to_string()))?;
        let (net, config) = net_from_params(&params).map_err(invalid)?;
        Ok(Self::new(format!("ddqn:{file}"), net, config))
    }
}

impl Policy for DdqnPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        self.brain = Some(Brain::new(self.config, m));
    }

    fn knowledge(&self) -> Knowledge {
        self.knowledge.clone()
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        let Some(brain) = self.brain.as_mut() else {
            return;
        };
        if !obs.agents.iter().any(|a| a.needs_action()) {
            return;
        }
        brain.prepare(obs);
        for (i, action) in actions.iter_mut().enumerate().take(obs.agents.len()) {
            if !obs.agents[i].needs_action() {
                continue;
            }
            brain.observe(obs, i, &mut self.obs_buf);
            let mask = Brain::valid_actions(obs, i);
            *action = match self.net.forward_one(&self.obs_buf) {
                Ok(q) => Action::ALL[masked_argmax(q, &mask)],
                Err(_) => Action::Scan,
            };
        }
    }

    fn absorb(&mut self, events: &[xface_scenarios::world::Event]) {
        if let Some(b) = self.brain.as_mut() {
            b.absorb(events);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_recovered_from_input_sizes() {
        for w in [3u16, 5, 9, 11] {
            let cfg = ObsConfig { window: w };
            assert_eq!(window_for_input(cfg.input_len() as u32), Some(cfg));
        }
        assert_eq!(window_for_input(100), None);
        assert_eq!(window_for_input(3), None);
    }
}
