//! Exploration schedules: epsilon as a function of the number of actions taken.

use serde::{Deserialize, Serialize};

/// How epsilon decays from `start` to `end`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EpsilonSchedule {
    /// Straight line from `start` to `end` over `steps` actions, then `end`.
    Linear { start: f32, end: f32, steps: u64 },
    /// `end + (start - end) * exp(-t / decay_steps)`.
    Exponential {
        start: f32,
        end: f32,
        decay_steps: f64,
    },
    /// Always `eps` (e.g. 0 for evaluation).
    Constant { eps: f32 },
}

impl Default for EpsilonSchedule {
    fn default() -> Self {
        Self::Linear {
            start: 1.0,
            end: 0.05,
            steps: 50_000,
        }
    }
}

impl EpsilonSchedule {
    /// Epsilon after `t` actions.
    pub fn value(&self, t: u64) -> f32 {
        match *self {
            Self::Linear { start, end, steps } => {
                if steps == 0 || t >= steps {
                    end
                } else {
                    let frac = t as f64 / steps as f64;
                    (f64::from(start) + (f64::from(end) - f64::from(start)) * frac) as f32
                }
            }
            Self::Exponential {
                start,
                end,
                decay_steps,
            } => {
                if decay_steps <= 0.0 {
                    return end;
                }
                let k = (-(t as f64) / decay_steps).exp();
                (f64::from(end) + (f64::from(start) - f64::from(end)) * k) as f32
            }
            Self::Constant { eps } => eps,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_and_exponential_reach_their_ends() {
        let l = EpsilonSchedule::Linear {
            start: 1.0,
            end: 0.1,
            steps: 100,
        };
        assert_eq!(l.value(0), 1.0);
        assert!((l.value(50) - 0.55).abs() < 1e-6);
        assert_eq!(l.value(100), 0.1);
        assert_eq!(l.value(10_000), 0.1);
        let e = EpsilonSchedule::Exponential {
            start: 1.0,
            end: 0.05,
            decay_steps: 1000.0,
        };
        assert_eq!(e.value(0), 1.0);
        assert!(e.value(1000) < 0.41 && e.value(1000) > 0.39);
        assert!((e.value(100_000) - 0.05).abs() < 1e-6);
    }
}
