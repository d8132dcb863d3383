//! `ApiError`: every failed request answers JSON `{"error": {"code", "message"}}` with a
//! status that says whose fault it was.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use collab_registry::RegistryError;
use serde_json::json;

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code,
            message: message.into(),
        }
    }

    pub fn internal(e: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", e.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = json!({"error": {"code": self.code, "message": self.message}});
        (self.status, Json(body)).into_response()
    }
}

impl From<RegistryError> for ApiError {
    fn from(e: RegistryError) -> Self {
        use RegistryError as E;
        let (status, code) = match &e {
            E::UnknownModel(_)
            | E::UnknownVersion { .. }
            | E::UnknownAlias { .. }
            | E::UnknownDecision(_) => (StatusCode::NOT_FOUND, "not_found"),
            E::NoRegistry(_) => (StatusCode::NOT_FOUND, "no_registry"),
            E::BadRef(_) | E::BadName { .. } | E::BadRules { .. } | E::BadEvaluation { .. } => {
                (StatusCode::BAD_REQUEST, "bad_request")
            }
            E::GateRefused(_) | E::Rollback { .. } => (StatusCode::CONFLICT, "conflict"),
            E::ArtifactCorrupt { .. } => (StatusCode::INTERNAL_SERVER_ERROR, "artifact_corrupt"),
            E::RemoteArtifact { .. } => (StatusCode::BAD_GATEWAY, "remote_artifact"),
            _ => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        };
        ApiError::new(status, code, e.to_string())
    }
}

impl From<collab_curate::CurateError> for ApiError {
    fn from(e: collab_curate::CurateError) -> Self {
        let status = match e.kind() {
            "not_found" | "no_such_version" => StatusCode::NOT_FOUND,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, "dataset", e.to_string())
    }
}
