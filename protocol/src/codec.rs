//! The binary codec: the one place that calls postcard, and the framing every binary message
//! of X-FACE shares.
//!
//! A framed message is
//!
//! ```text
//! magic [4] | format version u16 LE | body length u32 LE | postcard body | CRC32 u32 LE
//! ```
//!
//! The CRC32 (IEEE, `crc32fast`) covers every byte before it. Decoding checks, in this order:
//! the size cap, the magic, the version (so a newer file says "version", not "corrupt"), the
//! declared body length against the bytes present (truncation), the checksum, then postcard.
//! Postcard is not self-describing, so any change to a body type needs a new format version.
//!
//! Allocation on decode is bounded by the input: the caller's size cap is checked before
//! anything is read, byte strings are borrowed from the input (postcard checks the declared
//! length against the remaining input first), and serde pre-allocates sequences only
//! cautiously.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::params::LayoutError;

/// Bytes before the body: magic, version, body length.
pub const HEADER_LEN: usize = 4 + 2 + 4;
/// Bytes after the body: the CRC32.
pub const TRAILER_LEN: usize = 4;

/// Why bytes could not be decoded. Every decoder of this crate returns this type.
#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    #[error("input is {len} bytes, more than the {max} allowed")]
    TooLarge { len: usize, max: usize },
    #[error("truncated: need {needed} bytes, got {got}")]
    Truncated { needed: usize, got: usize },
    #[error("wrong magic bytes {found:02x?} (expected {expected:02x?})")]
    WrongMagic { found: [u8; 4], expected: [u8; 4] },
    #[error("unsupported format version {found} (this build reads {supported})")]
    WrongVersion { found: u16, supported: u16 },
    #[error("checksum mismatch (stored {stored:08x}, computed {computed:08x}): corrupt data")]
    Checksum { stored: u32, computed: u32 },
    #[error("{extra} unexpected bytes after the body")]
    TrailingBytes { extra: usize },
    #[error("malformed body: {0}")]
    Malformed(String),
    #[error("declares {count} parameters, more than the {max} allowed")]
    TooManyParams { count: usize, max: usize },
    #[error("wrong architecture: {0}")]
    Architecture(#[from] LayoutError),
    #[error("non-finite value in `{field}`")]
    NonFinite { field: String },
}

/// Why a value could not be encoded (postcard into a `Vec` fails only on types it cannot
/// represent, which this crate does not have; the error is still typed rather than unwrapped).
#[derive(Debug, Error, PartialEq)]
pub enum EncodeError {
    #[error("serialisation failed: {0}")]
    Postcard(String),
    #[error("body is {len} bytes, more than the u32 length field holds")]
    BodyTooLarge { len: usize },
}

/// Encodes `body` framed with `magic` and `version`.
pub(crate) fn encode_framed<T: Serialize + ?Sized>(
    magic: [u8; 4],
    version: u16,
    body: &T,
) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(HEADER_LEN + 1024);
    out.extend_from_slice(&magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    // `to_io` writes slices with `extend_from_slice`; `to_extend` would push byte by byte.
    postcard::to_io(body, &mut out).map_err(|e| EncodeError::Postcard(e.to_string()))?;
    let body_len = out.len() - HEADER_LEN;
    let len32 = u32::try_from(body_len).map_err(|_| EncodeError::BodyTooLarge { len: body_len })?;
    out[6..HEADER_LEN].copy_from_slice(&len32.to_le_bytes());
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Decodes a framed message, checking size, magic, version, length and checksum before
/// postcard sees the body.
pub(crate) fn decode_framed<'a, T: Deserialize<'a>>(
    bytes: &'a [u8],
    magic: [u8; 4],
    version: u16,
    max_len: usize,
) -> Result<T, DecodeError> {
    if bytes.len() > max_len {
        return Err(DecodeError::TooLarge {
            len: bytes.len(),
            max: max_len,
        });
    }
    // Magic first, even on short input, so a wrong file type is named as such.
    let found: [u8; 4] = match bytes.get(..4).and_then(|m| m.try_into().ok()) {
        Some(m) => m,
        None => {
            return Err(DecodeError::Truncated {
                needed: HEADER_LEN + TRAILER_LEN,
                got: bytes.len(),
            });
        }
    };
    if found != magic {
        return Err(DecodeError::WrongMagic {
            found,
            expected: magic,
        });
    }
    let (Some(v), Some(l)) = (bytes.get(4..6), bytes.get(6..HEADER_LEN)) else {
        return Err(DecodeError::Truncated {
            needed: HEADER_LEN + TRAILER_LEN,
            got: bytes.len(),
        });
    };
    let found_version = u16::from_le_bytes([v[0], v[1]]);
    if found_version != version {
        return Err(DecodeError::WrongVersion {
            found: found_version,
            supported: version,
        });
    }
    let body_len = u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as usize;
    let needed = HEADER_LEN
        .saturating_add(body_len)
        .saturating_add(TRAILER_LEN);
    if bytes.len() < needed {
        return Err(DecodeError::Truncated {
            needed,
            got: bytes.len(),
        });
    }
    if bytes.len() > needed {
        return Err(DecodeError::TrailingBytes {
            extra: bytes.len() - needed,
        });
    }
    let (covered, trailer) = bytes.split_at(HEADER_LEN + body_len);
    let stored = u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]);
    let computed = crc32fast::hash(covered);
    if stored != computed {
        return Err(DecodeError::Checksum { stored, computed });
    }
    let body = &covered[HEADER_LEN..];
    let (value, rest) =
        postcard::take_from_bytes(body).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes { extra: rest.len() });
    }
    Ok(value)
}

