//! A cell's posterior in closed form from its per-kind counts, and the cautious posterior
//! confirmation is judged by ([`super::config::BeliefConfig::confirm_fa_z`]).

use super::config::FA_RANGE;
use super::odds::logistic;
use super::team::Belief;

impl Belief {
    /// `fa` raised by [`BeliefConfig::confirm_fa_z`] standard deviations of a Beta posterior
    /// with `looks` (pseudo-)looks behind it.
    pub(super) fn upper_fa(&self, fa: f64, looks: f64) -> f64 {
        let sd = (fa * (1.0 - fa) / (looks.max(0.0) + 1.0)).sqrt();
        (fa + self.config.confirm_fa_z.max(0.0) * sd).clamp(FA_RANGE.0, FA_RANGE.1)
    }

    /// Per kind, the log-likelihood ratio of a positive and of a negative scan under the
    /// current estimates: computed once per pass over the cells, not once per cell.
    pub(super) fn log_ratios(&self) -> [(f64, f64); 3] {
        let fa = self.estimate.fa;
        self.estimate
            .pd
            .map(|pd| ((pd / fa).ln(), ((1.0 - pd) / (1.0 - fa)).ln()))
    }

    /// The posterior of cell `i` given the log ratios of the current estimates (a pass over
    /// many cells).
    pub(super) fn posterior(&self, i: usize, ratios: &[(f64, f64); 3]) -> f64 {
        self.posterior_by(i, |k| ratios[k].0, |k| ratios[k].1)
    }

    /// The posterior of one cell, the told sensor mixed in ([`Belief::mix_told`]): only the
    /// ratios its counts need (the report path).
    pub(super) fn posterior_of(&self, i: usize) -> f64 {
        self.mix_told(i, self.posterior_with_fa(i, self.estimate.fa))
    }

    /// [`Belief::posterior_of`] under the false-alarm rate `fa` instead of the estimate's.
    pub(super) fn posterior_with_fa(&self, i: usize, fa: f64) -> f64 {
        let pd = self.estimate.pd;
        self.posterior_by(
            i,
            |k| (pd[k] / fa).ln(),
            |k| ((1.0 - pd[k]) / (1.0 - fa)).ln(),
        )
    }

    /// Each scanned cell's prior log odds, in the order of `scanned` (`-inf` where the prior
    /// is 0): what [`Belief::posterior_at_logit`] takes.
    pub(super) fn scanned_prior_logits(&self) -> Vec<f64> {
        self.scanned
            .iter()
            .map(|&i| {
                let p = self.prior[i as usize];
                if p <= 0.0 {
                    f64::NEG_INFINITY
                } else {
                    (p / (1.0 - p)).ln()
                }
            })
            .collect()
    }

    /// [`Belief::posterior`] with the prior's log odds given: the same arithmetic, bit for
    /// bit.
    pub(super) fn posterior_at_logit(&self, i: usize, logit: f64, ratios: &[(f64, f64); 3]) -> f64 {
        if let Some(present) = self.witnessed_at(i) {
            return if present { 1.0 } else { 0.0 };
        }
        if logit == f64::NEG_INFINITY {
            return 0.0;
        }
        logistic(logit + self.llr_by(i, |k| ratios[k].0, |k| ratios[k].1))
    }

    /// `logit pi_i + sum_k pos_ik hit(k) + neg_ik miss(k)`, through the logistic.
    pub(super) fn posterior_by(
        &self,
        i: usize,
        hit: impl Fn(usize) -> f64,
        miss: impl Fn(usize) -> f64,
    ) -> f64 {
        if let Some(present) = self.witnessed_at(i) {
            return if present { 1.0 } else { 0.0 };
        }
        let p = self.prior[i];
        if p <= 0.0 {
            return 0.0;
        }
        let logit = (p / (1.0 - p)).ln() + self.llr_by(i, hit, miss);
        logistic(logit)
    }

    /// The log-likelihood ratio of cell `i`'s scans, survivor against none:
    /// `sum_k pos_ik hit(k) + neg_ik miss(k)`.
    pub(super) fn llr_by(
        &self,
        i: usize,
        hit: impl Fn(usize) -> f64,
        miss: impl Fn(usize) -> f64,
    ) -> f64 {
        let mut llr = 0.0;
        let remote = self.remote.get(i).copied().unwrap_or_default();
        for k in 0..3 {
            // Adding zero remote counts leaves a single team's arithmetic exactly as it was.
            // Remote positives stay the other team's (see `remote`).
            let pos = self.pos[i][k];
            let neg = self.neg[i][k].saturating_add(remote.neg[k]);
            if pos > 0 {
                llr += f64::from(pos) * hit(k);
            }
            if neg > 0 {
                llr += f64::from(neg) * miss(k);
            }
        }
        llr
    }

    /// The posterior confirmation compares with [`ConfirmRule::posterior`](crate::picture::confirm::ConfirmRule::posterior): cell `i`'s scans
    /// under the cautious false-alarm rate, the told sensor mixed in ([`super::config::BeliefConfig::confirm_fa_z`]).
    pub fn confirm_posterior(&self, i: usize) -> f64 {
        if i >= self.prior.len() || !self.free[i] {
            return 0.0;
        }
        let cautious = self.posterior_with_fa(i, self.fa_confirm.max(self.estimate.fa));
        self.mix_told(i, cautious)
    }
}
