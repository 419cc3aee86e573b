//! The model's life: its parameter layout, how it is quantized (AASQ), the file that holds
//! it, the envelope an agent uploads it in, and how the core aggregates the uploads.

pub mod aasq;
pub mod aggregate;
pub mod envelope;
pub mod file;
pub mod params;
pub mod quant;

pub use file::{
    Encoding, FORMAT_VERSION, MAGIC, MAX_FILE_BYTES, MAX_META_LEN, MAX_NAME_LEN, MAX_PARAMS,
    MAX_RANK, MAX_TENSORS, ModelMeta, QuantModel, QuantTensor, check_arch, decode_params,
};
