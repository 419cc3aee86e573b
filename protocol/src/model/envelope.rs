//! The upload envelope an agent POSTs to `/v1/model`: who sends, for which round and base
//! model, the reliability inputs of Eq. 3's weight, an idempotency key, and the `.xfm` bytes.
//!
//! Framing is [`crate::codec`]'s (magic `"XFU\0"`, version, length, CRC32, postcard body). The
//! model bytes are carried opaque and decoded separately with [`UploadEnvelope::decode_model`],
//! so the core can check the envelope (duplicate key, stale round) before paying for the model.
//!
//! The served global model (`GET /v1/model`) needs no envelope: it is a plain `.xfm` file whose
//! [`crate::model::file::ModelMeta::model_version`] is the global version.

use serde::{Deserialize, Serialize};

use crate::codec::{self, DecodeError, EncodeError};
use crate::model::aggregate::ReliabilityInputs;
use crate::model::file::{self, QuantModel};
use crate::model::params::Architecture;

/// First four bytes of an upload envelope.
pub const ENVELOPE_MAGIC: [u8; 4] = *b"XFU\0";
/// The envelope layout this build writes and reads.
pub const ENVELOPE_VERSION: u16 = 1;
/// Largest envelope accepted: a largest model file plus a little.
pub const MAX_ENVELOPE_BYTES: usize = file::MAX_FILE_BYTES + 4096;

/// One parameter upload.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UploadEnvelope {
    pub agent_id: u32,
    /// The federation round the agent believes is open.
    pub round: u64,
    /// Version of the global model the agent's parameters started from.
    pub base_model_version: u64,
    /// Agent steps since its last sync.
    pub steps_since_sync: u64,
    pub reliability: ReliabilityInputs,
    /// Same key for every retry of one logical upload, so the core accepts it once; see
    /// [`idempotency_key`].
    pub idempotency_key: u64,
    /// The encoded `.xfm` model.
    #[serde(with = "crate::codec::bytes")]
    pub model: Vec<u8>,
}

/// A key unique per `(agent, round, base version)`: a retry of the same upload repeats it, a
/// new round or a new base changes it. FNV-1a over the three numbers; any agent-side scheme
/// that keeps those properties is fine, the core only compares keys.
pub fn idempotency_key(agent_id: u32, round: u64, base_model_version: u64) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in agent_id
        .to_le_bytes()
        .into_iter()
        .chain(round.to_le_bytes())
        .chain(base_model_version.to_le_bytes())
    {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl UploadEnvelope {
    pub fn to_bytes(&self) -> Result<Vec<u8>, EncodeError> {
        codec::encode_framed(ENVELOPE_MAGIC, ENVELOPE_VERSION, self)
    }

    /// Decodes an envelope; refuses non-finite reliability inputs. The model is not decoded.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, DecodeError> {
        let env: Self =
            codec::decode_framed(bytes, ENVELOPE_MAGIC, ENVELOPE_VERSION, MAX_ENVELOPE_BYTES)?;
        let r = &env.reliability;
        for (field, v) in [
            ("comm_success_rate", r.comm_success_rate),
            ("battery", r.battery),
            ("recent_return", r.recent_return),
        ] {
            if !v.is_finite() {
                return Err(DecodeError::NonFinite {
                    field: field.to_string(),
                });
            }
        }
        Ok(env)
    }

    /// Decodes the carried model, checking it against `expected` when given.
    pub fn decode_model(&self, expected: Option<&Architecture>) -> Result<QuantModel, DecodeError> {
        QuantModel::from_bytes(&self.model, expected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::file::ModelMeta;
    use crate::model::params::{DuelingSpec, ParamSet};

    fn envelope() -> UploadEnvelope {
        let arch = DuelingSpec {
            input: 4,
            trunk: vec![3],
            value_hidden: vec![],
            advantage_hidden: vec![],
            actions: 2,
        }
        .architecture();
        let p = ParamSet::zeros(arch);
        let model = QuantModel::uniform8(&p, ModelMeta::default())
            .unwrap()
            .to_bytes()
            .unwrap();
        UploadEnvelope {
            agent_id: 3,
            round: 7,
            base_model_version: 6,
            steps_since_sync: 1000,
            reliability: ReliabilityInputs {
                comm_success_rate: 0.9,
                battery: 0.5,
                recent_return: 12.5,
            },
            idempotency_key: idempotency_key(3, 7, 6),
            model,
        }
    }

    #[test]
    fn round_trip_and_model() {
        let e = envelope();
        let bytes = e.to_bytes().unwrap();
        let back = UploadEnvelope::from_bytes(&bytes).unwrap();
        assert_eq!(back, e);
        let m = back.decode_model(None).unwrap();
        assert_eq!(m.param_count(), 4 * 3 + 3 + 3 + 1 + 3 * 2 + 2);
    }

    #[test]
    fn keys_differ_by_round_and_repeat_on_retry() {
        assert_eq!(idempotency_key(1, 2, 3), idempotency_key(1, 2, 3));
        assert_ne!(idempotency_key(1, 2, 3), idempotency_key(1, 3, 3));
        assert_ne!(idempotency_key(1, 2, 3), idempotency_key(2, 2, 3));
    }

    #[test]
    fn refuses_bad_envelopes() {
        let mut e = envelope();
        e.reliability.battery = f32::NAN;
        let bytes = e.to_bytes().unwrap();
        assert!(matches!(
            UploadEnvelope::from_bytes(&bytes),
            Err(DecodeError::NonFinite { .. })
        ));
        let good = envelope().to_bytes().unwrap();
        let model_bytes = envelope().model;
        // A model file is not an envelope.
        assert!(matches!(
            UploadEnvelope::from_bytes(&model_bytes),
            Err(DecodeError::WrongMagic { .. })
        ));
        for cut in 0..good.len() {
            assert!(UploadEnvelope::from_bytes(&good[..cut]).is_err());
        }
        let mut flipped = good.clone();
        flipped[20] ^= 1;
        assert!(matches!(
            UploadEnvelope::from_bytes(&flipped),
            Err(DecodeError::Checksum { .. })
        ));
    }
}
