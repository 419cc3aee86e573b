//! Log-odds arithmetic shared by the posterior and the refit.

/// `1 / (1 + e^-z)`: a probability from its log odds.
pub(super) fn logistic(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// `ln(1 - p + p e^llr)`: the log-likelihood of a cell's scans under prior `p`, less that of
/// an empty cell (stable for large ratios of either sign).
pub(super) fn log_mixture(p: f64, llr: f64) -> f64 {
    let p = p.clamp(1e-300, 1.0 - 1e-12);
    if llr > 0.0 {
        llr + (p + (1.0 - p) * (-llr).exp()).ln()
    } else {
        (p * llr.exp_m1()).ln_1p()
    }
}
