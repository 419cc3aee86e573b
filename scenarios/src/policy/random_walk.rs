//! The paper's baseline: a random walk with a strict non-revisit rule over the team's visited
//! cells, scanning once at every cell an agent is first to enter.
//!
//! When every neighbour is visited the agent walks the shortest path to the nearest unvisited
//! cell. Once the team has visited every reachable cell the visited set is cleared and a new
//! pass starts (the paper leaves this open; without it the walk would stop scanning and leave
//! pending detections unconfirmed for the rest of the mission).

use rand::seq::IndexedRandom;
use rand_chacha::ChaCha8Rng;
use xface_protocol::picture::grid::{Action, Cell, Direction};
use xface_protocol::seed::{self, Stream};

use super::searcher::{MissionStart, Policy};
use crate::knowledge::Observation;
use crate::path::PathFinder;

#[derive(Clone, Debug)]
pub struct RandomWalk {
    rng: ChaCha8Rng,
    visited: Vec<bool>,
    scan_here: Vec<bool>,
    paths: Vec<Vec<Direction>>,
    finder: PathFinder,
}

impl Default for RandomWalk {
    fn default() -> Self {
        Self {
            rng: seed::rng(0, Stream::Policy),
            visited: Vec::new(),
            scan_here: Vec::new(),
            paths: Vec::new(),
            finder: PathFinder::default(),
        }
    }
}

impl Policy for RandomWalk {
    fn name(&self) -> String {
        "random-walk".into()
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        self.rng = seed::rng(m.seed, Stream::Policy);
        self.visited = vec![false; m.map.dims.cells()];
        let n = m.scenario.agents.len();
        self.scan_here = vec![false; n];
        self.paths = vec![Vec::new(); n];
        // The first agent claims the base cell it stands on.
        self.visited[m.map.dims.index(m.map.base)] = true;
        if let Some(first) = self.scan_here.first_mut() {
            *first = true;
        }
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        let map = obs.map;
        let dims = map.dims;
        for (i, agent) in obs.agents.iter().enumerate() {
            if !agent.needs_action() {
                continue;
            }
            if std::mem::take(&mut self.scan_here[i]) {
                actions[i] = Action::Scan;
                continue;
            }
            let passable = |c: Cell| agent.flying() || map.is_free(c);
            let mut fresh = [Direction::North; 4];
            let mut n_fresh = 0;
            for d in Direction::ALL {
                if let Some(c) = dims.step(agent.pos, d)
                    && passable(c)
                    && !self.visited[dims.index(c)]
                {
                    fresh[n_fresh] = d;
                    n_fresh += 1;
                }
            }
            let chosen = if let Some(&d) = fresh[..n_fresh].choose(&mut self.rng) {
                self.paths[i].clear();
                Some(d)
            } else {
                if self.paths[i].is_empty() {
                    self.plan_to_nearest_unvisited(obs, i);
                }
                self.paths[i].pop()
            };
            match chosen {
                Some(d) => {
                    let arriving = self.paths[i].is_empty();
                    if let Some(to) = dims.step(agent.pos, d) {
                        let ti = dims.index(to);
                        if arriving && !self.visited[ti] {
                            self.visited[ti] = true;
                            self.scan_here[i] = true;
                        }
                    }
                    actions[i] = Action::Move(d);
                }
                // Nothing left to visit right now: scan in place.
                None => actions[i] = Action::Scan,
            }
        }
    }
}

impl RandomWalk {
    fn plan_to_nearest_unvisited(&mut self, obs: &Observation<'_>, i: usize) {
        let agent = &obs.agents[i];
        let map = obs.map;
        self.finder.search(map, agent.pos, agent.flying());
        let nearest = |visited: &[bool], finder: &PathFinder| {
            (0..map.dims.cells())
                .filter(|&c| !visited[c] && (agent.flying() || !map.obstacles[c]))
                .filter(|&c| finder.dist(c) != u32::MAX)
                .min_by_key(|&c| finder.dist(c))
        };
        let mut target = nearest(&self.visited, &self.finder);
        if target.is_none() {
            // Everything visited: start a new pass from here.
            self.visited.iter_mut().for_each(|v| *v = false);
            for a in obs.agents {
                self.visited[map.dims.index(a.pos)] = true;
            }
            target = nearest(&self.visited, &self.finder);
        }
        if let Some(t) = target {
            self.finder
                .path_to(map, map.dims.cell(t), &mut self.paths[i]);
        }
    }
}
