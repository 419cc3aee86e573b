//! What the team believes: a calibrated sensor model and a learned survivor prior, and the
//! posterior heatmap they give. One implementation for the core, the live agent, training and
//! evaluation.
//!
//! # The model
//!
//! Each free cell holds a survivor with prior probability `pi_i`, independently. A scan of the
//! cell by an agent of kind `k` is positive with probability `pd_k` if it holds one and `fa`
//! if not. So the posterior of a cell is closed-form in its per-kind positive and negative
//! counts:
//!
//! `logit P_i = logit pi_i + sum_k pos_ik ln(pd_k / fa) + neg_ik ln((1 - pd_k) / (1 - fa))`.
//!
//! The nominal values of the scenario file (`detection_prob`, `false_alarm_prob`) are a
//! prior on `pd_k` and `fa`, never a certainty: `fa` is floored at a small positive prior mean
//! (a planner that assumes no false alarms turns one false positive into P = 1 and holds an
//! agent on it forever), so no single positive makes P = 1.
//!
//! # Calibration (EM over the scan history)
//!
//! Every [`BeliefConfig::refit_every`] scanned cells, a few EM rounds re-estimate the sensor:
//! the E-step is the posterior `r_i` of every scanned cell (confirmed cells too: under false
//! alarms some confirmations are false), the M-step the conjugate Beta update
//! `pd_k = (s n_k + sum r pos_k) / (s + sum r scans_k)`, `fa` likewise with `1 - r`. Only the
//! scanned cells carry data, so a refit costs `O(scanned cells)` plus one pass to refresh the
//! heat.
//!
//! # The survivor prior
//!
//! `pi_i = min(E softmax(theta . x)_i, 0.999)`: a log-linear intensity over map features
//! `x_i` ([`FEATURES`]: obstacle density at three radii, nearness to dense and loose rubble,
//! building edges, distance to the base, and nearness to confirmed survivors), scaled so the
//! prior expects the commander's count `E` (`expected_survivors`). `theta` ships in
//! `agent-client/models/prior.xfm` (trained across missions, federated like the policy), and
//! is adapted online by the same EM: damped Newton steps ([`BeliefConfig::prior_steps`]) on
//! the expected log-likelihood `sum_i r_i ln pi_i + (1 - r_i) ln(1 - pi_i)`, with a Gaussian
//! pull `lambda/2 |theta - theta_shipped|^2` back to the shipped model, over the weights of
//! [`BeliefConfig::adapt_mask`] (by default the dense-rubble weight alone). Unscanned cells
//! have `r_i = pi_i` and contribute nothing but the normalisation, so the data decide where
//! the team has looked, and the shipped model elsewhere.
//!
//! # The told sensor, weighed against the learned one
//!
//! The file's sensor values are also kept as told, exactly, as a second hypothesis: every
//! posterior is `w P_told + (1 - w) P_learned`, `w` the told model's posterior probability
//! given the scans (their likelihood under it against the learned model's marginal
//! likelihood; `told`, [`BeliefConfig::weigh_told`]). Where the file is right `w` tends to 1
//! and the belief judges as the file's rule does (a file's `false_alarm_prob = 0` makes a
//! positive proof again, once the scans bear it out); where it is wrong, `w` falls with every
//! unexplained positive.
//!
//! # Departing from the nominal model only as far as the scans bear out
//!
//! The prior in use is a mixture, `alpha pi_learned + (1 - alpha) E / free cells`: the learned
//! prior above weighed against the nominal (uniform) prior of the scenario file. `alpha` is
//! recomputed at every refit as the posterior probability of the learned prior given the
//! team's own scans (their likelihood under each prior, the weights fitted online charged a
//! share of the BIC; [`Belief::learned_share`]), so a uniform world returns to the nominal
//! prior and a clustered one keeps what was learnt ([`BeliefConfig::weigh_nominal`]).
//!
//! A [`Belief::fixed`] belief keeps the values it is given (the evaluation ceiling
//! `greedy-truth` is a fixed belief built from the truth, by the world's crate).
//!
//! # A person's word ([`Belief::witness`])
//!
//! A commander's verdict or a responder on the spot settles a cell: someone is there, or
//! nobody is. The belief takes that as the cell's truth, not as one more scan: its posterior
//! is 1 or 0 from then on whatever later scans say, and the EM's responsibility for it is that
//! label, so a rejected cell's positives count in full as false alarms of the kinds that made
//! them, and a verified cell's as detections. A refit follows at once, so the sensor estimate,
//! the prior and every cell's heat move with the verdict.
//!
//! # Layout
//!
//! [`config`] (tunables, the sensor estimate), [`survivor_prior`] (features, the `.xfm` prior
//! model, its Newton step), [`team`] (the [`Belief`] itself, its report path and what other
//! teams share), `posterior` (a cell's posterior, and the cautious one confirmation uses),
//! `refit` (EM on the sensor, the prior's online steps, the weighing against the nominal
//! prior), `told` (the file's sensor weighed against the learned one), `witness` (a person's word on
//! a cell) and `odds`.

pub mod config;
mod odds;
mod posterior;
mod refit;
pub mod survivor_prior;
pub mod team;
mod told;
mod witness;

#[cfg(test)]
mod tests;

pub use config::{BeliefConfig, SensorEstimate};
pub use survivor_prior::{
    FEATURE_NAMES, FEATURES, NEAR_CONFIRMED, NEAR_DENSE_RUBBLE, PRIOR_TENSOR, PriorData,
    PriorError, PriorModel, accumulate_prior_step, accumulate_prior_step_masked, map_features,
    newton_update, prior_map, prior_map_offset,
};
pub use team::{Belief, CellCounts, Mode};
