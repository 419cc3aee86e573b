//! The federated multi-grid training loop.
//!
//! Per episode: draw a scenario (files cycled, ranges drawn from the episode seed), build the
//! world, let every agent act through its own learner (teacher-guided exploration, masked
//! epsilon-greedy), store one transition per decision (its reward covers every tick until
//! the agent's next decision), update every `train_every` decisions, and every `sync_every`
//! team steps run a federated round: quantized uploads over a lossy link, validated
//! reliability-weighted aggregation, quantized downloads.

use std::path::Path;
use std::time::Instant;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use thiserror::Error;
use xface_protocol::model::aasq::{self, AasqConfig, LayerActivityWindow};
use xface_protocol::model::aggregate::{
    self, ReliabilityConfig, ReliabilityInputs, Rule, Upload, ValidationConfig,
};
use xface_protocol::model::params::{DuelingSpec, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel};
use xface_protocol::picture::belief::{Belief, BeliefConfig};
use xface_protocol::picture::grid::Action;
use xface_protocol::seed::{self, Stream};
use xface_scenarios::episode::metrics_of;
use xface_scenarios::knowledge::{Observation, TeamKnowledge};
use xface_scenarios::policy::MissionStart;
use xface_scenarios::truth::WorldFile;
use xface_scenarios::world::{Event, World};

use super::config::{Aggregation, Mode, Scheme, TrainConfig, linear};
use xface_agent::learner::dqn::Imitation;
use xface_agent::learner::{Dqn, DqnConfig, EpsilonSchedule, TargetUpdate};
use xface_agent::search::brain::{Brain, masked_argmax, push_activity, random_valid};
use xface_agent::search::observation::ObsConfig;
use xface_agent::search::reward::Outcome;

/// A training failure.
#[derive(Debug, Error)]
pub enum TrainError {
    #[error("{0}")]
    Scenario(#[from] xface_protocol::scenario::ScenarioError),
    #[error("episode {episode}: {reason}")]
    World { episode: u32, reason: String },
    #[error("learner: {0}")]
    Learner(#[from] xface_agent::learner::LearnerError),
    #[error("quantization: {0}")]
    Quant(String),
    #[error("{0}")]
    Prior(String),
}

/// One row of `updates.csv`.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct UpdateRecord {
    pub step: u64,
    pub loss: f32,
    pub td_error: f32,
    pub grad_norm: f32,
    pub epsilon: f32,
}

/// One row of `episodes.csv`.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeRecord {
    pub episode: u32,
    pub scenario: String,
    pub agents: usize,
    pub survivors_found: u32,
    pub survivors_total: u32,
    pub coverage: f64,
    pub audc: f64,
    pub audc_2h: f64,
    /// Mean over agents of the summed reward.
    pub ret: f64,
    pub rounds: u64,
}

/// What a training run produced.
#[derive(Clone, Debug)]
pub struct TrainOutput {
    pub model: QuantModel,
    pub model_bytes: Vec<u8>,
    pub updates: Vec<UpdateRecord>,
    pub episodes: Vec<EpisodeRecord>,
    pub rounds: u64,
    pub merged_rounds: u64,
    pub uploads_lost: u64,
    pub downloads_lost: u64,
    pub upload_bytes: u64,
    pub wall_s: f64,
}

/// The network of a configuration.
pub fn spec_of(cfg: &TrainConfig) -> DuelingSpec {
    DuelingSpec {
        input: ObsConfig { window: cfg.window }.input_len() as u32,
        trunk: cfg.trunk.clone(),
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: Action::COUNT as u32,
    }
}

struct Member {
    dqn: Dqn,
    activity: LayerActivityWindow,
    uploads_tried: u32,
    uploads_ok: u32,
    round_return: f64,
    round_decisions: u32,
}

/// A decision awaiting its outcome.
#[derive(Clone, Debug)]
struct Pending {
    state: Vec<f32>,
    action: usize,
    expert: usize,
    outcome: Outcome,
    start_tick: u32,
    start_battery: f64,
    start_pos: xface_protocol::picture::grid::Cell,
    open: bool,
}

