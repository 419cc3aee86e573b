//! Federated training of the survivor prior (`xface-train prior`).
//!
//! Each round, every site (a team with its own core, in simulation) flies missions with the
//! shipped system (`adaptive`: the belief on the current global prior, greedy planning in the
//! core's sectors) on training scenarios whose truth varies widely. It labels what a team
//! really learns by the end of a mission, never the truth: confirmed cells are survivors
//! (label 1), cells scanned at least twice whose posterior fell below a quarter of their prior
//! are empty (label 0), everything else is unlabelled. It fits the prior's weights on its own
//! labels (damped Newton steps, pulled towards the global model), then uploads them as a real
//! upload envelope with an AASQ-quantized model inside. The rounds' uploads are decoded and
//! merged with Eq. 3 and reliability weights (`protocol::aggregate`), exactly as the core
//! merges policy uploads, and the merged model starts the next round.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;
use thiserror::Error;
use xface_protocol::model::aggregate::{
    self, ReliabilityConfig, ReliabilityInputs, Rule, Upload, ValidationConfig,
};
use xface_protocol::model::envelope::{UploadEnvelope, idempotency_key};
use xface_protocol::picture::belief::{
    BeliefConfig, FEATURES, PriorData, PriorModel, accumulate_prior_step, newton_update,
};
use xface_protocol::scenario::ScenarioError;
use xface_protocol::seed;
use xface_scenarios::episode::play;
use xface_scenarios::policy::Greedy;
use xface_scenarios::truth::WorldFile;
use xface_scenarios::world::World;

/// Settings of `xface-train prior`.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorTrainConfig {
    pub scenarios: Vec<PathBuf>,
    pub sites: usize,
    pub rounds: usize,
    /// Missions per site and round.
    pub missions: usize,
    pub seed: u64,
    /// Newton steps of a site's local fit.
    pub local_steps: usize,
    /// Pull of a site's fit towards the global model.
    pub pull: f64,
}

impl Default for PriorTrainConfig {
    fn default() -> Self {
        Self {
            scenarios: Vec::new(),
            sites: 4,
            rounds: 5,
            missions: 6,
            seed: 1,
            local_steps: 6,
            pull: 0.5,
        }
    }
}

#[derive(Debug, Error)]
pub enum PriorTrainError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("mission {mission}: {reason}")]
    Mission { mission: String, reason: String },
    #[error("encoding: {0}")]
    Encode(String),
    #[error("no scenario given")]
    NoScenarios,
}

/// One round's figures.
#[derive(Clone, Debug, Serialize)]
pub struct RoundRecord {
    pub round: usize,
    /// Mean per-label log-likelihood of the sites' data under the merged model.
    pub log_likelihood: f64,
    pub labelled_cells: usize,
    pub survivors_labelled: usize,
    pub upload_bytes: usize,
    pub weights: Vec<f64>,
}

pub struct PriorTrainOutput {
    pub model: PriorModel,
    pub model_bytes: Vec<u8>,
    pub rounds: Vec<RoundRecord>,
    pub wall_s: f64,
}

/// One mission's labelled data.
struct MissionLabels {
    features: Vec<[f32; FEATURES]>,
    free: Vec<bool>,
    expected: f64,
    labels: Vec<(f64, f64)>,
}

impl MissionLabels {
    fn data(&self) -> PriorData<'_> {
        PriorData {
            features: &self.features,
            free: &self.free,
            expected: self.expected,
            labels: &self.labels,
            offset: &[],
        }
    }
}

/// Flies one mission with the shipped system on `prior` and labels its end state.
fn fly(file: &WorldFile, seed: u64, prior: &Arc<PriorModel>) -> Result<MissionLabels, String> {
    let (scenario, truth) = file.resolve_seeded(seed);
    let mut world = World::with_truth(scenario, truth, seed).map_err(|e| e.to_string())?;
    let mut policy = Greedy::adaptive(prior.clone(), BeliefConfig::default());
    let team = play(&mut world, seed, &mut policy, u32::MAX);
    let belief = team.belief().ok_or("the adaptive policy has no belief")?;
    let pic = &team.picture;
    let labels = (0..pic.dims.cells())
        .map(|i| {
            if pic.obstacles[i] {
                (0.0, 0.0)
            } else if pic.confirmed[i] {
                (1.0, 1.0)
            } else if pic.scans[i] >= 2 && pic.heat[i] < 0.25 * belief.prior()[i] {
                (0.0, 1.0)
            } else {
                (0.0, 0.0)
            }
        })
        .collect();
    Ok(MissionLabels {
        features: belief.features().to_vec(),
        free: belief.free().to_vec(),
        expected: belief.expected(),
        labels,
    })
}

/// The `.xfm` bytes of a prior model (AASQ).
fn encode(model: &PriorModel) -> Result<Vec<u8>, PriorTrainError> {
    let encode_err = |e: String| PriorTrainError::Encode(e);
    let q = model
        .to_model("xface-train prior")
        .map_err(|e| encode_err(e.to_string()))?;
    q.to_bytes().map_err(|e| encode_err(e.to_string()))
}

/// Fits weights on `data`, starting from and pulled towards `global`.
fn fit(
    data: &[MissionLabels],
    global: &[f64; FEATURES],
    steps: usize,
    pull: f64,
) -> [f64; FEATURES] {
    let mut w = *global;
    let mut pi = Vec::new();
    for _ in 0..steps {
        let mut grad = [0.0; FEATURES];
        let mut fisher = [0.0; FEATURES * FEATURES];
        for m in data {
            accumulate_prior_step(&m.data(), &w, &mut pi, &mut grad, &mut fisher);
        }
        w = newton_update(&w, global, &grad, &fisher, pull, 1.0);
    }
    w
}

