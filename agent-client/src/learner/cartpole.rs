//! CartPole-v1, ported from gymnasium 1.x (`gymnasium/envs/classic_control/cartpole.py`):
//! Euler integration in f64, observations as f32, reward 1 per step (the terminating step
//! included), termination at |x| > 2.4 or |theta| > 12 degrees, truncation at 500 steps.
//! The dynamics are checked against gymnasium on `fixtures/cartpole_traj.json`.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
const LENGTH: f64 = 0.5;
const POLEMASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
/// gymnasium's `TimeLimit` for CartPole-v1.
pub const MAX_STEPS: u32 = 500;

/// Result of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub obs: [f32; 4],
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

/// The environment; `state` is `[x, x_dot, theta, theta_dot]`.
#[derive(Clone, Debug)]
pub struct CartPole {
    state: [f64; 4],
    steps: u32,
    rng: ChaCha8Rng,
}

impl CartPole {
    pub fn new(seed: u64) -> Self {
        Self {
            state: [0.0; 4],
            steps: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Starts an episode from U(-0.05, 0.05)^4.
    pub fn reset(&mut self) -> [f32; 4] {
        let s = std::array::from_fn(|_| self.rng.random_range(-0.05..0.05));
        self.reset_to(s)
    }

    /// Starts an episode from a given state (to replay a recorded trajectory).
    pub fn reset_to(&mut self, state: [f64; 4]) -> [f32; 4] {
        self.state = state;
        self.steps = 0;
        self.obs()
    }

    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    pub fn obs(&self) -> [f32; 4] {
        self.state.map(|v| v as f32)
    }

    /// Action 0 pushes left, anything else right.
    pub fn step(&mut self, action: usize) -> Step {
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let (sin, cos) = (theta.sin(), theta.cos());
        // Operation order as in gymnasium (`np.square` first) so rounding matches bit for bit.
        let temp = (force + POLEMASS_LENGTH * (theta_dot * theta_dot) * sin) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * (cos * cos) / TOTAL_MASS));
        let x_acc = temp - POLEMASS_LENGTH * theta_acc * cos / TOTAL_MASS;
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * x_acc,
            theta + TAU * theta_dot,
            theta_dot + TAU * theta_acc,
        ];
        self.steps += 1;
        let [x, _, theta, _] = self.state;
        let terminated = !(-X_THRESHOLD..=X_THRESHOLD).contains(&x)
            || !(-THETA_THRESHOLD..=THETA_THRESHOLD).contains(&theta);
        Step {
            obs: self.obs(),
            reward: 1.0,
            terminated,
            truncated: !terminated && self.steps >= MAX_STEPS,
        }
    }
}
