//! Ground truth and the [`Sensor`] trait through which an agent sees the world.
//!
//! Survivor placement lives here and nowhere else. The [`World`](crate::World) scans through
//! [`Truth::scan_into`]; an agent process gets the same view through a [`SimSensor`] built from
//! the scenario and the shared mission seed (all agents of a team share it, so they search one
//! world), with its own detection stream.

use rand::{Rng, RngExt};
use rand_chacha::ChaCha8Rng;
use xface_protocol::picture::grid::{Cell, Footprint};
use xface_protocol::picture::map::{Map, MapError};
use xface_protocol::scenario::{AgentKind, Scenario};
use xface_protocol::seed::{self, Stream};

use crate::truth::{Placement, WorldTruth};

/// One scanned cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reading {
    pub cell: Cell,
    pub detected: bool,
}

/// Where the survivors are.
#[derive(Clone, Debug, PartialEq)]
pub struct Truth {
    survivor: Vec<bool>,
    count: usize,
    /// Expected survivors per cell under the placement that drew them (`greedy-truth`'s prior).
    density: Vec<f64>,
    /// The placement's parts and, per cell, the part of its survivor (`greedy-revealed`).
    parts: Vec<Vec<f64>>,
    part_of: Vec<Option<u32>>,
}

impl Truth {
    /// Places `n` survivors uniformly over distinct free cells, from the survivors stream of
    /// `seed` (never the map's, so the core's map is the world's map).
    pub fn place(map: &Map, n: usize, seed: u64) -> Self {
        Self::place_with(map, n, &Placement::Uniform, seed)
    }

    /// Places `n` survivors by `placement` (uniform draws exactly as [`Truth::place`]).
    pub fn place_with(map: &Map, n: usize, placement: &Placement, seed: u64) -> Self {
        let mut rng = seed::rng(seed, Stream::Survivors);
        let placed = crate::truth::place(map, n, placement, &mut rng);
        let mut survivor = vec![false; map.dims.cells()];
        for &i in &placed.cells {
            survivor[i] = true;
        }
        Truth {
            survivor,
            count: placed.cells.len(),
            density: placed.density,
            parts: placed.parts,
            part_of: placed.part_of,
        }
    }

    /// Expected survivors per cell under the placement (row-major).
    pub fn density(&self) -> &[f64] {
        &self.density
    }

    /// The placement's parts (see [`crate::truth::Placed::parts`]).
    pub fn parts(&self) -> &[Vec<f64>] {
        &self.parts
    }

    /// The part of the survivor at row-major cell `i`, if one is there.
    pub fn part_of(&self, i: usize) -> Option<u32> {
        self.part_of.get(i).copied().flatten()
    }

    pub fn count(&self) -> usize {
        self.count
    }

    /// Whether the cell with row-major index `i` holds a survivor.
    pub fn has_survivor(&self, i: usize) -> bool {
        self.survivor.get(i).copied().unwrap_or(false)
    }

    /// Scans every free cell within `footprint` of `at`: an unconfirmed survivor is detected
    /// with probability `pd`, an empty cell gives a false alarm with probability `fa`.
    /// Confirmed cells report no detection.
    #[allow(clippy::too_many_arguments)]
    pub fn scan_into(
        &self,
        map: &Map,
        footprint: &Footprint,
        at: Cell,
        pd: f64,
        fa: f64,
        confirmed: &[bool],
        rng: &mut impl Rng,
        out: &mut Vec<Reading>,
    ) {
        let dims = map.dims;
        for cell in footprint.cells(dims, at) {
            let i = dims.index(cell);
            if map.obstacles[i] {
                continue;
            }
            let detected = if confirmed.get(i).copied().unwrap_or(false) {
                false
            } else if self.survivor[i] {
                rng.random_bool(pd)
            } else {
                fa > 0.0 && rng.random_bool(fa)
            };
            out.push(Reading { cell, detected });
        }
    }
}

/// How an agent senses its surroundings: a real thermal/acoustic sensor on a device, or the
/// simulation.
pub trait Sensor {
    /// Actively scans around `at`, appending one reading per free cell in range to `out`.
    fn scan(&mut self, at: Cell, out: &mut Vec<Reading>);
    /// Whether the agent can stand on `cell` (on the grid and passable for it).
    fn passable(&self, cell: Cell) -> bool;
    /// Tells the sensor a cell is confirmed (its survivor found), so it is not reported again.
    fn mark_confirmed(&mut self, cell: Cell);
}

/// The simulated sensor of one agent.
#[derive(Clone, Debug)]
pub struct SimSensor {
    map: Map,
    truth: Truth,
    footprint: Footprint,
    pd: f64,
    fa: f64,
    flying: bool,
    confirmed: Vec<bool>,
    rng: ChaCha8Rng,
}

impl SimSensor {
    /// The sensor of agent `agent_index` of a `kind` in `scenario` with mission `seed`.
    pub fn new(
        scenario: &Scenario,
        seed: u64,
        kind: AgentKind,
        agent_index: u64,
    ) -> Result<Self, MapError> {
        Self::with_truth(
            scenario,
            &WorldTruth::nominal(scenario),
            seed,
            kind,
            agent_index,
        )
    }

    /// The sensor in a world whose truth differs from the team's nominal model.
    pub fn with_truth(
        scenario: &Scenario,
        world: &WorldTruth,
        seed: u64,
        kind: AgentKind,
        agent_index: u64,
    ) -> Result<Self, MapError> {
        let map = Map::generate(scenario, seed)?;
        let truth = Truth::place_with(&map, scenario.survivors as usize, &world.placement, seed);
        let cells = map.dims.cells();
        Ok(SimSensor {
            truth,
            footprint: Footprint::new(scenario.scan_range),
            pd: world.detection_prob_of(kind),
            fa: world.false_alarm_prob,
            flying: scenario.kind_params(kind).flying,
            confirmed: vec![false; cells],
            rng: seed::rng(seed::derive(seed, agent_index), Stream::Sensing),
            map,
        })
    }

    pub fn map(&self) -> &Map {
        &self.map
    }
}

impl Sensor for SimSensor {
    fn scan(&mut self, at: Cell, out: &mut Vec<Reading>) {
        self.truth.scan_into(
            &self.map,
            &self.footprint,
            at,
            self.pd,
            self.fa,
            &self.confirmed,
            &mut self.rng,
            out,
        );
    }

    fn passable(&self, cell: Cell) -> bool {
        self.map.dims.contains(cell) && (self.flying || self.map.is_free(cell))
    }

    fn mark_confirmed(&mut self, cell: Cell) {
        if self.map.dims.contains(cell) {
            let i = self.map.dims.index(cell);
            self.confirmed[i] = true;
        }
    }
}
