//! The agent loop: sense, report, fold the answer, decide, learn, sync (see the module doc of
//! [`crate::runtime`]).

use std::path::Path;
use std::time::{Duration, Instant};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use xface_protocol::geo::GeoFrame;
use xface_protocol::model::aasq::{self, AasqConfig, LayerActivityWindow};
use xface_protocol::model::aggregate::ReliabilityInputs;
use xface_protocol::model::envelope::{UploadEnvelope, idempotency_key};
use xface_protocol::model::params::{Architecture, DuelingSpec, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel};
use xface_protocol::picture::belief::{Belief, BeliefConfig, SensorEstimate};
use xface_protocol::picture::grid::{Action, Cell, Footprint};
use xface_protocol::picture::map::Map;
use xface_protocol::picture::{Picture, ScanEffect, negative_update, positive_update};
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::seed::{self, Stream};
use xface_protocol::wire::{
    BeliefStatus, CellChange, JoinRequest, PositionFix, ProtocolVersion, ReportRequest,
    ReportResponse, ScanReport,
};
use xface_scenarios::knowledge::{Observation, TeamKnowledge};
use xface_scenarios::sensor::{Reading, Sensor, SimSensor};
use xface_scenarios::truth::WorldFile;
use xface_scenarios::world::AgentState;

use super::body::Body;
use super::config::{AgentConfig, RuntimeError, Summary};
use super::gps::{GpsCounters, GpsReading, Guidance, Now, read_gpsd};
use super::link::{Backoff, Link, LinkConfig, LinkError};
use super::queue::ReportQueue;
use crate::learner::{Dqn, DqnConfig, EpsilonSchedule, TargetUpdate};
use crate::search::brain::{Brain, masked_argmax, push_activity, random_valid};
use crate::search::ddqn_policy::net_from_params;
use crate::search::observation::{Assignment, Encoder, ObsConfig, SharedFeatures};
use crate::search::reward::{Outcome, RewardWeights};
use crate::shipped_prior;

/// Reports sent per tick at most while catching up.
const FLUSH_BUDGET: usize = 32;
/// An agent with an empty battery still reports every this many ticks, so the core keeps
/// counting it (its radio is assumed to outlive its drive).
const HEARTBEAT_TICKS: u32 = 10;

/// The open decision, closed (rewarded) at the next one.
struct Pending {
    state: Vec<f32>,
    action: usize,
    outcome: Outcome,
    start_tick: u32,
    start_battery: f64,
}

struct Agent {
    cfg: AgentConfig,
    scenario: Scenario,
    map: Map,
    kind: AgentKind,
    /// The sensor estimates own scans are folded with: the core's as of its last answer,
    /// until then the local belief's initial ones.
    estimate: SensorEstimate,
    sensor: SimSensor,
    body: Body,
    template: AgentState,
    team: TeamKnowledge,
    encoder: Encoder,
    shared: SharedFeatures,
    /// Teammates' positions from the core's last answer.
    teammates: Vec<Cell>,
    /// Scratch: my position, then the teammates'.
    positions: Vec<Cell>,
    footprint: Footprint,
    owner: Vec<i64>,
    have_sector: bool,
    /// Fingerprint of the sector in `owner`, sent so the core can leave it out of answers.
    sector_print: Option<u64>,
    target: Option<Cell>,
    map_version: u64,
    core_model: Option<u64>,
    base_version: u64,
    arch: Architecture,
    dqn: Dqn,
    activity: LayerActivityWindow,
    explore: ChaCha8Rng,
    weights: RewardWeights,
    link: Link,
    queue: ReportQueue,
    joined: bool,
    gate: Instant,
    flush_backoff: Backoff,
    fetch_gate: Instant,
    fetch_backoff: Backoff,
    obs_buf: Vec<f32>,
    readings: Vec<Reading>,
    prev: Option<Pending>,
    scan_buf: Vec<ScanReport>,
    sync_every: u64,
    decisions: u64,
    since_sync: u64,
    round_return: f64,
    round_decisions: u64,
    uploads: u64,
    uploads_ok: u64,
    fetches: u64,
    updates: u64,
    last_upload_bytes: usize,
    /// With `--gpsd`: the device's fix state, sent with the next report.
    fix: Option<PositionFix>,
    guidance: Option<Guidance>,
    gps_counters: Option<GpsCounters>,
}

fn decode_model(bytes: &[u8], expected: Option<&Architecture>) -> Result<(ParamSet, u64), String> {
    let m = QuantModel::from_bytes(bytes, expected).map_err(|e| e.to_string())?;
    let v = m.meta.model_version;
    let p = m.dequantize().map_err(|e| e.to_string())?;
    Ok((p, v))
}

fn learner_for(params: &ParamSet, seed: u64) -> Result<(Dqn, ObsConfig, DuelingSpec), String> {
    let (_, obs) = net_from_params(params)?;
    let spec = DuelingSpec::from_architecture(&params.arch).ok_or("not a dueling network")?;
    let mut dc = DqnConfig::new(spec.clone());
    // Online fine-tuning of a trained model: small steps from a small, fresh replay.
    dc.lr = 1e-4;
    dc.batch_size = 32;
    dc.learning_starts = 64;
    dc.replay_capacity = 20_000;
    dc.target_update = TargetUpdate::Hard { every: 250 };
    dc.epsilon = EpsilonSchedule::Constant { eps: 0.0 };
    dc.seed = seed;
    let mut dqn = Dqn::new(dc).map_err(|e| e.to_string())?;
    dqn.import_params(params).map_err(|e| e.to_string())?;
    Ok((dqn, obs, spec))
}

