//! Bearer tokens: every route but `/healthz` needs one of the right scope (401 without a
//! valid token, 403 with one of another scope).

use super::config::Scope;
use super::error::ApiError;
use super::state::Shared;
use axum::extract::{Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::Response;

/// Who called: the name of the token's entry in the config (what the audit log records).
#[derive(Debug, Clone)]
pub struct Caller(pub String);

fn check(state: &Shared, req: &Request, need: Scope) -> Result<Caller, ApiError> {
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
    match state.config.token(token) {
        None => Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "unknown token",
        )),
        Some(t) if t.scope.allows(need) => Ok(Caller(t.name.clone())),
        Some(t) => Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            format!(
                "this route needs a {} token; this one is {}",
                need.as_str(),
                t.scope.as_str()
            ),
        )),
    }
}

pub async fn read(State(s): State<Shared>, req: Request, next: Next) -> Result<Response, ApiError> {
    let caller = check(&s, &req, Scope::Read)?;
    let mut req = req;
    req.extensions_mut().insert(caller);
    Ok(next.run(req).await)
}

pub async fn ingest(
    State(s): State<Shared>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let caller = check(&s, &req, Scope::Ingest)?;
    let mut req = req;
    req.extensions_mut().insert(caller);
    Ok(next.run(req).await)
}

pub async fn admin(
    State(s): State<Shared>,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let caller = check(&s, &req, Scope::Admin)?;
    let mut req = req;
    req.extensions_mut().insert(caller);
    Ok(next.run(req).await)
}
