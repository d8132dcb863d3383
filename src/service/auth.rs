//! Bearer tokens: every route but `/healthz` needs one of the right scope (401 without a
//! valid token, 403 with one of another scope).

use super::config::Scope;
use super::error::ApiError;
use super::state::Shared;
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::Response;

fn check(state: &Shared, req: &Request, need: Scope) -> Result<(), ApiError> {
    let presented = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim);
    let Some(token) = presented else {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "missing bearer token (Authorization: Bearer <token>)",
        ));
    };
    match state.config.scope_of(token) {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "unknown token",
        )),
        Some(s) if s.allows(need) => Ok(()),
        Some(s) => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!(
                "this route needs a {} token; this one is {}",
                need.as_str(),
                s.as_str()
            ),
        )),
    }
}

pub async fn read(State(s): State<Shared>, req: Request, next: Next) -> Result<Response, ApiError> {
    check(&s, &req, Scope::Read)?;
    Ok(next.run(req).await)
}

pub async fn ingest(
    State(s): State<Shared>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    check(&s, &req, Scope::Ingest)?;
    Ok(next.run(req).await)
}

pub async fn admin(
    State(s): State<Shared>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    check(&s, &req, Scope::Admin)?;
    Ok(next.run(req).await)
}
