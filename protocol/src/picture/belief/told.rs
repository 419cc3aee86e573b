//! The told sensor model weighed against the learned one.
//!
//! The scenario file's sensor values (`detection_prob`, `false_alarm_prob`) are one hypothesis
//! about the sensor, taken exactly as told (a file's `false_alarm_prob = 0` then makes a
//! positive proof); the calibrated estimate of the refit is the other. Each cell's posterior is
//! their mixture, `w P_told + (1 - w) P_learned`, with `w` the told model's posterior
//! probability given the team's scans: `sigmoid(told_log_odds + ln L_told - ln M_learned)`.
//! `L_told` is the scans' likelihood under the told values; `M_learned` the learned model's
//! marginal likelihood, its plug-in likelihood less an Occam term (the exact Beta-Bernoulli
//! marginal of the refit's soft counts against their plug-in likelihood), so a learned model
//! that fits no better than the file loses to it as the data grow, and a file that is wrong
//! loses as soon as the scans show it (every unexplained positive, every negative on a cell
//! the told model holds a survivor). Where the file is right the belief then confirms as the
//! file's rule does; where it is wrong, as the learned rule does.
//!
//! `w` is weighed at every refit over all scanned cells; between refits a cell's own scans
//! since then update it (the cell's term is replaced by its current one), so the cell just
//! scanned is judged on all of its evidence.

use super::config::{FA_RANGE, PD_RANGE};
use super::odds::logistic;
use super::team::{Belief, Mode};

/// The refit's soft counts (the last E-step): per kind, positives and scans of cells weighed
/// by their posterior; false positives and scans of cells weighed by `1 - posterior`.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct SoftCounts {
    pub hit: [f64; 3],
    pub looks: [f64; 3],
    pub false_pos: f64,
    pub empty_looks: f64,
}

impl Belief {
    /// The told sensor: the file's values, the detection probabilities kept in range, the
    /// false-alarm rate as given (0 allowed).
    pub(super) fn told_sensor(&self) -> ([f64; 3], f64) {
        (
            self.nominal.pd.map(|p| p.clamp(PD_RANGE.0, PD_RANGE.1)),
            self.nominal.fa.clamp(0.0, FA_RANGE.1),
        )
    }

    /// `ln P(cell i's scans | sensor)`, the cell holding a survivor with its prior or not.
    pub(super) fn cell_log_lik(&self, i: usize, pd: &[f64; 3], fa: f64) -> f64 {
        let p = self.prior[i];
        let remote = self.remote.get(i).copied().unwrap_or_default();
        let (mut empty, mut held) = (0.0, 0.0);
        for (k, &pd) in pd.iter().enumerate() {
            let pos = f64::from(self.pos[i][k]);
            let neg = f64::from(self.neg[i][k].saturating_add(remote.neg[k]));
            empty += ln_power(fa, pos) + ln_power(1.0 - fa, neg);
            held += ln_power(pd, pos) + ln_power(1.0 - pd, neg);
        }
        self.given_word(i, p, empty, held)
    }

    /// A cell's log-likelihood from its two hypotheses' terms: the prior's mixture, or, where
    /// a person settled the cell ([`Belief::witness`]), the one hypothesis that holds (six
    /// positives at a cell found empty weigh heavily against a sensor that says they are rare).
    fn given_word(&self, i: usize, p: f64, empty: f64, held: f64) -> f64 {
        match self.witnessed_at(i) {
            Some(true) => held,
            Some(false) => empty,
            None => log_add_exp(ln_power(1.0 - p, 1.0) + empty, ln_power(p, 1.0) + held),
        }
    }

    /// [`Belief::cell_log_lik`] with the sensor's logs taken once ([`SensorLogs`]): the same
    /// value, bit for bit, without a `ln` of a rate per cell.
    pub(super) fn cell_log_lik_logs(&self, i: usize, logs: &SensorLogs) -> f64 {
        let p = self.prior[i];
        let remote = self.remote.get(i).copied().unwrap_or_default();
        let (mut empty, mut held) = (0.0, 0.0);
        for k in 0..3 {
            let pos = f64::from(self.pos[i][k]);
            let neg = f64::from(self.neg[i][k].saturating_add(remote.neg[k]));
            empty += times(logs.fa, pos) + times(logs.quiet, neg);
            held += times(logs.pd[k], pos) + times(logs.miss[k], neg);
        }
        self.given_word(i, p, empty, held)
    }

    /// `ln L_told - ln L_learned` of cell `i`'s scans as of now.
    fn told_cell_term(&self, i: usize) -> f64 {
        let (pd, fa) = self.told_sensor();
        self.cell_log_lik(i, &pd, fa) - self.cell_log_lik(i, &self.estimate.pd, self.estimate.fa)
    }

