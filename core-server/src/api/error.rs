//! The one error type of the HTTP layer: every failure becomes a JSON `{"error", "detail"}` body
//! with the right status, and the cause goes to the log.

use axum::Json;
use axum::extract::rejection::{BytesRejection, JsonRejection};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use xface_protocol::wire::ErrorBody;

use crate::operation::command::WriteError;
use crate::operation::federation::UploadError;

/// A failed request, named by what the caller did wrong (4xx) or what broke inside (5xx).
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// No or malformed `Authorization: Bearer` header, or an unknown token.
    #[error("{0}")]
    Unauthorized(String),
    /// A valid token used for another agent's id.
    #[error("{0}")]
    Forbidden(String),
    /// Malformed body: not JSON, wrong content type, unparsable path.
    #[error("{0}")]
    BadRequest(String),
    /// Well-formed but invalid: shape, range, finiteness, off-grid cells.
    #[error("{0}")]
    Invalid(String),
    /// The agent must join before it reports.
    #[error("{0}")]
    NotFound(String),
    /// An upload for the wrong round or from too old a base model.
    #[error("{0}")]
    Conflict(String),
    /// A join from an agent of another major protocol version: `409` like any conflict, with
    /// its own code so an agent can tell "upgrade one side" from a retryable conflict.
    #[error("{0}")]
    IncompatibleProtocol(String),
    #[error("{0}")]
    TooLarge(String),
    /// The agent exceeded its request rate.
    #[error("{0}")]
    RateLimited(String),
    /// The store cannot make writes durable (disk failure): writes are refused until restart.
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
}

impl AppError {
    /// The status code and the short machine-readable code.
    pub fn parts(&self) -> (StatusCode, &'static str) {
        match self {
            AppError::Unauthorized(_) => (StatusCode::UNAUTHORIZED, "unauthorized"),
            AppError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden"),
            AppError::BadRequest(_) => (StatusCode::BAD_REQUEST, "bad_request"),
            AppError::Invalid(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid"),
            AppError::NotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            AppError::Conflict(_) => (StatusCode::CONFLICT, "conflict"),
            AppError::IncompatibleProtocol(_) => (StatusCode::CONFLICT, "incompatible_protocol"),
            AppError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large"),
            AppError::RateLimited(_) => (StatusCode::TOO_MANY_REQUESTS, "rate_limited"),
            AppError::Unavailable(_) => (StatusCode::SERVICE_UNAVAILABLE, "unavailable"),
            AppError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        }
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        let (status, code) = self.parts();
        if status.is_server_error() {
            tracing::error!(error = %self, "request failed");
        } else {
            tracing::debug!(status = status.as_u16(), error = %self, "request rejected");
        }
        let body = ErrorBody {
            error: code.to_owned(),
            detail: self.to_string(),
        };
        (status, Json(body)).into_response()
    }
}

impl From<JsonRejection> for AppError {
    fn from(r: JsonRejection) -> Self {
        match &r {
            JsonRejection::JsonDataError(_) => AppError::Invalid(r.body_text()),
            JsonRejection::BytesRejection(b) if is_too_large(b) => {
                AppError::TooLarge(r.body_text())
            }
            _ if r.status() == StatusCode::PAYLOAD_TOO_LARGE => AppError::TooLarge(r.body_text()),
            _ => AppError::BadRequest(r.body_text()),
        }
    }
}

impl From<BytesRejection> for AppError {
    fn from(r: BytesRejection) -> Self {
        if is_too_large(&r) {
            AppError::TooLarge(r.body_text())
        } else {
            AppError::BadRequest(r.body_text())
        }
    }
}

fn is_too_large(r: &BytesRejection) -> bool {
    r.status() == StatusCode::PAYLOAD_TOO_LARGE
}

/// The writer's refusals as the caller sees them.
impl From<WriteError> for AppError {
    fn from(e: WriteError) -> Self {
        match e {
            WriteError::UnknownAgent(id) => AppError::NotFound(format!(
                "agent {id} has not joined; POST /v1/agents/{id}/join first"
            )),
            WriteError::Upload(
                e @ (UploadError::Stale { .. } | UploadError::FutureRound { .. }),
            ) => AppError::Conflict(e.to_string()),
            WriteError::Upload(e @ UploadError::WrongAgent { .. }) => {
                AppError::Forbidden(e.to_string())
            }
            WriteError::Upload(e) => AppError::Invalid(e.to_string()),
            // Also a cell that is not free: which cells are obstacles is the map's, not
            // something a request's shape can get wrong.
            WriteError::Word(e) => AppError::Conflict(e.to_string()),
            WriteError::NotDurable => AppError::Unavailable(
                "journal write failed; retry later (the core recovers by itself)".into(),
            ),
        }
    }
}