/// The simulated sensor of agent `index`, sensing the world as `file`'s `[truth]` says it is.
fn sim_sensor(
    file: &WorldFile,
    seed: u64,
    kind: AgentKind,
    index: u64,
) -> Result<SimSensor, RuntimeError> {
    // Truth only reaches the sensor: the team's knowledge, brain and learner must not see it.
    let (scenario, truth) = file.resolve_seeded(seed);
    SimSensor::with_truth(&scenario, &truth, seed, kind, index)
        .map_err(|e| RuntimeError::Config(format!("sensor: {e}")))
}

/// The sensor estimates in a core's belief, when they are usable probabilities.
fn estimate_of(b: &BeliefStatus) -> Option<SensorEstimate> {
    let pd = b.detection_prob.to_array();
    let fa = b.false_alarm_prob;
    let ok = pd.iter().all(|p| (0.0..=1.0).contains(p)) && (0.0..1.0).contains(&fa);
    ok.then_some(SensorEstimate { pd, fa })
}

/// Folds one finished scan's readings into the agent's local picture under the core's
/// point estimates `(pd, fa)`, credits `outcome` (detections, and confirmations the local
/// rule would make), and queues every reading of a cell the core has not confirmed for the
/// next report (see [`Agent::sense`]: only the core confirms).
fn fold_readings(
    pic: &mut Picture,
    readings: &[Reading],
    (pd, fa): (f64, f64),
    mut outcome: Option<&mut Outcome>,
    scan_buf: &mut Vec<ScanReport>,
) {
    for r in readings {
        // Off the grid, an obstacle, or confirmed by the core: nothing left to learn.
        let Some(i) = pic.record(r.cell, r.detected) else {
            continue;
        };
        let p = if r.detected {
            positive_update(pic.heat[i], pd, fa)
        } else {
            negative_update(pic.heat[i], pd, fa)
        };
        let would_confirm = r.detected && pic.rule().holds(pic.positives[i], p);
        // A posterior of 0 for the rule: the core decides.
        let effect = pic.settle_with(i, r.detected, p, 0.0);
        if let Some(o) = outcome.as_deref_mut()
            && matches!(effect, ScanEffect::Pending(_))
        {
            o.detections += 1;
            if would_confirm {
                o.confirmations += 1;
            }
        }
        scan_buf.push(ScanReport {
            cell: r.cell,
            detected: r.detected,
        });
    }
}

/// Makes the local picture agree with the core's state of one cell.
fn overwrite(pic: &mut Picture, ch: &CellChange) {
    pic.set_cell(ch.cell, ch.scans, ch.positives, ch.heat, ch.confirmed);
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RuntimeError> {
    let tmp = path.with_extension("tmp");
    let err = |source| RuntimeError::Io {
        file: path.display().to_string(),
        source,
    };
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)
}