/// Runs training; `on_episode` is told after each episode (progress display).
pub fn train(
    cfg: &TrainConfig,
    mut on_episode: impl FnMut(&EpisodeRecord),
) -> Result<TrainOutput, TrainError> {
    let started = Instant::now();
    let files: Vec<WorldFile> = cfg
        .scenarios
        .iter()
        .map(WorldFile::load)
        .collect::<Result<_, _>>()?;
    // Learning reads the belief the live agent will read: calibrated sensor, shipped prior.
    let prior = xface_agent::shipped_prior::from_flag(cfg.prior.as_deref())
        .map_err(|e| TrainError::Prior(e.to_string()))?;
    let spec = spec_of(cfg);
    let obs_cfg = ObsConfig { window: cfg.window };
    let n_learners = if cfg.mode == Mode::Centralised {
        1
    } else {
        cfg.max_agents
    };
    let mut members: Vec<Member> = (0..n_learners)
        .map(|k| {
            let mut dc = DqnConfig::new(spec.clone());
            dc.lr = cfg.lr;
            dc.gamma = cfg.gamma;
            dc.batch_size = cfg.batch_size;
            dc.replay_capacity = cfg.replay_capacity;
            dc.target_update = TargetUpdate::Hard {
                every: cfg.target_every,
            };
            // Exploration is driven here (teacher + masked epsilon), not by the learner.
            dc.epsilon = EpsilonSchedule::Constant { eps: 0.0 };
            dc.learning_starts = cfg.batch_size * 4;
            dc.seed = seed::derive(cfg.seed, 1000 + k as u64);
            dc.imitation = Imitation {
                margin: cfg.imitation_margin,
                weight: cfg.imitation_start,
            };
            Ok(Member {
                dqn: Dqn::new(dc)?,
                activity: LayerActivityWindow::for_dueling(&spec, 512)
                    .map_err(|e| TrainError::Quant(e.to_string()))?,
                uploads_tried: 0,
                uploads_ok: 0,
                round_return: 0.0,
                round_decisions: 0,
            })
        })
        .collect::<Result<_, TrainError>>()?;
    // Every learner starts from the same initial global model, as the core hands it out.
    let mut global = members[0].dqn.export_params();
    for m in members.iter_mut().skip(1) {
        m.dqn.import_params(&global)?;
    }
    let mut link = seed::rng(cfg.seed, Stream::Link);
    let mut explore = seed::rng(cfg.seed, Stream::Learner);
    let mut out = TrainOutput {
        model: QuantModel::f32(&global, ModelMeta::default())
            .map_err(|e| TrainError::Quant(e.to_string()))?,
        model_bytes: Vec::new(),
        updates: Vec::new(),
        episodes: Vec::new(),
        rounds: 0,
        merged_rounds: 0,
        uploads_lost: 0,
        downloads_lost: 0,
        upload_bytes: 0,
        wall_s: 0.0,
    };
    let mut global_version = 0u64;
    let mut total_updates = 0u64;
    let mut team_steps_since_sync = 0u64;
    let mut state = vec![0.0f32; obs_cfg.input_len()];
    for episode in 0..cfg.episodes {
        let ep_seed = seed::derive(cfg.seed, u64::from(episode));
        let file = &files[episode as usize % files.len()];
        let (scenario, truth) = file.resolve_seeded(ep_seed);
        let mut world =
            World::with_truth(scenario, truth, ep_seed).map_err(|e| TrainError::World {
                episode,
                reason: e.to_string(),
            })?;
        let n_agents = world.agents().len().min(cfg.max_agents);
        let belief = Belief::adaptive(
            world.scenario(),
            world.map(),
            &prior,
            BeliefConfig::default(),
        );
        let mut team = TeamKnowledge::with_belief(world.scenario(), world.map(), belief);
        let mut brain = Brain::new(
            obs_cfg,
            &MissionStart {
                scenario: world.scenario(),
                map: world.map(),
                seed: ep_seed,
            },
        );
        let teacher_p = linear(
            cfg.teacher_start,
            cfg.teacher_end,
            cfg.teacher_episodes,
            episode,
        );
        let eps = linear(
            cfg.epsilon_start,
            cfg.epsilon_end,
            cfg.epsilon_episodes,
            episode,
        );
        let imitation = linear(
            f64::from(cfg.imitation_start),
            f64::from(cfg.imitation_end),
            cfg.imitation_episodes,
            episode,
        ) as f32;
        for m in &mut members {
            m.dqn.set_imitation_weight(imitation);
        }
        let mut pending: Vec<Pending> = (0..world.agents().len())
            .map(|_| Pending {
                state: vec![0.0; obs_cfg.input_len()],
                action: 0,
                expert: 0,
                outcome: Outcome::default(),
                start_tick: 0,
                start_battery: 1.0,
                start_pos: world.map().base,
                open: false,
            })
            .collect();
        let mut returns = vec![0.0f64; world.agents().len()];
        let mut decisions = vec![0u32; world.agents().len()];
        let mut actions = vec![Action::Scan; world.agents().len()];
        let mut rounds_this_episode = 0;
        // An episode ends once every survivor is found (evaluation plays on; training has
        // nothing left to learn from the detection curve).
        while !world.done() && !world.settled() && !world.all_found() {
            let obs = Observation {
                tick: world.tick(),
                mission_ticks: world.mission_ticks(),
                map: world.map(),
                agents: world.agents(),
                team: &team,
            };
            if obs.agents.iter().any(|a| a.needs_action()) {
                brain.prepare(&obs);
            }
            for i in 0..world.agents().len() {
                let a = &world.agents()[i];
                if !a.needs_action() {
                    continue;
                }
                let learner = if cfg.mode == Mode::Centralised { 0 } else { i };
                if i >= n_agents {
                    // More agents than learners: they follow the teacher.
                    actions[i] = brain.teacher_action(&obs, i);
                    continue;
                }
                brain.observe(&obs, i, &mut state);
                let member = &mut members[learner];
                // Close the previous decision of this agent: its outcome is complete now.
                let p = &mut pending[i];
                if p.open {
                    p.outcome.ticks = obs.tick - p.start_tick;
                    p.outcome.battery_used = (p.start_battery - a.battery) as f32;
                    let r = cfg.reward.reward(&p.outcome);
                    returns[i] += f64::from(r);
                    member.round_return += f64::from(r);
                    member.round_decisions += 1;
                    member
                        .dqn
                        .push_demo(&p.state, p.action, r, &state, false, p.expert)?;
                }
                let mask = Brain::valid_actions(&obs, i);
                let q = member.dqn.q_values(&state)?;
                let greedy = masked_argmax(q, &mask);
                push_activity(&mut member.activity, member.dqn.online());
                let teacher = brain.teacher_action(&obs, i).index();
                let u: f64 = explore.random();
                let action = if u < teacher_p {
                    teacher
                } else if u < teacher_p + (1.0 - teacher_p) * eps {
                    random_valid(&mut explore, &mask)
                } else {
                    greedy
                };
                let act = Action::ALL[action];
                let mut outcome = Outcome::default();
                if act == Action::Scan {
                    let (expected, revisited) =
                        brain.scan_prospects(&obs, i, team.detection_prob(&obs.agents[i]));
                    outcome.expected_detections = expected;
                    outcome.revisited_share = revisited;
                }
                *p = Pending {
                    state: std::mem::take(&mut p.state),
                    action,
                    expert: teacher,
                    outcome,
                    start_tick: obs.tick,
                    start_battery: a.battery,
                    start_pos: a.pos,
                    open: true,
                };
                p.state.copy_from_slice(&state);
                actions[i] = act;
                decisions[i] += 1;
                team_steps_since_sync += 1;
                if decisions[i] % cfg.train_every == 0
                    && let Some(st) = member.dqn.update()
                {
                    total_updates += 1;
                    if total_updates % 25 == 0 {
                        out.updates.push(UpdateRecord {
                            step: total_updates,
                            loss: st.loss,
                            td_error: st.td_abs_mean,
                            grad_norm: st.grad_norm,
                            epsilon: eps as f32,
                        });
                    }
                }
            }
            world.step(&actions);
            team.absorb(world.events(), world.agents());
            for &(agent, cell) in team.confirmed_now() {
                world.confirm(agent, cell);
            }
            brain.absorb(world.events());
            credit(
                world.events(),
                &mut pending,
                &team,
                &actions,
                world.agents(),
            );
            if cfg.mode == Mode::Federated && team_steps_since_sync >= cfg.sync_every {
                team_steps_since_sync = 0;
                let battery: Vec<f64> = world.agents().iter().map(|a| a.battery).collect();
                let merged = federated_round(
                    cfg,
                    &mut members[..n_agents],
                    &battery,
                    &mut global,
                    &mut global_version,
                    &mut link,
                    &mut out,
                )?;
                for (k, ok) in merged.iter().enumerate() {
                    if *ok {
                        pending[k].outcome.syncs_ok += 1;
                    }
                }
                rounds_this_episode += 1;
            }
        }
        let m = metrics_of(&world);
        let n = returns.len().max(1) as f64;
        let rec = EpisodeRecord {
            episode,
            scenario: world.scenario().name.clone(),
            agents: world.agents().len(),
            survivors_found: m.survivors_found,
            survivors_total: m.survivors_total,
            coverage: m.coverage,
            audc: m.audc,
            audc_2h: m.audc_2h,
            ret: returns.iter().sum::<f64>() / n,
            rounds: rounds_this_episode,
        };
        on_episode(&rec);
        out.episodes.push(rec);
    }
    // The model written out: the global model (federated), the single learner
    // (centralised) or agent 0's (isolated).
    let final_params = match cfg.mode {
        Mode::Federated => global,
        Mode::Centralised | Mode::Isolated => members[0].dqn.export_params(),
    };
    let sigmas = members[0]
        .activity
        .sigmas()
        .unwrap_or_else(|| aasq::sigmas_from_weights(&final_params));
    let meta = ModelMeta {
        model_version: global_version,
        created_by: format!("xface-train run (seed {})", cfg.seed),
        ..ModelMeta::default()
    };
    out.model = quantize(cfg.scheme, &final_params, &sigmas, meta)?;
    out.model_bytes = out
        .model
        .to_bytes()
        .map_err(|e| TrainError::Quant(e.to_string()))?;
    out.wall_s = started.elapsed().as_secs_f64();
    Ok(out)
}

