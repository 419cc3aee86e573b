//! The [`Belief`]: its state, how it is built, the report path ([`Belief::apply`]) and what
//! other teams share with it.

use serde::{Deserialize, Serialize};

use super::config::{BeliefConfig, FA_RANGE, PD_RANGE, SensorEstimate};
use super::survivor_prior::{
    FEATURES, MAX_PRIOR, MAX_WEIGHT, NEAR_CONFIRMED, NEAR_RADIUS, NEAR_SIGMA, PriorModel,
    map_features,
};
use crate::picture::confirm::ConfirmRule;
use crate::picture::grid::{Cell, Dims};
use crate::picture::map::Map;
use crate::picture::shared::{Picture, ScanEffect};
use crate::scenario::{AgentKind, Scenario};

/// Whether the belief learns or keeps what it is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// Calibrates the sensor and adapts the prior from the scans.
    Adaptive,
    /// Keeps the given sensor values and prior (the evaluation ceiling).
    Fixed,
}

/// The team's belief about the area: sensor estimates, survivor prior and per-kind scan
/// counts. It writes the posterior into a [`Picture`]'s heat.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Belief {
    pub(super) mode: Mode,
    pub(super) config: BeliefConfig,
    pub(super) dims: Dims,
    pub(super) free: Vec<bool>,
    pub(super) expected: f64,
    pub(super) nominal: SensorEstimate,
    pub(super) estimate: SensorEstimate,
    pub(super) shipped: PriorModel,
    pub(super) model: PriorModel,
    pub(super) features: Vec<[f32; FEATURES]>,
    /// "Near confirmed" from confirmed cells alone (features hold it plus pending evidence).
    pub(super) near_base: Vec<f32>,
    pub(super) prior: Vec<f64>,
    /// Per cell and kind: positives and negatives.
    pub(super) pos: Vec<[u32; 3]>,
    pub(super) neg: Vec<[u32; 3]>,
    /// Cells with at least one scan, in first-scan order.
    pub(super) scanned: Vec<u32>,
    pub(super) since_refit: u32,
    pub(super) refits: u64,
    /// Per cell, the scans other teams reported (summed over teams, each team's count its
    /// largest running total): their negatives enter the posterior but not the sensor refit,
    /// whose estimates are this team's own. Their positives do not: a cell another team
    /// detected and has not confirmed yet is that team's to confirm (it comes back for it), and
    /// counting its positive here sent this team's agents across the map to the same cell
    /// (in process, `teams-shared` on `deploy/teams-a.toml`: 0.425 with remote positives,
    /// 0.440 without; see RESULTS.md). Its confirmation arrives by `confirm_remote`. Empty until the first remote scan. Not serialised: it
    /// is derived from the shared log (re-folded after a restart), and leaving it out keeps
    /// the snapshot layout unchanged.
    #[serde(skip)]
    pub(super) remote: Vec<CellCounts>,
    /// A cell got its first positive since the last refit (not serialised: derived).
    #[serde(skip)]
    pub(super) new_find: bool,
    /// The learned prior's share of `prior` against the nominal one, as last weighed.
    pub(super) learned_share: f64,
    /// The false-alarm rate confirmation judges by ([`BeliefConfig::confirm_fa_z`]).
    pub(super) fa_confirm: f64,
    /// The told sensor's log odds against the learned one as of the last refit (before it:
    /// [`BeliefConfig::told_log_odds`]).
    pub(super) told_z: f64,
    /// Per cell, its term in `told_z` (empty before the first refit): a cell scanned since has
    /// it replaced by its current one.
    pub(super) told_terms: Vec<f64>,
    /// A real area's occupancy as a log-weight per cell (`ln(occupancy / mean)`), added to the
    /// prior's scores; empty for a generated map or with `area_prior` off.
    pub(super) area: Vec<f64>,
    /// Per cell, what a person established on the ground ([`Belief::witness`]): `Some(true)`
    /// someone is there, `Some(false)` nobody is. Empty until the first word.
    pub(super) witnessed: Vec<Option<bool>>,
}