    /// The told model's share in cell `i`'s posterior (0 when not weighed).
    pub(super) fn told_share_at(&self, i: usize) -> f64 {
        if self.mode != Mode::Adaptive || !self.config.weigh_told || !self.free[i] {
            return 0.0;
        }
        let stored = self.told_terms.get(i).copied().unwrap_or(0.0);
        let z = self.told_z + self.told_cell_term(i) - stored;
        if z.is_nan() { 0.0 } else { logistic(z) }
    }

    /// Cell `i`'s posterior under the told sensor.
    pub(super) fn told_posterior(&self, i: usize) -> f64 {
        let (pd, fa) = self.told_sensor();
        let fa = fa.max(f64::MIN_POSITIVE);
        self.posterior_by(
            i,
            |k| (pd[k] / fa).ln(),
            |k| ((1.0 - pd[k]) / (1.0 - fa)).ln(),
        )
    }

    /// [`Belief::told_posterior`]'s log ratios, for a pass over many cells
    /// ([`Belief::posterior_at_logit`] with them is `told_posterior`, bit for bit).
    pub(super) fn told_ratios(&self) -> [(f64, f64); 3] {
        let (pd, fa) = self.told_sensor();
        let fa = fa.max(f64::MIN_POSITIVE);
        pd.map(|pd| ((pd / fa).ln(), ((1.0 - pd) / (1.0 - fa)).ln()))
    }

    /// `w P_told + (1 - w) learned` for cell `i`, `learned` its posterior under the learned
    /// sensor (point or cautious), `w` its told share as of now.
    pub(super) fn mix_told(&self, i: usize, learned: f64) -> f64 {
        match self.told_weight(i, None) {
            Some((w, told)) => mix(w, told, learned),
            None => learned,
        }
    }

    /// [`Belief::mix_told`] for a pass over many cells: the told share `w` given when known
    /// (right after a weighing every scanned cell's share is the global one, so the pass need
    /// not weigh again), and the told posterior computed by `told` only where it enters.
    pub(super) fn mix_told_with(
        &self,
        i: usize,
        learned: f64,
        w: Option<f64>,
        told: impl FnOnce() -> f64,
    ) -> f64 {
        if !self.scanned_any(i) {
            return learned;
        }
        let w = w.unwrap_or_else(|| self.told_share_at(i));
        if w > 0.0 {
            mix(w, told(), learned)
        } else {
            learned
        }
    }

    /// The heat and the confirmation posterior of cell `i` (the report path): the told share
    /// and the told posterior computed once for both.
    pub(super) fn heat_and_confirm(&self, i: usize) -> (f64, f64) {
        let learned = self.posterior_with_fa(i, self.estimate.fa);
        let cautious = self.posterior_with_fa(i, self.fa_confirm.max(self.estimate.fa));
        match self.told_weight(i, None) {
            Some((w, told)) => (mix(w, told, learned), mix(w, told, cautious)),
            None => (learned, cautious),
        }
    }

    /// Cell `i`'s told share (`known`, or weighed as of now) and told posterior; `None` when
    /// the told model does not enter: unscanned (both posteriors are the prior), or a share 0.
    fn told_weight(&self, i: usize, known: Option<f64>) -> Option<(f64, f64)> {
        if !self.scanned_any(i) {
            return None;
        }
        let w = known.unwrap_or_else(|| self.told_share_at(i));
        (w > 0.0).then(|| (w, self.told_posterior(i)))
    }

    /// Whether cell `i` has a scan of any team (else every sensor gives it its prior).
    fn scanned_any(&self, i: usize) -> bool {
        let remote = self.remote.get(i).map_or([0; 3], |c| c.neg);
        self.pos[i] != [0; 3] || self.neg[i] != [0; 3] || remote != [0; 3]
    }

    /// Weighs the told sensor against the learned one over every scanned cell (after the
    /// refit's EM, whose last soft counts are `counts`), and keeps each cell's term.
    pub(super) fn weigh_told(&mut self, counts: &SoftCounts) {
        if !self.config.weigh_told {
            return;
        }
        if self.told_terms.len() != self.free.len() {
            self.told_terms = vec![0.0; self.free.len()];
        }
        let mut z = self.config.told_log_odds;
        let (pd, fa) = self.told_sensor();
        let told = SensorLogs::of(&pd, fa);
        let learned = SensorLogs::of(&self.estimate.pd, self.estimate.fa);
        for j in 0..self.scanned.len() {
            let i = self.scanned[j] as usize;
            let term = if self.free[i] {
                self.cell_log_lik_logs(i, &told) - self.cell_log_lik_logs(i, &learned)
            } else {
                0.0
            };
            self.told_terms[i] = term;
            z += term;
        }
        z += self.learned_occam(counts);
        self.told_z = if z.is_nan() { f64::NEG_INFINITY } else { z };
    }

