//! Adam over a flat parameter vector, step for step as `torch.optim.Adam` (no weight decay,
//! no amsgrad), so PyTorch recipes and the committed gradient fixture carry over exactly.

use serde::{Deserialize, Serialize};

/// Moments below this are flushed to zero (well above the subnormal range, 1.2e-38).
const TINY: f32 = 1e-30;

/// Adam hyperparameters (PyTorch defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// First and second moment estimates, one per parameter.
#[derive(Clone, Debug)]
pub struct Adam {
    pub cfg: AdamConfig,
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
}

impl Adam {
    pub fn new(cfg: AdamConfig, n: usize) -> Self {
        Self {
            cfg,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// Forgets the moments (e.g. after loading unrelated parameters).
    pub fn reset(&mut self) {
        self.m.iter_mut().for_each(|x| *x = 0.0);
        self.v.iter_mut().for_each(|x| *x = 0.0);
        self.t = 0;
    }

    /// Steps taken since the last reset.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One step `params -= lr * m_hat / (sqrt(v_hat) + eps)`.
    pub fn step(&mut self, lr: f32, params: &mut [f32], grads: &[f32]) {
        self.t += 1;
        let AdamConfig { beta1, beta2, eps } = self.cfg;
        // Bias corrections in f64 as PyTorch does (Python floats).
        let t = i32::try_from(self.t).unwrap_or(i32::MAX);
        let bc1 = 1.0 - f64::from(beta1).powi(t);
        let bc2_sqrt = (1.0 - f64::from(beta2).powi(t)).sqrt();
        let step = (f64::from(lr) / bc1) as f32;
        let inv_bc2_sqrt = (1.0 / bc2_sqrt) as f32;
        // Equal-length reslices let LLVM drop bounds checks and vectorise (sqrtps/divps);
        // a zip of four iterators stayed scalar and cost a third of an update.
        let n = params.len();
        let (g, m, v) = (&grads[..n], &mut self.m[..n], &mut self.v[..n]);
        for i in 0..n {
            // Moments of parameters whose gradient went to zero (dead ReLU units) decay
            // geometrically into subnormal floats, which cost ~100 cycles per operation on
            // x86 without FTZ/DAZ (not settable in safe Rust). Flushing them to zero changes
            // the step by < 1e-22 * lr and keeps Adam vectorised at full speed.
            let mi = beta1 * m[i] + (1.0 - beta1) * g[i];
            let vi = beta2 * v[i] + (1.0 - beta2) * g[i] * g[i];
            m[i] = if mi.abs() < TINY { 0.0 } else { mi };
            v[i] = if vi < TINY { 0.0 } else { vi };
            let denom = v[i].sqrt() * inv_bc2_sqrt + eps;
            params[i] -= step * m[i] / denom;
        }
    }
}
