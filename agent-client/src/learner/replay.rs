//! Uniform experience replay in flat, preallocated arrays (a ring buffer).
//!
//! States and next states are `capacity * dim` f32 each, actions `u8`, rewards `f32`,
//! `done` (terminal, not truncated: a time-limit cut still bootstraps) `u8`. Memory is
//! reserved once with zeroed pages, which the OS commits only as they are written, so a
//! large capacity costs what is actually stored. Sampling writes straight into the
//! learner's batch matrices: no allocation per update.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::error::LearnerError;

#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    dim: usize,
    len: usize,
    next: usize,
    states: Vec<f32>,
    next_states: Vec<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    dones: Vec<u8>,
    /// A demonstrator's action for the state, [`NO_EXPERT`] when there is none.
    experts: Vec<u8>,
}

/// The `expert` value of a transition without a demonstration.
pub const NO_EXPERT: u8 = u8::MAX;

impl ReplayBuffer {
    pub fn new(capacity: usize, dim: usize) -> Result<Self, LearnerError> {
        if capacity == 0 || dim == 0 {
            return Err(LearnerError::InvalidConfig(
                "replay capacity and state dim must be > 0".into(),
            ));
        }
        let n = capacity
            .checked_mul(dim)
            .ok_or_else(|| LearnerError::InvalidConfig("replay capacity * dim overflows".into()))?;
        Ok(Self {
            capacity,
            dim,
            len: 0,
            next: 0,
            states: vec![0.0; n],
            next_states: vec![0.0; n],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            dones: vec![0; capacity],
            experts: vec![NO_EXPERT; capacity],
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }

    /// Stores one transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        state: &[f32],
        action: u8,
        reward: f32,
        next_state: &[f32],
        done: bool,
    ) -> Result<(), LearnerError> {
        self.push_with_expert(state, action, reward, next_state, done, NO_EXPERT)
    }

    /// Stores one transition with a demonstrator's action for its state (for the
    /// large-margin imitation term), overwriting the oldest when full.
    pub fn push_with_expert(
        &mut self,
        state: &[f32],
        action: u8,
        reward: f32,
        next_state: &[f32],
        done: bool,
        expert: u8,
    ) -> Result<(), LearnerError> {
        for s in [state, next_state] {
            if s.len() != self.dim {
                return Err(LearnerError::StateLen {
                    expected: self.dim,
                    got: s.len(),
                });
            }
        }
        let i = self.next;
        let r = i * self.dim..(i + 1) * self.dim;
        self.states[r.clone()].copy_from_slice(state);
        self.next_states[r].copy_from_slice(next_state);
        self.actions[i] = action;
        self.rewards[i] = reward;
        self.dones[i] = u8::from(done);
        self.experts[i] = expert;
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// Draws `actions.len()` transitions uniformly with replacement. Sample `j`'s state goes
    /// to `states[j*dim..]` and its next state to `next_states[j*dim..]`.
    /// Precondition (checked by the caller): not empty, slices sized for the batch.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn sample_into(
        &self,
        rng: &mut ChaCha8Rng,
        states: &mut [f32],
        next_states: &mut [f32],
        actions: &mut [u8],
        rewards: &mut [f32],
        dones: &mut [f32],
        experts: &mut [u8],
    ) {
        let d = self.dim;
        for (j, (((a, r), dn), e)) in actions
            .iter_mut()
            .zip(rewards.iter_mut())
            .zip(dones.iter_mut())
            .zip(experts.iter_mut())
            .enumerate()
        {
            let i = rng.random_range(0..self.len);
            states[j * d..(j + 1) * d].copy_from_slice(&self.states[i * d..(i + 1) * d]);
            next_states[j * d..(j + 1) * d].copy_from_slice(&self.next_states[i * d..(i + 1) * d]);
            *a = self.actions[i];
            *r = self.rewards[i];
            *dn = f32::from(self.dones[i]);
            *e = self.experts[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ring_overwrites_oldest_and_samples_stored_rows() {
        let mut rb = ReplayBuffer::new(3, 2).unwrap();
        for k in 0..5u8 {
            let s = [f32::from(k), 0.0];
            rb.push(&s, k, f32::from(k), &[f32::from(k) + 0.5, 1.0], k == 4)
                .unwrap();
        }
        assert_eq!(rb.len(), 3);
        assert!(rb.push(&[0.0], 0, 0.0, &[0.0, 0.0], false).is_err());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (mut s, mut s2) = (vec![0.0; 16], vec![0.0; 16]);
        let (mut a, mut r, mut d) = (vec![0u8; 8], vec![0.0; 8], vec![0.0; 8]);
        let mut e = vec![0u8; 8];
        rb.sample_into(&mut rng, &mut s, &mut s2, &mut a, &mut r, &mut d, &mut e);
        assert!(e.iter().all(|&x| x == NO_EXPERT));
        for j in 0..8 {
            // Only transitions 2, 3, 4 survive; every field of a sample belongs together.
            assert!((2..=4).contains(&a[j]));
            assert_eq!(s[2 * j], f32::from(a[j]));
            assert_eq!(s2[2 * j], f32::from(a[j]) + 0.5);
            assert_eq!(r[j], f32::from(a[j]));
            assert_eq!(d[j], if a[j] == 4 { 1.0 } else { 0.0 });
        }
    }
}
