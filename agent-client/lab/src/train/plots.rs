//! The training run's charts: the paper's Fig. 2 (loss, TD error, gradient norm) and Fig. 3
//! (survivors found and coverage per episode).

use std::path::{Path, PathBuf};

use super::run::TrainOutput;
use crate::plot::{self, EpisodeRow, PlotError, UpdateRow};

/// Writes `training.png` and `episodes.png` into `dir`.
pub fn write(out: &TrainOutput, dir: &Path) -> Result<Vec<PathBuf>, PlotError> {
    let updates: Vec<UpdateRow> = out
        .updates
        .iter()
        .map(|u| UpdateRow {
            step: u.step,
            loss: u.loss,
            td_error: u.td_error,
            grad_norm: u.grad_norm,
            epsilon: u.epsilon,
        })
        .collect();
    let episodes: Vec<EpisodeRow> = out
        .episodes
        .iter()
        .map(|e| EpisodeRow {
            episode: u64::from(e.episode),
            survivors_found: e.survivors_found,
            survivors_total: e.survivors_total,
            coverage: e.coverage,
            audc: e.audc,
            ret: e.ret,
        })
        .collect();
    Ok(vec![
        plot::training_curves(&updates, dir)?,
        plot::episode_curves(&episodes, dir)?,
    ])
}
