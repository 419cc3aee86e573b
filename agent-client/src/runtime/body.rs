//! The live agent's own body: position, scan dwell and battery, advanced one tick at a time by
//! exactly the rules of [`xface_scenarios::World`] (ARCHITECTURE.md, "The world"), so a live
//! agent moves, scans and drains as the same agent would in the simulation.

use xface_protocol::picture::grid::{Action, Cell, Dims};
use xface_protocol::scenario::{AgentKind, Scenario};

/// What one tick did to the body.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickOutcome {
    /// A decision was consumed this tick (the body was idle and active).
    pub decided: bool,
    /// A scan finished: the caller reads the sensor at [`Body::pos`] now.
    pub scan_finished: bool,
    /// A move was asked for and the body stayed in place (obstacle or edge).
    pub bumped: bool,
    /// The battery ran out this tick.
    pub exhausted: bool,
}

/// One agent's physical state (pure; no sensor, no clock).
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    pub pos: Cell,
    /// Fraction in `[0, 1]`.
    pub battery: f64,
    /// Ticks left of the scan in progress, after the current one.
    pub busy: u32,
    /// False once the battery is empty.
    pub active: bool,
    /// Decisions taken.
    pub steps: u64,
    dims: Dims,
    drain_per_tick: f64,
    scan_ticks: u32,
}

impl Body {
    /// A fresh body of `kind` at `pos` with a full battery.
    pub fn new(scenario: &Scenario, kind: AgentKind, pos: Cell) -> Self {
        let k = scenario.kind_params(kind);
        Self {
            pos,
            battery: 1.0,
            busy: 0,
            active: true,
            steps: 0,
            dims: scenario.dims(),
            drain_per_tick: k.drain_per_hour * scenario.tick_s() / 3600.0,
            scan_ticks: scenario.scan_ticks(),
        }
    }

    /// Whether the body takes a decision this tick.
    pub fn needs_action(&self) -> bool {
        self.active && self.busy == 0
    }

    /// Advances one tick. `action` is used only when [`Body::needs_action`]; `passable` says
    /// whether the body may stand on a cell (the sensor's view of the map).
    pub fn tick(&mut self, action: Action, passable: impl Fn(Cell) -> bool) -> TickOutcome {
        let mut out = TickOutcome::default();
        if !self.active {
            return out;
        }
        if self.busy > 0 {
            self.busy -= 1;
            out.scan_finished = self.busy == 0;
        } else {
            out.decided = true;
            self.steps += 1;
            match action {
                Action::Move(dir) => match self.dims.step(self.pos, dir) {
                    Some(to) if passable(to) => self.pos = to,
                    _ => out.bumped = true,
                },
                Action::Scan => {
                    self.busy = self.scan_ticks - 1;
                    out.scan_finished = self.scan_ticks == 1;
                }
            }
        }
        self.battery -= self.drain_per_tick;
        if self.battery <= 0.0 {
            self.battery = 0.0;
            self.active = false;
            self.busy = 0;
            out.exhausted = true;
        }
        out
    }

    /// One tick where the body is moved by someone else (a person or an autopilot, the agent
    /// following GPS): no decision, no move, no scan; the battery drains as the world's rules
    /// say, the model standing in for a real battery gauge. True when it ran out now.
    pub fn hold(&mut self) -> bool {
        if !self.active {
            return false;
        }
        self.battery -= self.drain_per_tick;
        if self.battery <= 0.0 {
            self.battery = 0.0;
            self.active = false;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use xface_protocol::scenario::ScenarioFile;
    use xface_scenarios::World;
    use xface_scenarios::sensor::{Reading, Sensor, SimSensor};
    use xface_scenarios::world::Event;

    fn one_agent(kind: AgentKind) -> Scenario {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/eval/A.toml");
        let mut s = ScenarioFile::load(path).unwrap().resolve_seeded(3);
        s.agents = vec![kind];
        s
    }

    /// Same seed, same actions: the body and the world's agent agree tick by tick, and the
    /// sensor reports as many cells as the world's scan.
    #[test]
    fn body_follows_the_world_rules() {
        for kind in AgentKind::ALL {
            let scenario = one_agent(kind);
            let seed = 11;
            let mut world = World::new(scenario.clone(), seed).unwrap();
            let mut sensor = SimSensor::new(&scenario, seed, kind, 0).unwrap();
            let mut body = Body::new(&scenario, kind, world.map().base);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let mut readings: Vec<Reading> = Vec::new();
            for _ in 0..world.mission_ticks() {
                let action = Action::ALL[rng.random_range(0..Action::COUNT)];
                let out = body.tick(action, |c| sensor.passable(c));
                let events = world.step(&[action]);
                let world_scans = events
                    .iter()
                    .filter(|e| matches!(e, Event::Scan { .. }))
                    .count();
                readings.clear();
                if out.scan_finished {
                    sensor.scan(body.pos, &mut readings);
                }
                assert_eq!(readings.len(), world_scans, "{kind:?}");
                let a = &world.agents()[0];
                assert_eq!(
                    (body.pos, body.busy, body.active, body.steps),
                    (a.pos, a.busy, a.active, a.steps)
                );
                assert!((body.battery - a.battery).abs() < 1e-12);
            }
        }
    }
}