fn quantize(
    scheme: Scheme,
    params: &ParamSet,
    sigmas: &[(String, f32)],
    meta: ModelMeta,
) -> Result<QuantModel, TrainError> {
    let r = match scheme {
        Scheme::Aasq => aasq::quantize(params, sigmas, &AasqConfig::default(), meta),
        Scheme::Uniform8 => QuantModel::uniform8(params, meta),
        Scheme::F32 => QuantModel::f32(params, meta),
    };
    r.map_err(|e| TrainError::Quant(e.to_string()))
}

/// Credits a tick's events to the agents' open decisions.
fn credit(
    events: &[Event],
    pending: &mut [Pending],
    team: &TeamKnowledge,
    actions: &[Action],
    agents: &[xface_scenarios::AgentState],
) {
    for e in events {
        match *e {
            Event::Scan {
                agent,
                cell,
                detected: true,
            } => {
                let pic = &team.picture;
                // A positive that is still pending, or that just confirmed, is a detection.
                if pic.positives[pic.dims.index(cell)] > 0 || pic.confirmed[pic.dims.index(cell)] {
                    pending[agent].outcome.detections += 1;
                }
            }
            Event::Confirmed { agent, .. } => pending[agent].outcome.confirmations += 1,
            _ => {}
        }
    }
    for (i, p) in pending.iter_mut().enumerate() {
        if p.open && matches!(actions.get(i), Some(Action::Move(_))) && agents[i].pos == p.start_pos
        {
            p.outcome.bumped = true;
        }
    }
}