    /// The learned sensor's Occam term: per parameter, its plug-in log-likelihood on the soft
    /// counts less their Beta-Bernoulli marginal under the same prior the refit uses.
    fn learned_occam(&self, c: &SoftCounts) -> f64 {
        let s_pd = self.config.pd_strength.max(1e-6);
        let s_fa = self.config.fa_strength.max(1e-6);
        let fa0 = self
            .nominal
            .fa
            .max(self.config.fa_floor)
            .clamp(FA_RANGE.0, FA_RANGE.1);
        let mut occam = beta_occam(s_fa * fa0, s_fa * (1.0 - fa0), c.false_pos, c.empty_looks);
        for k in 0..3 {
            let pd0 = self.nominal.pd[k].clamp(PD_RANGE.0, PD_RANGE.1);
            occam += beta_occam(s_pd * pd0, s_pd * (1.0 - pd0), c.hit[k], c.looks[k]);
        }
        occam
    }

    /// The told sensor's share as of the last refit (before any scan: its prior odds).
    pub fn told_share(&self) -> f64 {
        if self.mode != Mode::Adaptive || !self.config.weigh_told {
            return 0.0;
        }
        logistic(self.told_z)
    }
}

/// A sensor's rates as logs (`ln pd`, `ln (1 - pd)` per kind, `ln fa`, `ln (1 - fa)`), taken
/// once for a pass over many cells.
pub(super) struct SensorLogs {
    pd: [f64; 3],
    miss: [f64; 3],
    fa: f64,
    quiet: f64,
}

impl SensorLogs {
    pub(super) fn of(pd: &[f64; 3], fa: f64) -> Self {
        Self {
            pd: pd.map(f64::ln),
            miss: pd.map(|p| (1.0 - p).ln()),
            fa: fa.ln(),
            quiet: (1.0 - fa).ln(),
        }
    }
}

/// `n ln_x`, 0 when `n` is 0: [`ln_power`] with the log taken beforehand.
fn times(ln_x: f64, n: f64) -> f64 {
    if n <= 0.0 { 0.0 } else { n * ln_x }
}

/// `w told + (1 - w) learned`, kept a probability.
fn mix(w: f64, told: f64, learned: f64) -> f64 {
    (w * told + (1.0 - w) * learned).clamp(0.0, 1.0)
}

/// `n ln x`, 0 when `n` is 0 (so `0 ln 0` is 0 and a rate of 0 with no events costs nothing).
fn ln_power(x: f64, n: f64) -> f64 {
    if n <= 0.0 { 0.0 } else { n * x.ln() }
}

/// `ln(e^a + e^b)`, exact when either is `-inf`.
fn log_add_exp(a: f64, b: f64) -> f64 {
    let m = a.max(b);
    if m == f64::NEG_INFINITY {
        return m;
    }
    // The larger term's `exp(0)` is exactly 1: one `exp` saved, the same value.
    let other = if a >= b { b } else { a };
    m + (1.0 + (other - m).exp()).ln()
}

/// `ln L(theta_hat) - ln M`: a Bernoulli rate with Beta(`a`, `b`) prior after `h` successes in
/// `n` trials (soft counts), `theta_hat` its posterior mean, `M` the exact marginal. Never
/// negative up to rounding; grows like `ln n / 2`.
pub(super) fn beta_occam(a: f64, b: f64, h: f64, n: f64) -> f64 {
    let n = n.max(0.0);
    let h = h.clamp(0.0, n);
    if n <= 0.0 {
        return 0.0;
    }
    let theta = (a + h) / (a + b + n);
    let plug_in = ln_power(theta, h) + ln_power(1.0 - theta, n - h);
    let marginal = ln_beta(a + h, b + n - h) - ln_beta(a, b);
    (plug_in - marginal).max(0.0)
}

fn ln_beta(a: f64, b: f64) -> f64 {
    ln_gamma(a) + ln_gamma(b) - ln_gamma(a + b)
}

/// `ln Gamma(x)` for `x > 0`: Lanczos (g = 7, nine terms), relative error below 1e-13, with
/// the reflection formula below 1/2.
pub(super) fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let s = (std::f64::consts::PI * x).sin();
        return (std::f64::consts::PI / s).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = C[0];
    for (j, &c) in C.iter().enumerate().skip(1) {
        sum += c / (x + j as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}