/// One cell's scan counts by agent kind: what a team shares of its map.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CellCounts {
    pub pos: [u32; 3],
    pub neg: [u32; 3],
}

impl CellCounts {
    /// All scans of the cell.
    pub fn total(&self) -> u32 {
        self.pos
            .iter()
            .chain(&self.neg)
            .fold(0u32, |a, &b| a.saturating_add(b))
    }

    /// Element-wise maximum: merging two copies of one team's running totals.
    pub fn max(self, other: Self) -> Self {
        let m = |a: [u32; 3], b: [u32; 3]| std::array::from_fn(|k| a[k].max(b[k]));
        Self {
            pos: m(self.pos, other.pos),
            neg: m(self.neg, other.neg),
        }
    }

    /// Element-wise saturating sum: counts of different teams add up.
    pub fn plus(self, other: Self) -> Self {
        let s = |a: [u32; 3], b: [u32; 3]| std::array::from_fn(|k| a[k].saturating_add(b[k]));
        Self {
            pos: s(self.pos, other.pos),
            neg: s(self.neg, other.neg),
        }
    }
}

/// `ln(occupancy_i / mean)` over the free cells (a cell of weight 0 at a millionth of the
/// largest, so nowhere is ruled out); empty when the grid does not fit or weighs nothing.
fn area_offsets(occupancy: &[f64], free: &[bool]) -> Vec<f64> {
    if occupancy.len() != free.len() {
        return Vec::new();
    }
    let weights = || {
        occupancy
            .iter()
            .zip(free)
            .filter(|(w, f)| **f && w.is_finite())
            .map(|(w, _)| w.max(0.0))
    };
    let largest = weights().fold(0.0f64, f64::max);
    let count = weights().count();
    if largest <= 0.0 || count == 0 {
        return Vec::new();
    }
    let floor = largest * 1e-6;
    let mean = weights().map(|w| w.max(floor)).sum::<f64>() / count as f64;
    occupancy
        .iter()
        .zip(free)
        .map(|(&w, &f)| {
            if f && w.is_finite() {
                (w.max(floor) / mean).ln()
            } else {
                0.0
            }
        })
        .collect()
}

pub(super) fn kind_index(kind: AgentKind) -> usize {
    kind as usize
}

impl Belief {
    /// The adaptive belief of a mission: nominal sensor values from `scenario`, the survivor
    /// prior from `model`.
    pub fn adaptive(
        scenario: &Scenario,
        map: &Map,
        model: &PriorModel,
        config: BeliefConfig,
    ) -> Self {
        let nominal = SensorEstimate {
            pd: AgentKind::ALL.map(|k| scenario.detection_prob_of(k)),
            fa: scenario.false_alarm_prob,
        };
        let mut b = Self::build(
            Mode::Adaptive,
            config,
            map,
            scenario.expected_survivors,
            nominal,
        );
        b.shipped = model.clone();
        b.model = model.clone();
        b.estimate = SensorEstimate {
            pd: nominal.pd.map(|p| p.clamp(PD_RANGE.0, PD_RANGE.1)),
            fa: nominal
                .fa
                .max(config.fa_floor)
                .clamp(FA_RANGE.0, FA_RANGE.1),
        };
        b.fa_confirm = b.upper_fa(b.estimate.fa, config.fa_strength);
        if config.area_prior
            && let Some(grid) = &scenario.grid
        {
            b.area = area_offsets(&grid.occupancy, &b.free);
        }
        b.refresh_prior();
        b
    }

    /// A belief that keeps `prior` (per cell) and the sensor values `pd` (per kind) and `fa`.
    pub fn fixed(map: &Map, prior: Vec<f64>, pd: [f64; 3], fa: f64) -> Self {
        let sensor = SensorEstimate { pd, fa };
        let mut b = Self::build(
            Mode::Fixed,
            BeliefConfig::default(),
            map,
            prior.iter().sum(),
            sensor,
        );
        b.estimate = SensorEstimate {
            pd: pd.map(|p| p.clamp(PD_RANGE.0, PD_RANGE.1)),
            fa: fa.clamp(1e-12, FA_RANGE.1),
        };
        // A fixed belief is told its sensor: nothing to be uncertain about.
        b.fa_confirm = b.estimate.fa;
        b.load_prior(&prior);
        b
    }

