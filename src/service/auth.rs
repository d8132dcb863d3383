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

fn bearer(req: &Request) -> Option<&str> {
    req.headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
}

/// What a browser can send: `?token=` (traded for a cookie by the page) or the cookie.
fn browser_token(req: &Request) -> Option<String> {
    let from_query = req.uri().query().and_then(|q| {
        q.split('&')
            .filter_map(|kv| kv.split_once('='))
            .find(|(k, _)| *k == "token")
            .map(|(_, v)| v.to_string())
    });
    from_query.or_else(|| {
        req.headers()
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(';'))
            .filter_map(|kv| kv.trim().split_once('='))
            .find(|(k, _)| *k == super::status::COOKIE)
            .map(|(_, v)| v.to_string())
    })
}

fn check(state: &Shared, req: &Request, need: Scope) -> Result<Caller, ApiError> {
    check_token(state, bearer(req), need)
}

fn check_token(state: &Shared, presented: Option<&str>, need: Scope) -> Result<Caller, ApiError> {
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

/// The status page: a read token as a bearer header, `?token=`, or the page's cookie.
pub async fn page(State(s): State<Shared>, req: Request, next: Next) -> Result<Response, ApiError> {
    let from_browser = browser_token(&req);
    let presented = bearer(&req).map(String::from).or(from_browser);
    let caller = check_token(&s, presented.as_deref(), Scope::Read)?;
    let mut req = req;
    req.extensions_mut().insert(caller);
    Ok(next.run(req).await)
}
