//! The HTTP face of the core: routes, auth, errors, the OpenAPI document and the live page.

pub mod auth;
pub mod context;
pub mod error;
pub mod field;
pub mod limits;
pub mod live;
pub mod mapping;
pub mod openapi;
pub mod responder;
pub mod router;