impl Agent {
    async fn start(cfg: AgentConfig) -> Result<(Self, u32), RuntimeError> {
        if !(0.0..=1.0).contains(&cfg.loss) {
            return Err(RuntimeError::Config(format!(
                "--loss {} is not a probability in [0, 1]",
                cfg.loss
            )));
        }
        // First: a core URL without its CA, or a bad CA file, fails before any work.
        let mut link = Link::new(LinkConfig {
            core: cfg.core.clone(),
            token: cfg.token.clone(),
            ca: cfg.ca.clone(),
            loss: cfg.loss,
            delay: cfg.delay,
            jitter: cfg.jitter,
            timeout: cfg.timeout,
            seed: seed::derive(cfg.seed, 7000 + u64::from(cfg.id)),
        })?;
        let world = WorldFile::load(&cfg.scenario)?;
        let scenario = world.scenario.resolve_seeded(cfg.seed);
        if let Some(addr) = &cfg.gpsd {
            // Before any wait for the core: a GPS agent that cannot map fixes is useless.
            if scenario.geo.is_none() {
                return Err(RuntimeError::Config(format!(
                    "--gpsd {addr}: {} has no [geo] table, so a GPS fix cannot be mapped to a \
                     cell (add [geo] origin = [lat, lon], rotation_deg = ...)",
                    cfg.scenario.display()
                )));
            }
            if cfg.tick == Some(Duration::ZERO) {
                return Err(RuntimeError::Config(
                    "--tick-ms 0 with --gpsd: a GPS agent runs in real time".into(),
                ));
            }
        }
        let prior = shipped_prior::from_flag(cfg.prior.as_deref())?;
        let map = Map::generate(&scenario, cfg.seed)
            .map_err(|e| RuntimeError::Config(format!("{}: map: {e}", cfg.scenario.display())))?;
        let kind = cfg.kind.unwrap_or_else(|| {
            let n = scenario.agents.len().max(1);
            let k = (cfg.id as usize).saturating_sub(1) % n;
            scenario
                .agents
                .get(k)
                .copied()
                .unwrap_or(AgentKind::Responder)
        });
        let mut queue = ReportQueue::open(&cfg.data_dir, cfg.queue_capacity)?;
        let mut body = Body::new(&scenario, kind, map.base);
        let mut start_tick = 0;
        if let Some((step, pos, battery)) = queue.counters().resume {
            start_tick = u32::try_from(step)
                .unwrap_or(u32::MAX)
                .min(scenario.mission_ticks());
            if map.dims.contains(pos) {
                body.pos = pos;
            }
            body.battery = battery.clamp(0.0, 1.0);
            body.active = body.battery > 0.0;
            tracing::info!(
                id = cfg.id,
                tick = start_tick,
                pending = queue.len(),
                "resuming from the report queue"
            );
        }
        let sensor_index = u64::from(cfg.id) | (u64::from(start_tick) << 32);
        let sensor = sim_sensor(&world, cfg.seed, kind, sensor_index)?;
        // The starting model: the file, or the core's global model (waited for).
        let (params, version) = match &cfg.model {
            Some(path) => {
                let bytes = std::fs::read(path).map_err(|source| RuntimeError::Io {
                    file: path.display().to_string(),
                    source,
                })?;
                decode_model(&bytes, None)
                    .map_err(|e| RuntimeError::Model(format!("{}: {e}", path.display())))?
            }
            None => {
                let deadline = Instant::now() + cfg.wait;
                let mut b = Backoff::new(Duration::from_millis(50), Duration::from_secs(2));
                loop {
                    match link.fetch_model(1, &mut b).await {
                        Ok(Some((_, bytes))) => {
                            break decode_model(&bytes, None)
                                .map_err(|e| RuntimeError::Model(format!("global model: {e}")))?;
                        }
                        Ok(None) => {
                            return Err(RuntimeError::Model(
                                "the core has no global model: pass --model FILE (or start the \
                                 core with --model)"
                                    .into(),
                            ));
                        }
                        Err(e) if Instant::now() < deadline => {
                            tracing::debug!(error = %e, "waiting for the core's model");
                            let d = b.next_delay(link.rng());
                            tokio::time::sleep(d).await;
                        }
                        Err(e) => return Err(e.into()),
                    }
                }
            }
        };
        let learner_seed = seed::derive(cfg.seed, 5000 + u64::from(cfg.id));
        let (dqn, obs_cfg, spec) =
            learner_for(&params, learner_seed).map_err(RuntimeError::Model)?;
        let activity = LayerActivityWindow::for_dueling(&spec, 512)
            .map_err(|e| RuntimeError::Learner(e.to_string()))?;
        let template = AgentState::fresh(&scenario, kind, map.base);
        let belief = Belief::adaptive(&scenario, &map, &prior, BeliefConfig::default());
        let estimate = belief.estimate();
        let team = TeamKnowledge::with_belief(&scenario, &map, belief);
        let team_size = scenario.agents.len().max(1) as u64;
        let sync_every = cfg.sync_every.unwrap_or(1000 / team_size).max(1);
        let now = Instant::now();
        queue.compact()?;
        let agent = Self {
            estimate,
            encoder: Encoder::new(obs_cfg, scenario.prior()),
            shared: SharedFeatures::default(),
            teammates: Vec::new(),
            positions: Vec::new(),
            footprint: Footprint::new(scenario.scan_range),
            owner: vec![-1; map.dims.cells()],
            have_sector: false,
            sector_print: None,
            target: None,
            map_version: 0,
            core_model: None,
            base_version: version,
            arch: params.arch.clone(),
            dqn,
            activity,
            explore: seed::rng(learner_seed, Stream::Policy),
            weights: RewardWeights::default(),
            link,
            queue,
            joined: false,
            gate: now,
            flush_backoff: Backoff::new(Duration::from_millis(10), Duration::from_secs(2)),
            fetch_gate: now,
            fetch_backoff: Backoff::new(Duration::from_millis(50), Duration::from_secs(5)),
            obs_buf: vec![0.0; obs_cfg.input_len()],
            readings: Vec::new(),
            prev: None,
            scan_buf: Vec::new(),
            sync_every,
            decisions: 0,
            since_sync: 0,
            round_return: 0.0,
            round_decisions: 0,
            uploads: 0,
            uploads_ok: 0,
            fetches: 0,
            updates: 0,
            last_upload_bytes: 0,
            fix: None,
            guidance: None,
            gps_counters: None,
            sensor,
            body,
            template,
            team,
            kind,
            map,
            scenario,
            cfg,
        };
        Ok((agent, start_tick))
    }

    fn id(&self) -> u32 {
        self.cfg.id
    }

    /// The estimated detection probability of my scans.
    fn pd(&self) -> f64 {
        self.estimate.pd[self.kind as usize]
    }

    async fn try_join(&mut self) -> Result<bool, RuntimeError> {
        let mut req = JoinRequest {
            kind: self.kind,
            position: self.body.pos,
            battery: self.body.battery,
            protocol: Some(ProtocolVersion::CURRENT),
        };
        let mut b = Backoff::new(Duration::from_millis(5), Duration::from_millis(50));
        let mut answer = self.link.join(self.id(), &req, 2, &mut b).await;
        if answer
            .as_ref()
            .is_err_and(LinkError::unknown_protocol_field)
        {
            // A 1.0 core refuses unknown fields: join as a 1.0 agent, which is what it speaks.
            tracing::warn!(
                id = self.id(),
                "the core predates protocol versions (1.0); joining without one"
            );
            req.protocol = None;
            answer = self.link.join(self.id(), &req, 2, &mut b).await;
        }
        if let Some(detail) = answer
            .as_ref()
            .err()
            .and_then(LinkError::incompatible_protocol)
        {
            return Err(RuntimeError::IncompatibleProtocol(detail));
        }
        match answer {
            Ok(ans) => {
                let core = ans.protocol.unwrap_or(ProtocolVersion::LEGACY);
                tracing::debug!(id = self.id(), %core, "core protocol");
                // Everything up to last_seq is in the core's state: acknowledged.
                self.queue.ack(ans.last_seq)?;
                self.queue.ensure_after(ans.last_seq);
                self.set_assignment(&ans.assignment);
                self.note_model(ans.model_version);
                self.joined = true;
                self.flush_backoff.reset();
                tracing::info!(id = self.id(), last_seq = ans.last_seq, "joined the core");
                Ok(true)
            }
            Err(e) => {
                tracing::debug!(id = self.id(), error = %e, "join failed");
                self.gate = Instant::now() + self.flush_backoff.next_delay(self.link.rng());
                Ok(false)
            }
        }
    }

    fn note_model(&mut self, v: Option<u64>) {
        if let Some(v) = v {
            self.core_model = Some(self.core_model.map_or(v, |c| c.max(v)));
        }
    }