/// Encodes `value` as a bare postcard body, without framing: for records whose container
/// checks length and integrity itself (the core's journal frames and checksums every entry).
pub fn encode_body<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::new();
    postcard::to_io(value, &mut out).map_err(|e| EncodeError::Postcard(e.to_string()))?;
    Ok(out)
}

/// Decodes a bare body written by [`encode_body`]; the input must be exactly one value.
pub fn decode_body<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<T, DecodeError> {
    let (value, rest) =
        postcard::take_from_bytes(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes { extra: rest.len() });
    }
    Ok(value)
}

/// `#[serde(with = "crate::codec::bytes")]` for `Vec<u8>` payloads: one length-prefixed byte
/// string (a memcpy each way) instead of serde's element-by-element sequence. On the wire it
/// is the same bytes postcard writes for a `Vec<u8>` sequence.
pub(crate) mod bytes {
    use serde::de::{Deserializer, Error, Visitor};
    use serde::ser::Serializer;
    use std::fmt;

    pub(crate) fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a byte string")
            }
            fn visit_bytes<E: Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
        }
        d.deserialize_bytes(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Body {
        a: u32,
        s: String,
        #[serde(with = "bytes")]
        b: Vec<u8>,
    }

    const M: [u8; 4] = *b"TEST";

    fn sample() -> Vec<u8> {
        let body = Body {
            a: 7,
            s: "hi".into(),
            b: vec![1, 2, 3],
        };
        encode_framed(M, 3, &body).unwrap()
    }

    #[test]
    fn round_trip() {
        let bytes = sample();
        let back: Body = decode_framed(&bytes, M, 3, 1 << 20).unwrap();
        assert_eq!(back.b, [1, 2, 3]);
        assert_eq!(back.s, "hi");
    }

    #[test]
    fn every_frame_error_class() {
        let bytes = sample();
        let dec = |b: &[u8]| decode_framed::<Body>(b, M, 3, 1 << 20).map(|_| ());
        assert!(matches!(
            dec(&bytes[..2]),
            Err(DecodeError::Truncated { .. })
        ));
        assert!(matches!(
            dec(&bytes[..8]),
            Err(DecodeError::Truncated { .. })
        ));
        assert!(matches!(
            dec(&bytes[..bytes.len() - 1]),
            Err(DecodeError::Truncated { .. })
        ));
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(dec(&long), Err(DecodeError::TrailingBytes { .. })));
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert!(matches!(dec(&bad), Err(DecodeError::WrongMagic { .. })));
        let mut bad = bytes.clone();
        bad[4] = 9;
        assert!(matches!(
            dec(&bad),
            Err(DecodeError::WrongVersion { found: 9, .. })
        ));
        let mut bad = bytes.clone();
        bad[HEADER_LEN] ^= 0x40;
        assert!(matches!(dec(&bad), Err(DecodeError::Checksum { .. })));
        assert!(matches!(
            decode_framed::<Body>(&bytes, M, 3, 4),
            Err(DecodeError::TooLarge { .. })
        ));
        // A body that checksums but is not a `Body`.
        let junk = encode_framed(M, 3, &(1u8,)).unwrap();
        assert!(matches!(dec(&junk), Err(DecodeError::Malformed(_))));
    }

    #[test]
    fn bare_bodies_round_trip_and_refuse_trailing_or_short_input() {
        let body = Body {
            a: 9,
            s: "x".into(),
            b: vec![4; 5],
        };
        let bytes = encode_body(&body).unwrap();
        assert_eq!(decode_body::<Body>(&bytes).unwrap(), body);
        let mut longer = bytes.clone();
        longer.push(0);
        assert_eq!(
            decode_body::<Body>(&longer),
            Err(DecodeError::TrailingBytes { extra: 1 })
        );
        assert!(matches!(
            decode_body::<Body>(&bytes[..bytes.len() - 1]),
            Err(DecodeError::Malformed(_))
        ));
    }
}
