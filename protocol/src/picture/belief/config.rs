//! The belief's tunables and its sensor estimate.

use serde::{Deserialize, Serialize};

use super::survivor_prior::NEAR_DENSE_RUBBLE;

/// Tunables of the adaptive belief (absent keys take the defaults, so `xface-eval --belief`
/// can name only what it changes).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BeliefConfig {
    /// Pseudo-scans behind the nominal detection probability.
    pub pd_strength: f64,
    /// Pseudo-scans behind the false-alarm prior.
    pub fa_strength: f64,
    /// Prior mean of the false-alarm rate when the nominal value is lower (0 in most files).
    pub fa_floor: f64,
    /// Scanned cells between refits.
    pub refit_every: u32,
    /// EM rounds per refit.
    pub em_rounds: u32,
    /// Pull of the online prior back to the shipped one (`lambda`).
    pub prior_pull: f64,
    /// Whether the prior adapts online (the sensor always calibrates).
    pub adapt_prior: bool,
    /// Whether pending detections count towards "near confirmed", weighted by their
    /// posterior (a find is evidence of its neighbourhood before it is confirmed).
    pub pending_evidence: bool,
    /// Newton steps of the prior per refit.
    pub prior_steps: u32,
    /// Which weights adapt online (bit `j` for feature `j`); the others keep the shipped
    /// value. Few free weights keep a uniform world from being fitted to noise.
    pub adapt_mask: u32,
    /// After a cell's first positive scan, refit once this many cells were scanned since the
    /// last refit (0: only every `refit_every`), so that a find reshapes the prior while the
    /// team is still near it.
    pub refit_on_find: u32,
    /// Whether the learned prior is weighed against the nominal (uniform) one by the evidence
    /// of the team's scans ([`Belief::learned_share`](super::team::Belief::learned_share)); `false`: the learned prior alone.
    pub weigh_nominal: bool,
    /// Log odds of the learned prior against the nominal one before any scan.
    pub learned_log_odds: f64,
    /// Evidence charged per weight fitted online, in units of `ln(scanned cells) / 2` nats
    /// (1: the BIC), so a fit to a uniform world's noise does not pass for structure.
    pub fit_penalty: f64,
    /// Confirmation judges a cell's scans under a false-alarm rate this many standard
    /// deviations above its estimate (the estimate's Beta posterior): early in a mission, and
    /// wherever the data are few, the estimate is mostly its prior, and a confirmation that
    /// sends a crew to dig should not rest on it. 0: the point estimate. The heat (planning)
    /// always uses the point estimate.
    pub confirm_fa_z: f64,
    /// Whether the file's sensor values, taken exactly, are weighed against the learned ones
    /// by the scans' evidence and mixed into every posterior (`told`): where the file is right
    /// the belief comes to judge as the file's rule does. `false`: the learned sensor alone.
    pub weigh_told: bool,
    /// Log odds of the told sensor against the learned one before any scan.
    pub told_log_odds: f64,
    /// A real area's occupancy (a `map = "grid"` file's `[grid] occupancy`) shapes the
    /// survivor prior: `pi_i` in proportion to `occupancy_i exp(w x_i)`, and the nominal prior
    /// the learned one is weighed against is the occupancy alone. No effect on generated maps.
    pub area_prior: bool,
    /// Prior log odds of a real area's occupancy against the uniform prior (the same as
    /// `learned_log_odds`' default; not tuned).
    pub area_log_odds: f64,
}

impl Default for BeliefConfig {
    fn default() -> Self {
        Self {
            pd_strength: 20.0,
            fa_strength: 200.0,
            fa_floor: 0.01,
            refit_every: 64,
            em_rounds: 3,
            prior_pull: 0.5,
            adapt_prior: true,
            pending_evidence: false,
            prior_steps: 3,
            // Only the dense-rubble weight (RESULTS.md: freeing all eight fitted noise in
            // uniform worlds and cost up to 2.4 pt of `audc_2h` on C).
            adapt_mask: 1 << NEAR_DENSE_RUBBLE,
            refit_on_find: 0,
            // Both chosen on the tuning seeds 999 and 4242 (200-400 runs, RESULTS.md "Weighing
            // the learned prior"): even odds cost the rubble file 11-12 pt of the gap it
            // closes, odds 2 with the full BIC about 4 pt; this pair keeps the rubble gain and most
            // of the nominal files' recovery.
            weigh_nominal: true,
            learned_log_odds: 2.0,
            fit_penalty: 0.5,
            confirm_fa_z: 2.0,
            weigh_told: true,
            told_log_odds: 0.0,
            area_prior: true,
            area_log_odds: 2.0,
        }
    }
}

/// Current sensor estimates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorEstimate {
    /// Detection probability per kind, `[responder, drone, robot]`.
    pub pd: [f64; 3],
    /// False-alarm probability per scanned empty cell.
    pub fa: f64,
}

/// The sensor estimates are kept in these ranges whatever the data.
pub(super) const PD_RANGE: (f64, f64) = (0.02, 0.995);
pub(super) const FA_RANGE: (f64, f64) = (1e-6, 0.5);