fn log_likelihood(data: &[MissionLabels], w: &[f64; FEATURES]) -> (f64, usize) {
    let mut pi = Vec::new();
    let mut ll = 0.0;
    let mut n = 0;
    for m in data {
        let mut g = [0.0; FEATURES];
        let mut f = [0.0; FEATURES * FEATURES];
        ll += accumulate_prior_step(&m.data(), w, &mut pi, &mut g, &mut f);
        n += m.labels.iter().filter(|(_, wt)| *wt > 0.0).count();
    }
    (if n > 0 { ll / n as f64 } else { 0.0 }, n)
}

/// Runs federated prior training; `on_round` is told after each round.
pub fn train_prior(
    cfg: &PriorTrainConfig,
    mut on_round: impl FnMut(&RoundRecord),
) -> Result<PriorTrainOutput, PriorTrainError> {
    if cfg.scenarios.is_empty() {
        return Err(PriorTrainError::NoScenarios);
    }
    let started = Instant::now();
    let files: Vec<WorldFile> = cfg
        .scenarios
        .iter()
        .map(WorldFile::load)
        .collect::<Result<_, _>>()?;
    let mut global = PriorModel::default();
    let mut rounds = Vec::new();
    for round in 0..cfg.rounds {
        let shared = Arc::new(global.clone());
        // Each site's missions, in parallel; results depend on seeds only.
        let jobs: Vec<(usize, usize)> = (0..cfg.sites)
            .flat_map(|s| (0..cfg.missions).map(move |m| (s, m)))
            .collect();
        let flown: Vec<(usize, MissionLabels)> = jobs
            .par_iter()
            .map(|&(site, m)| {
                let k = (round * cfg.sites + site) * cfg.missions + m;
                let file = &files[k % files.len()];
                let seed = seed::derive(cfg.seed, k as u64);
                fly(file, seed, &shared)
                    .map(|l| (site, l))
                    .map_err(|reason| PriorTrainError::Mission {
                        mission: format!("{} (seed {seed})", file.scenario.name),
                        reason,
                    })
            })
            .collect::<Result<_, _>>()?;
        let mut by_site: Vec<Vec<MissionLabels>> = (0..cfg.sites).map(|_| Vec::new()).collect();
        for (site, l) in flown {
            by_site[site].push(l);
        }
        // Local fits, uploaded as the agents upload their policies.
        let mut decoded = Vec::with_capacity(cfg.sites);
        let mut inputs = Vec::with_capacity(cfg.sites);
        let mut upload_bytes = 0;
        for (site, data) in by_site.iter().enumerate() {
            let local = PriorModel {
                weights: fit(data, &global.weights, cfg.local_steps, cfg.pull),
                version: global.version,
            };
            let model = encode(&local)?;
            let (ll, _) = log_likelihood(data, &local.weights);
            let reliability = ReliabilityInputs {
                comm_success_rate: 1.0,
                battery: 1.0,
                // Better-explained data weighs more (min-max normalised across sites).
                recent_return: ll as f32,
            };
            let envelope = UploadEnvelope {
                agent_id: site as u32,
                round: round as u64,
                base_model_version: global.version,
                steps_since_sync: data.len() as u64,
                reliability,
                idempotency_key: idempotency_key(site as u32, round as u64, global.version),
                model,
            };
            let bytes = envelope
                .to_bytes()
                .map_err(|e| PriorTrainError::Encode(e.to_string()))?;
            upload_bytes += bytes.len();
            let back = UploadEnvelope::from_bytes(&bytes)
                .and_then(|e| e.decode_model(Some(&PriorModel::architecture())))
                .and_then(|m| m.dequantize())
                .map_err(|e| PriorTrainError::Encode(e.to_string()))?;
            decoded.push(back);
            inputs.push(reliability);
        }
        let weights = aggregate::reliability_weights(&inputs, &ReliabilityConfig::default());
        let uploads: Vec<Upload<'_>> = decoded
            .iter()
            .zip(&weights)
            .enumerate()
            .map(|(i, (p, &w))| Upload {
                agent_id: i as u32,
                params: p,
                weight: w,
            })
            .collect();
        let merged = aggregate::aggregate(
            &global.to_params(),
            &uploads,
            Rule::WeightedMean,
            &ValidationConfig {
                max_update_ratio: f64::INFINITY,
                ..ValidationConfig::default()
            },
        );
        global = PriorModel::from_params(&merged.params, global.version + 1)
            .map_err(|e| PriorTrainError::Encode(e.to_string()))?;
        let all: Vec<MissionLabels> = by_site.into_iter().flatten().collect();
        let (ll, labelled) = log_likelihood(&all, &global.weights);
        let survivors_labelled = all
            .iter()
            .map(|m| {
                m.labels
                    .iter()
                    .filter(|(r, w)| *w > 0.0 && *r > 0.5)
                    .count()
            })
            .sum();
        let rec = RoundRecord {
            round,
            log_likelihood: ll,
            labelled_cells: labelled,
            survivors_labelled,
            upload_bytes,
            weights: global.weights.to_vec(),
        };
        on_round(&rec);
        rounds.push(rec);
    }
    let model_bytes = encode(&global)?;
    Ok(PriorTrainOutput {
        model: global,
        model_bytes,
        rounds,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