    fn set_assignment(&mut self, a: &xface_protocol::wire::Assignment) {
        let dims = self.map.dims;
        if !(a.sector_omitted && self.have_sector) {
            let me = i64::from(self.id());
            self.owner.fill(-1);
            for &c in &a.sector {
                if dims.contains(c) {
                    self.owner[dims.index(c)] = me;
                }
            }
            self.have_sector = true;
            // An older core sends no fingerprint (0): then never claim to hold a sector.
            self.sector_print = (a.sector_fingerprint != 0).then_some(a.sector_fingerprint);
        }
        self.target = a.next_target.filter(|&c| dims.contains(c));
    }

    fn fold(&mut self, ans: &ReportResponse) {
        if ans.map_version < self.map_version {
            // The core's map went back (its state was reset): resync from scratch.
            self.map_version = 0;
        } else {
            self.map_version = ans.map_version;
        }
        for ch in &ans.changes {
            overwrite(&mut self.team.picture, ch);
            if ch.confirmed {
                self.sensor.mark_confirmed(ch.cell);
            }
        }
        for &c in &ans.confirmed {
            self.sensor.mark_confirmed(c);
        }
        if let Some(est) = ans.belief.as_ref().and_then(estimate_of) {
            self.estimate = est;
        }
        self.set_assignment(&ans.assignment);
        self.note_model(ans.model_version);
        let dims = self.map.dims;
        self.teammates.clear();
        self.teammates
            .extend(ans.teammates.iter().copied().filter(|&c| dims.contains(c)));
    }

    /// Sends queued reports, head first, while they are acknowledged.
    async fn flush(&mut self, force: bool) -> Result<(), RuntimeError> {
        if !force && Instant::now() < self.gate {
            return Ok(());
        }
        if !self.joined && !self.try_join().await? {
            return Ok(());
        }
        for _ in 0..FLUSH_BUDGET {
            let Some(head) = self.queue.head() else {
                break;
            };
            let mut req = head.clone();
            req.known_version = Some(self.map_version);
            req.known_sector = self.sector_print;
            let mut b = Backoff::new(Duration::from_millis(5), Duration::from_millis(50));
            match self.link.report(self.id(), &req, 2, &mut b).await {
                Ok(ans) if ans.seq == req.seq => {
                    self.queue.ack(req.seq)?;
                    self.fold(&ans);
                    self.flush_backoff.reset();
                }
                Ok(ans) => {
                    tracing::warn!(sent = req.seq, got = ans.seq, "answer for another seq");
                    self.gate = Instant::now() + self.flush_backoff.next_delay(self.link.rng());
                    break;
                }
                Err(e) if e.status() == Some(404) => {
                    // The core does not know us (a fresh core): join again first.
                    self.joined = false;
                    break;
                }
                Err(e) if matches!(e.status(), Some(400 | 413 | 422)) => {
                    tracing::error!(seq = req.seq, error = %e, "the core refused a report for good; dropped");
                    self.queue.discard_head()?;
                }
                Err(e) => {
                    tracing::debug!(seq = req.seq, error = %e, "report not acknowledged");
                    self.gate = Instant::now() + self.flush_backoff.next_delay(self.link.rng());
                    break;
                }
            }
        }
        Ok(())
    }

    /// Queues (durably) a report of the body's state and the scans since the last one.
    fn queue_report(&mut self, tick: u32) -> Result<(), RuntimeError> {
        let r = ReportRequest {
            seq: self.queue.next_seq(),
            step: u64::from(tick),
            position: self.body.pos,
            battery: self.body.battery,
            scans: std::mem::take(&mut self.scan_buf),
            known_version: None,
            known_sector: None,
            fix: self.fix,
        };
        self.queue.push(r)?;
        Ok(())
    }

    async fn report_now(&mut self, tick: u32) -> Result<(), RuntimeError> {
        self.queue_report(tick)?;
        self.flush(false).await
    }

    /// Reads the sensor after a finished scan: local picture, the open decision's outcome,
    /// and the scans for the next report.
    ///
    /// Only the core confirms (its belief judges the posterior cautiously, the agent knows
    /// only the core's point estimates): the local picture never confirms a cell by itself,
    /// and every scan of a cell the core has not confirmed is reported. An agent that
    /// confirmed on its own and stopped reporting the cell left the core waiting on a pending
    /// find forever, its planner sending agents back to it. Whether a scan would confirm
    /// under the local rule still credits the decision's outcome (the learner's reward).
    fn sense(&mut self) {
        self.readings.clear();
        self.sensor.scan(self.body.pos, &mut self.readings);
        let (pd, fa) = (self.pd(), self.estimate.fa);
        let outcome = self.prev.as_mut().map(|p| &mut p.outcome);
        fold_readings(
            &mut self.team.picture,
            &self.readings,
            (pd, fa),
            outcome,
            &mut self.scan_buf,
        );
    }

