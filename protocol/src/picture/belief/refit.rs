//! EM over the scan history: the sensor's refit, the prior's online Newton steps, and the
//! learned prior weighed against the nominal one by the scans' evidence.

use super::config::{FA_RANGE, PD_RANGE};
use super::odds::{log_mixture, logistic};
use super::survivor_prior::{
    FEATURES, MAX_PRIOR, NEAR_CONFIRMED, PriorData, accumulate_prior_step_masked, newton_update,
    prior_map_offset,
};
use super::team::{Belief, Mode};
use super::told::SoftCounts;
use crate::picture::shared::Picture;

impl Belief {
    /// The near-confirmed feature: confirmed cells, plus pending detections weighted by their
    /// posterior when configured.
    pub(super) fn refresh_near(&mut self, pic: &Picture) {
        if !self.config.pending_evidence {
            // The feature already holds `near_base` (kept by `add_near_confirmed`).
            return;
        }
        let ratios = self.log_ratios();
        let mut near = self.near_base.clone();
        for &i in &self.scanned {
            let i = i as usize;
            if self.pos[i] != [0; 3] && !pic.confirmed[i] {
                let r = self.posterior(i, &ratios);
                if r > 0.05 {
                    self.spread(self.dims.cell(i), r, &mut near);
                }
            }
        }
        for (x, v) in self.features.iter_mut().zip(near) {
            x[NEAR_CONFIRMED] = v;
        }
    }

    /// Refits when enough new scans arrived since the last refit; `true` when it did (the
    /// heat of any cell may then have changed).
    pub fn maybe_refit(&mut self, pic: &mut Picture) -> bool {
        let early = self.config.refit_on_find > 0
            && self.new_find
            && self.since_refit >= self.config.refit_on_find;
        if self.mode != Mode::Adaptive || (self.since_refit < self.config.refit_every && !early) {
            return false;
        }
        self.refit(pic);
        true
    }

    /// EM: re-estimates the sensor (and adapts the prior), then rewrites every cell's heat.
    pub fn refit(&mut self, pic: &mut Picture) {
        if self.mode != Mode::Adaptive {
            return;
        }
        self.since_refit = 0;
        self.new_find = false;
        self.refits += 1;
        let s_pd = self.config.pd_strength.max(1e-6);
        let s_fa = self.config.fa_strength.max(1e-6);
        let fa0 = self.nominal.fa.max(self.config.fa_floor);
        let mut counts = SoftCounts::default();
        // The prior holds still until `refresh_prior`: its log odds are taken once for every
        // E-step and the prior's labels, not once per cell and pass.
        let logits = self.scanned_prior_logits();
        for _ in 0..self.config.em_rounds.max(1) {
            let ratios = self.log_ratios();
            let mut hit = [0.0; 3];
            let mut looks = [0.0; 3];
            let (mut false_pos, mut empty_looks) = (0.0, 0.0);
            for (&i, &logit) in self.scanned.iter().zip(&logits) {
                let i = i as usize;
                let r = self.posterior_at_logit(i, logit, &ratios);
                for k in 0..3 {
                    let (p, n) = (f64::from(self.pos[i][k]), f64::from(self.neg[i][k]));
                    hit[k] += r * p;
                    looks[k] += r * (p + n);
                    false_pos += (1.0 - r) * p;
                    empty_looks += (1.0 - r) * (p + n);
                }
            }
            for k in 0..3 {
                let pd = (s_pd * self.nominal.pd[k] + hit[k]) / (s_pd + looks[k]);
                self.estimate.pd[k] = pd.clamp(PD_RANGE.0, PD_RANGE.1);
            }
            let fa = (s_fa * fa0 + false_pos) / (s_fa + empty_looks);
            self.estimate.fa = fa.clamp(FA_RANGE.0, FA_RANGE.1);
            self.fa_confirm = self.upper_fa(self.estimate.fa, s_fa + empty_looks);
            counts = SoftCounts {
                hit,
                looks,
                false_pos,
                empty_looks,
            };
        }
        self.refresh_near(pic);
        if self.config.adapt_prior {
            // The labels are the scanned cells' posteriors under the refitted sensor and the
            // prior as it stood: the same for every step.
            let labels = self.prior_labels(&logits);
            for _ in 0..self.config.prior_steps.max(1) {
                self.adapt_prior(&labels);
            }
        }
        self.refresh_prior();
        self.weigh_told(&counts);
        self.rewrite_heat_weighed(pic);
    }

    /// Per cell, the label of the prior's step: a scanned free cell's posterior with weight 1,
    /// `(0, 0)` for every other cell. `logits` are the scanned cells' prior log odds
    /// ([`Belief::scanned_prior_logits`]).
    pub(super) fn prior_labels(&self, logits: &[f64]) -> Vec<(f64, f64)> {
        let ratios = self.log_ratios();
        let mut labels = vec![(0.0, 0.0); self.prior.len()];
        for (&i, &logit) in self.scanned.iter().zip(logits) {
            let i = i as usize;
            if self.free[i] && (self.pos[i] != [0; 3] || self.neg[i] != [0; 3]) {
                labels[i] = (self.posterior_at_logit(i, logit, &ratios), 1.0);
            }
        }
        labels
    }