    /// Replaces a fixed belief's prior (per cell; ignored unless one value per cell) and
    /// rewrites the heat of every free unconfirmed cell in `pic`: an evaluation ceiling that
    /// is told more of the truth during the mission (`greedy-revealed`). An adaptive belief
    /// keeps its own prior (it is the fit's to change).
    pub fn set_prior(&mut self, pic: &mut Picture, prior: &[f64]) {
        if self.mode != Mode::Fixed || prior.len() != self.prior.len() {
            return;
        }
        self.expected = prior.iter().sum();
        self.load_prior(prior);
        self.rewrite_heat(pic);
    }

    /// Copies `prior` (same length) into the free cells, clamped to a probability.
    fn load_prior(&mut self, prior: &[f64]) {
        if prior.len() != self.prior.len() {
            return;
        }
        for ((o, &p), &f) in self.prior.iter_mut().zip(prior).zip(&self.free) {
            *o = if f && p.is_finite() {
                p.clamp(0.0, MAX_PRIOR)
            } else {
                0.0
            };
        }
    }

    /// Writes the posterior of every free unconfirmed cell into `pic`'s heat.
    pub(super) fn rewrite_heat(&self, pic: &mut Picture) {
        self.write_heat(pic, None);
    }

    /// [`Belief::rewrite_heat`] right after a weighing of the told sensor, whose global share
    /// every cell then has (so no cell is weighed again).
    pub(super) fn rewrite_heat_weighed(&self, pic: &mut Picture) {
        self.write_heat(pic, Some(self.told_share()));
    }

    fn write_heat(&self, pic: &mut Picture, told_share: Option<f64>) {
        // Logs of both sensors and each cell's prior log odds taken once for the pass.
        let ratios = self.log_ratios();
        let told = self.told_ratios();
        for i in 0..self.prior.len() {
            if self.free[i] && !pic.confirmed[i] {
                let p = self.prior[i];
                let logit = if p <= 0.0 {
                    f64::NEG_INFINITY
                } else {
                    (p / (1.0 - p)).ln()
                };
                let learned = self.posterior_at_logit(i, logit, &ratios);
                pic.heat[i] = self.mix_told_with(i, learned, told_share, || {
                    self.posterior_at_logit(i, logit, &told)
                });
            }
        }
    }

    fn build(
        mode: Mode,
        config: BeliefConfig,
        map: &Map,
        expected: f64,
        nominal: SensorEstimate,
    ) -> Self {
        let n = map.dims.cells();
        let free: Vec<bool> = map.obstacles.iter().map(|&o| !o).collect();
        let features = match mode {
            Mode::Adaptive => map_features(map),
            Mode::Fixed => Vec::new(),
        };
        Self {
            mode,
            config,
            dims: map.dims,
            free,
            expected,
            nominal,
            estimate: nominal,
            shipped: PriorModel::default(),
            model: PriorModel::default(),
            features,
            near_base: vec![0.0; n],
            prior: vec![0.0; n],
            pos: vec![[0; 3]; n],
            neg: vec![[0; 3]; n],
            scanned: Vec::new(),
            since_refit: 0,
            refits: 0,
            remote: Vec::new(),
            new_find: false,
            learned_share: 1.0,
            fa_confirm: nominal.fa,
            told_z: config.told_log_odds,
            told_terms: Vec::new(),
            area: Vec::new(),
            witnessed: Vec::new(),
        }
    }