    /// Encodes the observation, closes the previous decision, picks the next action, learns.
    fn decide(&mut self, tick: u32) -> Result<Action, RuntimeError> {
        let mut me = self.template;
        me.pos = self.body.pos;
        me.battery = self.body.battery;
        me.busy = 0;
        me.active = true;
        me.steps = self.body.steps;
        let agents = [me];
        let obs = Observation {
            tick,
            mission_ticks: self.scenario.mission_ticks(),
            map: &self.map,
            agents: &agents,
            team: &self.team,
        };
        // Me first, then the teammates as of the core's last answer (training sees the
        // whole team the same way).
        self.positions.clear();
        self.positions.push(self.body.pos);
        self.positions.extend_from_slice(&self.teammates);
        self.shared
            .refresh(&self.team.picture, &self.footprint, &self.positions);
        let assignment = Assignment {
            owner: self.have_sector.then_some(&self.owner[..]),
            me: i64::from(self.cfg.id),
            target: self.target,
        };
        self.encoder
            .encode(&obs, &self.shared, 0, &assignment, &mut self.obs_buf);
        let learn = |e: crate::learner::LearnerError| RuntimeError::Learner(e.to_string());
        // The closed decision's state buffer is reused for the new one.
        let mut state = Vec::new();
        if let Some(mut p) = self.prev.take() {
            p.outcome.ticks = tick.saturating_sub(p.start_tick);
            p.outcome.battery_used = (p.start_battery - self.body.battery) as f32;
            let r = self.weights.reward(&p.outcome);
            self.round_return += f64::from(r);
            self.round_decisions += 1;
            self.dqn
                .push(&p.state, p.action, r, &self.obs_buf, false)
                .map_err(learn)?;
            state = p.state;
        }
        let mask = Brain::valid_actions(&obs, 0);
        let q = self.dqn.q_values(&self.obs_buf).map_err(learn)?;
        let greedy = masked_argmax(q, &mask);
        push_activity(&mut self.activity, self.dqn.online());
        let action = if self.explore.random::<f32>() < self.cfg.epsilon {
            random_valid(&mut self.explore, &mask)
        } else {
            greedy
        };
        let act = Action::from_index(action).unwrap_or(Action::Scan);
        let mut outcome = Outcome::default();
        if act == Action::Scan {
            let pd = self.pd() as f32;
            let pic = &self.team.picture;
            let dims = pic.dims;
            let here = dims.index(self.body.pos);
            outcome.expected_detections =
                self.shared.scan_value.get(here).copied().unwrap_or(0.0) * pd;
            let (mut cells, mut worn) = (0u32, 0u32);
            for c in self.footprint.cells(dims, self.body.pos) {
                let k = dims.index(c);
                if !pic.obstacles[k] {
                    cells += 1;
                    worn += u32::from(pic.scans[k] >= 3);
                }
            }
            outcome.revisited_share = if cells == 0 {
                0.0
            } else {
                worn as f32 / cells as f32
            };
        }
        state.clear();
        state.extend_from_slice(&self.obs_buf);
        self.prev = Some(Pending {
            state,
            action,
            outcome,
            start_tick: tick,
            start_battery: self.body.battery,
        });
        self.decisions += 1;
        self.since_sync += 1;
        if self.decisions % self.cfg.train_every.max(1) == 0 && self.dqn.update().is_some() {
            self.updates += 1;
        }
        Ok(act)
    }