    /// One damped Newton step of the prior weights on the scanned cells' posteriors
    /// ([`Belief::prior_labels`]).
    pub(super) fn adapt_prior(&mut self, labels: &[(f64, f64)]) {
        let data = PriorData {
            features: &self.features,
            free: &self.free,
            expected: self.expected,
            labels,
            offset: &self.area,
        };
        let mut grad = [0.0; FEATURES];
        let mut fisher = [0.0; FEATURES * FEATURES];
        let mut pi = Vec::new();
        let mask = self.config.adapt_mask & ((1 << FEATURES) - 1);
        accumulate_prior_step_masked(
            &data,
            &self.model.weights,
            mask,
            false,
            &mut pi,
            &mut grad,
            &mut fisher,
        );
        // A frozen weight: no gradient, no coupling, unit curvature, so its step is 0.
        for j in 0..FEATURES {
            if self.config.adapt_mask & (1 << j) == 0 {
                grad[j] = 0.0;
                for k in 0..FEATURES {
                    fisher[j * FEATURES + k] = 0.0;
                    fisher[k * FEATURES + j] = 0.0;
                }
                fisher[j * FEATURES + j] = 1.0;
            }
        }
        self.model.weights = newton_update(
            &self.model.weights,
            &self.shipped.weights,
            &grad,
            &fisher,
            self.config.prior_pull,
            1.0,
        );
    }

    pub(super) fn refresh_prior(&mut self) {
        if self.mode != Mode::Adaptive {
            return;
        }
        let mut prior = std::mem::take(&mut self.prior);
        prior_map_offset(
            &self.features,
            &self.free,
            &self.model.weights,
            &self.area,
            self.expected,
            &mut prior,
        );
        self.prior = prior;
        self.weigh_against_nominal();
    }

    /// Mixes the nominal prior (uniform, expecting `E`) into the learned one in `prior`, each
    /// weighed by the evidence of the team's own scans ([`Belief::learned_share`]).
    ///
    /// The learned prior is a hypothesis about the area; the nominal model is the other. A
    /// prior that departs from uniform costs search time wherever the world is uniform (on
    /// D, 1.3 pt of `audc_2h` in 400 paired runs, RESULTS.md), so the team departs only as far
    /// as its scans bear out: the share is the posterior probability of the learned prior,
    /// `sigmoid(log odds + ln L(learned) - ln L(nominal) - penalty)`, with `L` the likelihood
    /// of every own-scanned cell's counts under that prior (per cell `pi A + (1 - pi) B`) and
    /// a BIC-style penalty for the weights fitted online ([`BeliefConfig::fit_penalty`]). Both
    /// likelihoods use the same sensor estimates, so the sensor's own term cancels.
    fn weigh_against_nominal(&mut self) {
        if !self.config.weigh_nominal {
            self.learned_share = 1.0;
            return;
        }
        let free = self.free.iter().filter(|&&f| f).count();
        if free == 0 {
            return;
        }
        let uniform = (self.expected.max(0.0) / free as f64).min(MAX_PRIOR);
        let ratios = self.log_ratios();
        // The nominal prior: uniform, or on a real area its occupancy weighed against uniform
        // by the same evidence (a map's occupancy is a hypothesis too: people may have fled
        // into the streets), with `area_log_odds` as its prior odds.
        let area_nominal = (!self.area.is_empty()).then(|| {
            let mut occupancy = Vec::new();
            let zero = [0.0; FEATURES];
            prior_map_offset(
                &self.features,
                &self.free,
                &zero,
                &self.area,
                self.expected,
                &mut occupancy,
            );
            let mut z = self.config.area_log_odds;
            for &i in &self.scanned {
                let i = i as usize;
                if self.free[i] {
                    let llr = self.llr_by(i, |k| ratios[k].0, |k| ratios[k].1);
                    z += log_mixture(occupancy[i], llr) - log_mixture(uniform, llr);
                }
            }
            let share = logistic(z);
            for (o, &f) in occupancy.iter_mut().zip(&self.free) {
                if f {
                    *o = share * *o + (1.0 - share) * uniform;
                }
            }
            occupancy
        });
        let nominal_at = |i: usize| area_nominal.as_ref().map_or(uniform, |n| n[i]);
        let (mut delta, mut cells) = (0.0, 0u32);
        for &i in &self.scanned {
            let i = i as usize;
            if !self.free[i] {
                continue;
            }
            let llr = self.llr_by(i, |k| ratios[k].0, |k| ratios[k].1);
            delta += log_mixture(self.prior[i], llr) - log_mixture(nominal_at(i), llr);
            cells += 1;
        }
        let online = if self.config.adapt_prior {
            (self.config.adapt_mask & ((1 << FEATURES) - 1)).count_ones()
        } else {
            0
        };
        let penalty =
            self.config.fit_penalty * f64::from(online) * f64::from(cells.max(1)).ln() / 2.0;
        let z = self.config.learned_log_odds + delta - penalty;
        let share = logistic(z);
        self.learned_share = share;
        for (i, (p, &f)) in self.prior.iter_mut().zip(&self.free).enumerate() {
            if f {
                *p = share * *p + (1.0 - share) * nominal_at(i);
            }
        }
    }
}