/// One federated round among `members`; returns, per member, whether its sync succeeded.
fn federated_round(
    cfg: &TrainConfig,
    members: &mut [Member],
    battery: &[f64],
    global: &mut ParamSet,
    version: &mut u64,
    link: &mut ChaCha8Rng,
    out: &mut TrainOutput,
) -> Result<Vec<bool>, TrainError> {
    out.rounds += 1;
    let mut received: Vec<(u32, ParamSet, ReliabilityInputs)> = Vec::new();
    for (k, m) in members.iter_mut().enumerate() {
        m.uploads_tried += 1;
        let params = m.dqn.export_params();
        let sigmas = m
            .activity
            .sigmas()
            .unwrap_or_else(|| aasq::sigmas_from_weights(&params));
        let model = quantize(cfg.scheme, &params, &sigmas, ModelMeta::default())?;
        let bytes = model
            .to_bytes()
            .map_err(|e| TrainError::Quant(e.to_string()))?;
        out.upload_bytes += bytes.len() as u64;
        if link.random_bool(cfg.link_loss) {
            out.uploads_lost += 1;
            continue;
        }
        m.uploads_ok += 1;
        let decoded = QuantModel::from_bytes(&bytes, Some(&global.arch))
            .and_then(|q| q.dequantize())
            .map_err(|e| TrainError::Quant(e.to_string()))?;
        let rel = ReliabilityInputs {
            comm_success_rate: m.uploads_ok as f32 / m.uploads_tried.max(1) as f32,
            battery: battery.get(k).copied().unwrap_or(1.0) as f32,
            recent_return: (m.round_return / f64::from(m.round_decisions.max(1))) as f32,
        };
        m.round_return = 0.0;
        m.round_decisions = 0;
        received.push((k as u32, decoded, rel));
    }
    let inputs: Vec<ReliabilityInputs> = received.iter().map(|r| r.2).collect();
    let weights = match cfg.aggregation {
        Aggregation::Reliability => {
            aggregate::reliability_weights(&inputs, &ReliabilityConfig::default())
        }
        Aggregation::Fedavg => vec![1.0; inputs.len()],
    };
    let uploads: Vec<Upload<'_>> = received
        .iter()
        .zip(&weights)
        .map(|((id, p, _), &w)| Upload {
            agent_id: *id,
            params: p,
            weight: w,
        })
        .collect();
    let rule = match cfg.aggregation {
        Aggregation::Reliability => Rule::WeightedMean,
        Aggregation::Fedavg => Rule::FedAvg,
    };
    let agg = aggregate::aggregate(global, &uploads, rule, &ValidationConfig::default());
    if matches!(agg.outcome, aggregate::Outcome::Merged) {
        *global = agg.params;
        *version += 1;
        out.merged_rounds += 1;
    }
    // Download: the quantized global model, or nothing when the link drops it.
    let sigmas = members
        .first()
        .and_then(|m| m.activity.sigmas())
        .unwrap_or_else(|| aasq::sigmas_from_weights(global));
    let served = quantize(cfg.scheme, global, &sigmas, ModelMeta::default())?
        .dequantize()
        .map_err(|e| TrainError::Quant(e.to_string()))?;
    let mut ok = vec![false; members.len()];
    for (k, m) in members.iter_mut().enumerate() {
        if link.random_bool(cfg.link_loss) {
            out.downloads_lost += 1;
            continue;
        }
        m.dqn.import_params(&served)?;
        ok[k] = true;
    }
    Ok(ok)
}

/// Writes `model.xfm`, `updates.csv` and `episodes.csv` into `dir`.
pub fn write_outputs(out: &TrainOutput, dir: &Path) -> std::io::Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("model.xfm"), &out.model_bytes)?;
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("updates.csv"))?);
    writeln!(f, "step,loss,td_error,grad_norm,epsilon")?;
    for u in &out.updates {
        writeln!(
            f,
            "{},{},{},{},{}",
            u.step, u.loss, u.td_error, u.grad_norm, u.epsilon
        )?;
    }
    f.flush()?;
    let mut f = std::io::BufWriter::new(std::fs::File::create(dir.join("episodes.csv"))?);
    writeln!(
        f,
        "episode,scenario,agents,survivors_found,survivors_total,coverage,audc,audc_2h,return,rounds"
    )?;
    for e in &out.episodes {
        writeln!(
            f,
            "{},{},{},{},{},{:.4},{:.4},{:.4},{:.3},{}",
            e.episode,
            e.scenario,
            e.agents,
            e.survivors_found,
            e.survivors_total,
            e.coverage,
            e.audc,
            e.audc_2h,
            e.ret,
            e.rounds
        )?;
    }
    f.flush()
}