    /// Uploads the AASQ-quantized online parameters; the answer, when the core took it.
    async fn upload(&mut self, attempts: u32) -> Option<xface_protocol::wire::UploadResponse> {
        let params = self.dqn.export_params();
        let sigmas = self
            .activity
            .sigmas()
            .unwrap_or_else(|| aasq::sigmas_from_weights(&params));
        let meta = ModelMeta {
            model_version: self.base_version,
            created_by: format!("xface-agent {}", self.id()),
            ..ModelMeta::default()
        };
        let bytes = match aasq::quantize(&params, &sigmas, &AasqConfig::default(), meta)
            .map_err(|e| e.to_string())
            .and_then(|m| m.to_bytes().map_err(|e| e.to_string()))
        {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!(error = %e, "cannot quantize the model; upload skipped");
                return None;
            }
        };
        let round = self
            .core_model
            .unwrap_or(self.base_version)
            .max(self.base_version);
        let mean_return = if self.round_decisions == 0 {
            0.0
        } else {
            self.round_return / self.round_decisions as f64
        };
        let env = UploadEnvelope {
            agent_id: self.id(),
            round,
            base_model_version: self.base_version,
            steps_since_sync: self.since_sync,
            reliability: ReliabilityInputs {
                comm_success_rate: self.link.stats.success_rate() as f32,
                battery: self.body.battery as f32,
                recent_return: mean_return as f32,
            },
            idempotency_key: idempotency_key(self.id(), round, self.base_version),
            model: bytes,
        };
        let Ok(env_bytes) = env.to_bytes() else {
            return None;
        };
        self.last_upload_bytes = env_bytes.len();
        self.uploads += 1;
        self.since_sync = 0;
        self.round_return = 0.0;
        self.round_decisions = 0;
        let mut b = Backoff::new(Duration::from_millis(20), Duration::from_millis(500));
        match self.link.upload(&env_bytes, attempts, &mut b).await {
            Ok(ans) => {
                self.uploads_ok += 1;
                self.note_model(ans.model_version);
                if let Some(p) = self.prev.as_mut() {
                    p.outcome.syncs_ok += 1;
                }
                tracing::info!(
                    id = self.id(),
                    round = ans.round,
                    bytes = env_bytes.len(),
                    closed = ans.round_closed,
                    "uploaded parameters"
                );
                Some(ans)
            }
            Err(e) => {
                tracing::warn!(id = self.id(), error = %e, "upload failed");
                if e.status() == Some(409) {
                    // Stale or ahead: take the newest global model.
                    self.fetch_gate = Instant::now();
                    self.core_model = Some(self.core_model.unwrap_or(0).max(self.base_version + 1));
                }
                None
            }
        }
    }

    /// Fetches the global model when the core has a newer one than ours.
    async fn maybe_fetch(&mut self, force: bool) -> Result<(), RuntimeError> {
        let newer = self.core_model.is_some_and(|v| v > self.base_version);
        if !newer || (!force && Instant::now() < self.fetch_gate) {
            return Ok(());
        }
        let mut b = Backoff::new(Duration::from_millis(20), Duration::from_millis(500));
        match self.link.fetch_model(3, &mut b).await {
            Ok(Some((v, bytes))) if v > self.base_version => {
                match decode_model(&bytes, Some(&self.arch)) {
                    Ok((params, _)) => {
                        self.dqn
                            .import_params(&params)
                            .map_err(|e| RuntimeError::Learner(e.to_string()))?;
                        self.base_version = v;
                        self.fetches += 1;
                        self.fetch_backoff.reset();
                        tracing::info!(id = self.id(), version = v, "took the global model");
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "global model refused");
                        self.fetch_gate =
                            Instant::now() + self.fetch_backoff.next_delay(self.link.rng());
                    }
                }
            }
            Ok(Some((v, _))) => {
                self.core_model = Some(v.max(self.base_version));
            }
            Ok(None) => {
                self.core_model = None;
            }
            Err(e) => {
                tracing::debug!(error = %e, "model fetch failed");
                self.fetch_gate = Instant::now() + self.fetch_backoff.next_delay(self.link.rng());
            }
        }
        Ok(())
    }

    /// The end of the mission: last report, drain the queue, last upload, wait for its round
    /// to close, take the newest global model.
    async fn finish(&mut self, tick: u32) -> Result<(), RuntimeError> {
        let deadline = Instant::now() + self.cfg.wait;
        self.queue_report(tick)?;
        while !self.queue.is_empty() && Instant::now() < deadline {
            self.flush(true).await?;
            if !self.queue.is_empty() {
                let d = self.flush_backoff.next_delay(self.link.rng());
                tokio::time::sleep(d.min(Duration::from_millis(500))).await;
            }
        }
        if !self.queue.is_empty() {
            tracing::warn!(
                id = self.id(),
                pending = self.queue.len(),
                "core unreachable at the end: reports stay queued on disk"
            );
            return Ok(());
        }
        if self.cfg.gpsd.is_some() {
            // Moved by its operator, the agent took no decisions to learn from: nothing to
            // upload, and no round waits on it.
            return Ok(());
        }
        self.upload(8).await;
        // Wait until every agent of the team is done and the global version has stayed put
        // for `settle` (longer than the core's round deadline): then no round is left open
        // and the newest global model is the last one.
        let mut b = Backoff::new(Duration::from_millis(50), Duration::from_millis(200));
        let mut seen: Option<Option<u64>> = None;
        let mut stable_since = Instant::now();
        let mission_ticks = u64::from(self.scenario.mission_ticks());
        while Instant::now() < deadline {
            if let Ok(s) = self.link.status(2, &mut b).await {
                self.note_model(s.model_version);
                if seen != Some(s.model_version) {
                    seen = Some(s.model_version);
                    stable_since = Instant::now();
                }
                let all_done = s
                    .agents
                    .iter()
                    .all(|a| !a.active || a.step >= mission_ticks);
                if all_done && stable_since.elapsed() >= self.cfg.settle {
                    break;
                }
            }
            self.maybe_fetch(false).await?;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        while self.core_model.is_some_and(|v| v > self.base_version) && Instant::now() < deadline {
            self.maybe_fetch(true).await?;
            if self.core_model.is_some_and(|v| v > self.base_version) {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
        Ok(())
    }

    fn summary(&self, start_tick: u32, end_tick: u32, wall_s: f64) -> Summary {
        let c = self.queue.counters();
        let hours =
            f64::from(end_tick.saturating_sub(start_tick)) * self.scenario.tick_s() / 3600.0;
        let bytes = (self.link.stats.bytes_sent + self.link.stats.bytes_received) as f64;
        Summary {
            id: self.id(),
            kind: self.kind,
            ticks: end_tick.saturating_sub(start_tick),
            start_tick,
            decisions: self.decisions,
            acked_seq: c.acked_seq,
            acked_reports: c.acked_reports,
            acked_scans: c.acked_scans,
            pending_reports: self.queue.len(),
            model_version: Some(self.base_version),
            uploads: self.uploads,
            uploads_ok: self.uploads_ok,
            fetches: self.fetches,
            learner_updates: self.updates,
            last_upload_bytes: self.last_upload_bytes,
            coverage_local: self.team.picture.coverage(),
            link: self.link.stats,
            wall_s,
            bytes_per_mission_hour: if hours > 0.0 { bytes / hours } else { 0.0 },
            guidance: self.guidance,
            gps: self.gps_counters,
        }
    }
}

/// Runs one agent's mission to its end; the summary is also written to
/// `DATA_DIR/summary.json`.
pub async fn run(cfg: AgentConfig) -> Result<Summary, RuntimeError> {
    let started = Instant::now();
    let (mut agent, start_tick) = Agent::start(cfg).await?;
    if let Some(addr) = agent.cfg.gpsd.clone() {
        return run_gps(agent, start_tick, addr, started).await;
    }
    agent.flush(true).await?;
    let mission_ticks = agent.scenario.mission_ticks();
    let tick = agent
        .cfg
        .tick
        .unwrap_or_else(|| Duration::from_secs_f64(agent.scenario.tick_s()));
    let t0 = tokio::time::Instant::now();
    for t in start_tick..mission_ticks {
        let mut action = Action::Scan;
        if agent.body.needs_action() {
            agent.report_now(t).await?;
            action = agent.decide(t)?;
            if agent.since_sync >= agent.sync_every {
                agent.upload(4).await;
            }
        } else if !agent.body.active && t % HEARTBEAT_TICKS == 0 {
            agent.report_now(t).await?;
        } else if !agent.queue.is_empty() {
            agent.flush(false).await?;
        }
        let out = {
            let sensor = &agent.sensor;
            agent.body.tick(action, |c| sensor.passable(c))
        };
        if out.bumped
            && let Some(p) = agent.prev.as_mut()
        {
            p.outcome.bumped = true;
        }
        if out.scan_finished {
            agent.sense();
        }
        agent.maybe_fetch(false).await?;
        if t % 100 == 0 {
            tracing::info!(
                id = agent.id(),
                tick = t,
                pos = %agent.body.pos,
                battery = agent.body.battery,
                queued = agent.queue.len(),
                coverage = agent.team.picture.coverage(),
                model = agent.base_version,
                "progress"
            );
        }
        let due = t0 + tick * (t - start_tick + 1);
        tokio::time::sleep_until(due).await;
    }
    agent.finish(mission_ticks).await?;
    write_summary(&agent, start_tick, mission_ticks, started)
}

fn write_summary(
    agent: &Agent,
    start_tick: u32,
    end_tick: u32,
    started: Instant,
) -> Result<Summary, RuntimeError> {
    let summary = agent.summary(start_tick, end_tick, started.elapsed().as_secs_f64());
    let json = serde_json::to_vec_pretty(&summary)
        .map_err(|e| RuntimeError::Config(format!("summary: {e}")))?;
    write_atomic(&agent.cfg.data_dir.join("summary.json"), &json)?;
    Ok(summary)
}

/// Fix-triggered reports are at least this far apart: a fix wandering over a cell's edge at
/// gpsd's rate must not turn into a report (an fsync on both sides) per TPV. Tick reports
/// are not held back.
const GPS_MIN_REPORT_GAP: Duration = Duration::from_millis(200);
/// While waiting for a first fix, the operator is reminded every this many ticks.
const GPS_WAIT_NOTICE_TICKS: u32 = 10;

/// The last cell the device had a fix in.
#[derive(Clone, Copy)]
struct Fixed {
    cell: Cell,
    at: xface_protocol::geo::LatLonDeg,
    accuracy_m: Option<f64>,
    /// When the agent last saw a valid fix.
    seen: Instant,
}

/// The agent moved by its operator, positioned by gpsd, in real time (`--gpsd`).
///
/// Each tick (the scenario's, or `--tick-ms`): the battery model drains, a scan finishes when
/// the device has stayed `scan_ticks` ticks in one fixed cell (the simulated sensor stands in
/// for a real detector, read at the GPS cell), and a report goes to the core. A fix that
/// changes the cell, and the loss of the fix, are reported at once (at most one per
/// [`GPS_MIN_REPORT_GAP`]). The core's target is printed as guidance, never acted on.
///
/// A position is never invented: until the first fix the agent neither joins nor reports;
/// without a fix it reports its last fixed cell with `fix.valid = false` (the core shows it
/// stale) and scans nothing (a reading at an unknown place would be put on the wrong cell).
async fn run_gps(
    mut agent: Agent,
    start_tick: u32,
    addr: String,
    started: Instant,
) -> Result<Summary, RuntimeError> {
    let geo = agent
        .scenario
        .geo
        .ok_or_else(|| RuntimeError::Config("--gpsd needs a scenario with [geo]".into()))?;
    let frame = GeoFrame::new(&geo, agent.scenario.cell_m, agent.map.dims);
    let (tx, mut rx) = tokio::sync::watch::channel(GpsReading::default());
    let reader = tokio::spawn(read_gpsd(
        addr.clone(),
        tx,
        seed::derive(agent.cfg.seed, 9000 + u64::from(agent.id())),
    ));
    let mission_ticks = agent.scenario.mission_ticks();
    let tick = agent
        .cfg
        .tick
        .unwrap_or_else(|| Duration::from_secs_f64(agent.scenario.tick_s()));
    let stale = agent.cfg.gps_stale;
    let scan_ticks = agent.scenario.scan_ticks().max(1);
    let id = agent.id();
    println!("gps: agent {id} reading gpsd at {addr}; no position until its first fix");
    let mut t = start_tick;
    let mut next_tick = tokio::time::Instant::now() + tick;
    let mut held: Option<Fixed> = None;
    let mut valid = false;
    let mut lost_said: Option<String> = None;
    let mut dwell = 0u32;
    let mut report_due = false;
    let mut last_report: Option<Instant> = None;
    let mut ticked;
    while t < mission_ticks {
        let expiry = match (valid, held) {
            (true, Some(h)) => tokio::time::Instant::from_std(h.seen + stale),
            _ => next_tick,
        };
        let retry = match (report_due, last_report) {
            (true, Some(l)) => tokio::time::Instant::from_std(l + GPS_MIN_REPORT_GAP),
            _ => next_tick,
        };
        ticked = false;
        tokio::select! {
            () = tokio::time::sleep_until(next_tick) => ticked = true,
            r = rx.changed() => {
                if r.is_err() {
                    return Err(RuntimeError::Config("the gpsd client stopped".into()));
                }
            }
            () = tokio::time::sleep_until(expiry) => {}
            () = tokio::time::sleep_until(retry) => {}
        }
        let now = Instant::now();
        let (state, counters) = {
            let r = rx.borrow_and_update();
            (r.now(now, stale), r.counters)
        };
        agent.gps_counters = Some(counters);
        let lost = match state {
            Now::Fixed(fix) => match frame.cell_at(fix.at) {
                Some(cell) => {
                    if held.is_none_or(|h| h.cell != cell) {
                        dwell = 0;
                        report_due = true;
                        if held.is_none() {
                            println!("gps: first fix, cell {cell}");
                        }
                    }
                    if !valid {
                        report_due = true;
                        if held.is_some() {
                            println!("gps: fix again, cell {cell}");
                        }
                    }
                    held = Some(Fixed {
                        cell,
                        at: fix.at,
                        accuracy_m: fix.accuracy_m,
                        seen: fix.received,
                    });
                    agent.body.pos = cell;
                    valid = true;
                    lost_said = None;
                    None
                }
                None => Some(format!(
                    "the fix ({:.6}, {:.6}) is off the mission grid",
                    fix.at.lat, fix.at.lon
                )),
            },
            Now::Lost(why) => Some(why),
        };
        if let Some(why) = lost {
            if valid {
                report_due = true;
            }
            valid = false;
            dwell = 0;
            if lost_said.as_deref() != Some(why.as_str()) {
                match held {
                    Some(h) => println!(
                        "gps: NO FIX ({why}); reporting the last fixed cell {} as stale",
                        h.cell
                    ),
                    None => println!("gps: no fix yet ({why}); not reporting a position"),
                }
                lost_said = Some(why);
            }
        }
        if ticked {
            t += 1;
            next_tick += tick;
            agent.body.hold();
            if valid {
                dwell += 1;
                if dwell >= scan_ticks {
                    agent.sense();
                    dwell = 0;
                }
            }
            if held.is_some() {
                report_due = true;
            } else if (t - start_tick) % GPS_WAIT_NOTICE_TICKS == 0 {
                println!("gps: still no fix; waiting (tick {t})");
            }
        }
        let Some(h) = held else {
            continue;
        };
        let gap_ok = last_report.is_none_or(|l| now.duration_since(l) >= GPS_MIN_REPORT_GAP);
        if report_due && (ticked || gap_ok) {
            // While fixed, the age of the newest TPV; without a fix, of the last good one.
            let age = now.saturating_duration_since(h.seen);
            agent.fix = Some(PositionFix {
                valid,
                accuracy_m: h.accuracy_m,
                age_s: age.as_secs_f64().min(PositionFix::MAX_AGE_S),
            });
            let before = agent.target;
            agent.report_now(t).await?;
            report_due = false;
            last_report = Some(now);
            if let Some(target) = agent.target {
                let g = Guidance::new(&frame, h.at, h.cell, target, valid);
                let said = agent.guidance.map(|o| (o.target, o.from, o.fix_valid));
                if said != Some((g.target, g.from, g.fix_valid)) || before != agent.target {
                    println!("{g}");
                }
                agent.guidance = Some(g);
            }
        } else if ticked && !agent.queue.is_empty() {
            agent.flush(false).await?;
        }
    }
    reader.abort();
    if held.is_some() {
        agent.finish(mission_ticks).await?;
    }
    write_summary(&agent, start_tick, mission_ticks, started)
}

#[cfg(test)]
mod tests {
    use super::*;
    use xface_protocol::wire::KindValues;

    fn status(pd: [f64; 3], fa: f64) -> BeliefStatus {
        BeliefStatus {
            false_alarm_prob: fa,
            detection_prob: KindValues::from_array(pd),
            nominal_false_alarm_prob: 0.0,
            nominal_detection_prob: KindValues::from_array([0.85; 3]),
            prior_version: 1,
            prior_weights: vec![0.0; xface_protocol::picture::belief::FEATURES],
            refits: 2,
            learned_prior_share: 0.5,
        }
    }

    #[test]
    fn the_cores_belief_gives_the_estimates_and_nonsense_is_refused() {
        let e = estimate_of(&status([0.6, 0.5, 0.4], 0.03)).unwrap();
        assert_eq!(e.pd, [0.6, 0.5, 0.4]);
        assert_eq!(e.fa, 0.03);
        assert!(estimate_of(&status([f64::NAN, 0.5, 0.4], 0.03)).is_none());
        assert!(estimate_of(&status([0.6, 1.5, 0.4], 0.03)).is_none());
        assert!(estimate_of(&status([0.6, 0.5, 0.4], 1.0)).is_none());
    }

    /// A cell the local rule would confirm stays the core's to confirm: every later scan of
    /// it is still reported (an agent that stopped reporting it left the core's pending find
    /// stuck, and its planner sending agents back to it), until the core's answer confirms it.
    #[test]
    fn only_the_core_confirms_and_every_scan_of_a_pending_cell_is_reported() {
        let map = Map::open(
            xface_protocol::picture::grid::Dims::new(4, 4),
            xface_protocol::picture::grid::Cell::new(0, 0),
        );
        let rule = xface_protocol::picture::ConfirmRule::new(1, 0.995);
        let mut pic = Picture::new(&map, 0.05, rule);
        let c = xface_protocol::picture::grid::Cell::new(2, 2);
        let hit = [Reading {
            cell: c,
            detected: true,
        }];
        let mut buf = Vec::new();
        let mut outcome = Outcome::default();
        // fa = 0: one positive is certain, so the local rule would confirm it at once.
        fold_readings(&mut pic, &hit, (0.8, 0.0), Some(&mut outcome), &mut buf);
        assert_eq!((outcome.detections, outcome.confirmations), (1, 1));
        assert!(
            !pic.confirmed[map.dims.index(c)],
            "the agent confirmed by itself"
        );
        fold_readings(&mut pic, &hit, (0.8, 0.0), None, &mut buf);
        assert_eq!(
            buf.len(),
            2,
            "the second scan of the pending cell is reported"
        );
        // The core's answer confirms it: from then on the cell is left alone.
        overwrite(
            &mut pic,
            &CellChange {
                cell: c,
                heat: 0.0,
                scans: 2,
                positives: 2,
                confirmed: true,
            },
        );
        fold_readings(&mut pic, &hit, (0.8, 0.0), None, &mut buf);
        assert_eq!(buf.len(), 2);
    }

    /// The sensor senses the `[truth]` (false alarms) while the nominal scenario says none.
    #[test]
    fn the_sensor_senses_the_truth_and_the_scenario_stays_nominal() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/eval/A.toml");
        let src = std::fs::read_to_string(path).unwrap();
        let file =
            WorldFile::parse(&format!("{src}\n[truth]\nfalse_alarm_prob = 0.5\n"), path).unwrap();
        let scenario = file.scenario.resolve_seeded(3);
        assert_eq!(scenario.false_alarm_prob, 0.0);
        let map = Map::generate(&scenario, 3).unwrap();
        let mut sensor = sim_sensor(&file, 3, AgentKind::Responder, 1).unwrap();
        let mut readings = Vec::new();
        for _ in 0..10 {
            sensor.scan(map.base, &mut readings);
        }
        // About half the scans of ~20 cells, at most 15 of which hold a survivor.
        let hits = readings.iter().filter(|r| r.detected).count();
        assert!(
            hits > readings.len() / 4 && hits < readings.len(),
            "{hits} of {}",
            readings.len()
        );
    }
}