    /// A fresh picture whose heat is this belief's prior, confirming by `rule`.
    pub fn picture(&self, map: &Map, rule: ConfirmRule) -> Picture {
        let mut pic = Picture::new(map, 0.0, rule);
        pic.heat.clone_from(&self.prior);
        pic
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The current sensor estimates.
    pub fn estimate(&self) -> SensorEstimate {
        self.estimate
    }

    /// The nominal sensor values (the scenario's top level).
    pub fn nominal(&self) -> SensorEstimate {
        self.nominal
    }

    /// The current detection probability of a `kind` agent's scans.
    pub fn pd(&self, kind: AgentKind) -> f64 {
        self.estimate.pd[kind_index(kind)]
    }

    /// The prior model in use (adapted online) and its anchor, the weights the online steps
    /// pull towards: the shipped model, or the region prior last set by [`Belief::set_anchor`].
    pub fn prior_model(&self) -> (&PriorModel, &PriorModel) {
        (&self.model, &self.shipped)
    }

    /// Per cell features (the near-confirmed slot as of now; empty for a fixed belief).
    pub fn features(&self) -> &[[f32; FEATURES]] {
        &self.features
    }

    /// Free cells (row-major).
    pub fn free(&self) -> &[bool] {
        &self.free
    }

    /// The prior count of survivors `E`.
    pub fn expected(&self) -> f64 {
        self.expected
    }

    /// The current prior per cell.
    pub fn prior(&self) -> &[f64] {
        &self.prior
    }

    /// The learned prior's share of the prior in use, the rest being the nominal (uniform)
    /// prior: the posterior probability, given the team's scans, that the learned prior and not
    /// the nominal one describes the area ([`BeliefConfig::weigh_nominal`]). 1 for a fixed
    /// belief or with the weighing off.
    pub fn learned_share(&self) -> f64 {
        self.learned_share
    }

    /// Refits so far.
    pub fn refits(&self) -> u64 {
        self.refits
    }

    /// Free cells with at least one own scan: the labels of the online prior fit (other
    /// teams' scans are theirs), so a team prior's Eq. 3 sample count.
    pub fn labelled_cells(&self) -> u64 {
        self.scanned
            .iter()
            .filter(|&&i| self.free.get(i as usize).copied().unwrap_or(false))
            .count() as u64
    }

    /// Moves the anchor of the online prior (the weights its Newton steps pull towards, at
    /// first the shipped model) to `weights`: a region merge of the teams' adapted priors
    /// (`xface-core --team`). Like federated averaging, the adapted weights restart from the
    /// anchor and take [`BeliefConfig::prior_steps`] steps on this team's own scans, so the
    /// prior is the team's fit under the region's pull; then the prior and the heat of every
    /// free unconfirmed cell are rewritten, as at a refit. Sensor estimates, the refit count
    /// and the shipped model's version stay: setting an anchor is no refit, so it never makes
    /// a team publish a new prior by itself (which would make every other team merge again,
    /// and so on). Returns `false`, changing nothing, for a fixed belief or a non-finite weight.
    pub fn set_anchor(&mut self, pic: &mut Picture, weights: [f64; FEATURES]) -> bool {
        if self.mode != Mode::Adaptive || weights.iter().any(|w| !w.is_finite()) {
            return false;
        }
        let weights = weights.map(|w| w.clamp(-MAX_WEIGHT, MAX_WEIGHT));
        self.shipped.weights = weights;
        self.model.weights = weights;
        if self.config.adapt_prior {
            let labels = self.prior_labels(&self.scanned_prior_logits());
            for _ in 0..self.config.prior_steps.max(1) {
                self.adapt_prior(&labels);
            }
        }
        self.refresh_prior();
        self.rewrite_heat(pic);
        true
    }

    /// Folds one scanned cell into the belief and `pic`: the picture counts the scan, its heat
    /// becomes this belief's posterior, and the cell is confirmed when the picture's
    /// [`ConfirmRule`] holds for that posterior (the sensor model as estimated now).
    pub fn apply(
        &mut self,
        pic: &mut Picture,
        cell: Cell,
        kind: AgentKind,
        detected: bool,
    ) -> ScanEffect {
        let k = kind_index(kind);
        let Some(i) = pic.record(cell, detected) else {
            return ScanEffect::Ignored;
        };
        if self.pos[i] == [0; 3] && self.neg[i] == [0; 3] {
            self.scanned.push(i as u32);
        }
        if detected {
            self.new_find |= self.pos[i] == [0; 3];
            self.pos[i][k] = self.pos[i][k].saturating_add(1);
        } else {
            self.neg[i][k] = self.neg[i][k].saturating_add(1);
        }
        let (heat, confirm) = self.heat_and_confirm(i);
        let effect = pic.settle_with(i, detected, heat, confirm);
        if effect == ScanEffect::Confirmed && self.mode == Mode::Adaptive {
            self.add_near_confirmed(cell);
        }
        self.since_refit += 1;
        effect
    }

    /// This team's own scan counts of cell `i` (row-major), what it shares with other teams.
    pub fn local_counts(&self, i: usize) -> CellCounts {
        CellCounts {
            pos: self.pos.get(i).copied().unwrap_or_default(),
            neg: self.neg.get(i).copied().unwrap_or_default(),
        }
    }

    /// The other teams' scans of cell `i` as last set by [`Belief::set_remote`].
    pub fn remote_counts(&self, i: usize) -> CellCounts {
        self.remote.get(i).copied().unwrap_or_default()
    }

    /// Sets the other teams' total scans of `cell` (replacing the previous total, so it is
    /// idempotent) and rewrites the cell in `pic`: its scan count becomes own plus remote scans
    /// and its heat the posterior over both (remote negatives only, see `remote`). Returns
    /// whether anything changed; off-grid cells and obstacles are ignored. Confirmation stays each team's own rule
    /// ([`Belief::confirm_remote`] takes another team's confirmations).
    pub fn set_remote(&mut self, pic: &mut Picture, cell: Cell, total: CellCounts) -> bool {
        if !self.dims.contains(cell) {
            return false;
        }
        let i = self.dims.index(cell);
        if !self.free[i] || self.remote_counts(i) == total {
            return false;
        }
        if self.remote.is_empty() {
            self.remote = vec![CellCounts::default(); self.free.len()];
        }
        self.remote[i] = total;
        let scans = self.local_counts(i).total().saturating_add(total.total());
        let heat = if pic.confirmed[i] {
            0.0
        } else {
            self.posterior_of(i)
        };
        pic.set_cell(cell, scans, pic.positives[i], heat, pic.confirmed[i]);
        true
    }

    /// Marks `cell` confirmed because another team confirmed it (a union of confirmations).
    /// Returns whether it was new.
    pub fn confirm_remote(&mut self, pic: &mut Picture, cell: Cell) -> bool {
        if !self.dims.contains(cell) {
            return false;
        }
        let i = self.dims.index(cell);
        if !self.free[i] || pic.confirmed[i] {
            return false;
        }
        pic.set_cell(cell, pic.scans[i], 0, 0.0, true);
        if self.mode == Mode::Adaptive {
            self.add_near_confirmed(cell);
        }
        true
    }

    pub(super) fn add_near_confirmed(&mut self, cell: Cell) {
        let mut base = std::mem::take(&mut self.near_base);
        self.spread(cell, 1.0, &mut base);
        for (x, &b) in self.features.iter_mut().zip(&base) {
            x[NEAR_CONFIRMED] = x[NEAR_CONFIRMED].max(b);
        }
        self.near_base = base;
    }

    /// Adds `weight` times the kernel around `cell` (not at it) into `near`, saturating at 3:
    /// a dense cluster says "here", a bigger number says no more.
    pub(super) fn spread(&self, cell: Cell, weight: f64, near: &mut [f32]) {
        let (w, h) = (i32::from(self.dims.width), i32::from(self.dims.height));
        let (cx, cy) = (i32::from(cell.x), i32::from(cell.y));
        for dy in -NEAR_RADIUS..=NEAR_RADIUS {
            for dx in -NEAR_RADIUS..=NEAR_RADIUS {
                let (x, y) = (cx + dx, cy + dy);
                if (dx, dy) == (0, 0) || x < 0 || y < 0 || x >= w || y >= h {
                    continue;
                }
                let d2 = f64::from(dx * dx + dy * dy);
                let v = &mut near[(y * w + x) as usize];
                *v = (f64::from(*v) + weight * (-d2 / (2.0 * NEAR_SIGMA * NEAR_SIGMA)).exp())
                    .min(3.0) as f32;
            }
        }
    }
}
