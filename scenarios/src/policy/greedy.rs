//! Bayesian greedy search on the shared heatmap.
//!
//! The value of scanning from cell `c` is the expected number of detections there,
//! `sum over free, unconfirmed f in footprint(c) of P(f) * pd`, counting only cells no other
//! agent has claimed. An agent without a plan picks the cell with the highest value per tick
//! of travel plus scan, claims its footprint, walks the shortest path there and scans. A
//! pending detection has P = 1 (no false alarms) and so draws agents back until confirmed.
//!
//! Cost per plan: one BFS plus one footprint sum per cell, `O(cells * footprint)`; plans happen
//! once per scan, not per tick.

use xface_protocol::grid::{Action, Cell, Direction, Footprint};

use super::{MissionStart, Policy};
use crate::knowledge::Observation;
use crate::path::PathFinder;

#[derive(Clone, Debug, Default)]
struct Plan {
    target: Option<Cell>,
    claim: Option<Cell>,
    path: Vec<Direction>,
}

#[derive(Clone, Debug, Default)]
pub struct Greedy {
    plans: Vec<Plan>,
    claimed: Vec<u16>,
    weight: Vec<f64>,
    finder: PathFinder,
    footprint: Option<Footprint>,
    scan_ticks: u32,
}

impl Policy for Greedy {
    fn name(&self) -> String {
        "greedy".into()
    }

    fn start(&mut self, m: &MissionStart<'_>) {
        let n = m.scenario.agents.len();
        self.plans = vec![Plan::default(); n];
        self.claimed = vec![0; m.map.dims.cells()];
        self.weight = vec![0.0; m.map.dims.cells()];
        self.footprint = Some(Footprint::new(m.scenario.scan_range));
        self.scan_ticks = m.scenario.scan_ticks();
    }

    fn decide(&mut self, obs: &Observation<'_>, actions: &mut [Action]) {
        for (i, action) in actions.iter_mut().enumerate().take(obs.agents.len()) {
            if !obs.agents[i].needs_action() {
                continue;
            }
            let pos = obs.agents[i].pos;
            if let Some(target) = self.plans[i].target {
                if pos == target {
                    self.plans[i].target = None;
                    *action = Action::Scan;
                    continue;
                }
                if let Some(d) = self.plans[i].path.pop() {
                    *action = Action::Move(d);
                    continue;
                }
            }
            *action = self.plan(obs, i);
        }
    }
}

impl Greedy {
    fn release(&mut self, dims: xface_protocol::grid::Dims, i: usize) {
        let Some(fp) = &self.footprint else { return };
        if let Some(c) = self.plans[i].claim.take() {
            for f in fp.cells(dims, c) {
                let k = dims.index(f);
                self.claimed[k] = self.claimed[k].saturating_sub(1);
            }
        }
    }

    fn plan(&mut self, obs: &Observation<'_>, i: usize) -> Action {
        let map = obs.map;
        let dims = map.dims;
        self.release(dims, i);
        let Some(fp) = &self.footprint else {
            return Action::Scan;
        };
        let agent = &obs.agents[i];
        let pic = &obs.team.picture;
        let pd = agent.detection_prob();
        for k in 0..dims.cells() {
            self.weight[k] = if self.claimed[k] == 0 && !pic.obstacles[k] && !pic.confirmed[k] {
                pic.heat[k] * pd
            } else {
                0.0
            };
        }
        self.finder.search(map, agent.pos, agent.flying());
        let scan = f64::from(self.scan_ticks);
        let mut best: Option<(f64, usize)> = None;
        for k in 0..dims.cells() {
            let d = self.finder.dist(k);
            if d == u32::MAX {
                continue;
            }
            let value: f64 = fp
                .cells(dims, dims.cell(k))
                .map(|f| self.weight[dims.index(f)])
                .sum();
            if value <= 0.0 {
                continue;
            }
            let rate = value / (f64::from(d) + scan);
            if best.is_none_or(|(r, _)| rate > r) {
                best = Some((rate, k));
            }
        }
        let Some((_, k)) = best else {
            return Action::Scan;
        };
        let target = dims.cell(k);
        for f in fp.cells(dims, target) {
            self.claimed[dims.index(f)] += 1;
        }
        let plan = &mut self.plans[i];
        plan.claim = Some(target);
        self.finder.path_to(map, target, &mut plan.path);
        match plan.path.pop() {
            Some(d) => {
                plan.target = Some(target);
                Action::Move(d)
            }
            None => Action::Scan,
        }
    }
}
