//! The routes (all resources under `/v1`), their extractors, the response
//! types they share ([`PageOf`], [`Timestamp`]) and middleware: tokens,
//! request metrics, timeouts (not on the event stream), body limits, CORS,
//! compression (not on the event stream: tower-http's default predicate
//! skips `text/event-stream`) and request tracing.

mod annotations;
mod health;
mod jobs;
mod preview;
mod priors;
mod templates;
mod ui;

use super::auth::Access;
use super::error::{ApiError, ApiResult};
use super::state::AppState;
use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{DefaultBodyLimit, FromRequest, FromRequestParts, MatchedPath, Request, State};
use axum::handler::Handler;
use axum::http::{header, request::Parts, HeaderValue, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{on, MethodFilter};
use axum::Router;
use http_body::{Frame, SizeHint};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::trace::TraceLayer;

pub type AppStateRef = State<Arc<AppState>>;

type AppRouter = Router<Arc<AppState>>;

/// Builds a router and the list of its `(method, path)` routes together, so
/// the list (checked against `openapi.yaml`) is the router's.
#[derive(Default)]
struct Routes {
    router: AppRouter,
    list: Vec<(&'static str, &'static str)>,
}

impl Routes {
    fn add<H, T>(mut self, method: &'static str, path: &'static str, handler: H) -> Routes
    where
        H: axum::handler::Handler<T, Arc<AppState>>,
        T: 'static,
    {
        let filter = match method {
            "get" => MethodFilter::GET,
            "post" => MethodFilter::POST,
            "delete" => MethodFilter::DELETE,
            other => unreachable!("method {other} is not used"),
        };
        self.router = self.router.route(path, on(filter, handler));
        self.list.push((method, path));
        self
    }
}

/// The routes: (requests with a timeout, `/v1` streams, unauthenticated
/// probes) and every `(method, path)` they serve.
fn routes(
    upload_limit: usize,
) -> (
    AppRouter,
    AppRouter,
    AppRouter,
    Vec<(&'static str, &'static str)>,
) {
    let requests = Routes::default()
        .add("get", "/v1/templates", templates::list)
        .add(
            "post",
            "/v1/templates",
            templates::create.layer(DefaultBodyLimit::max(upload_limit)),
        )
        .add("get", "/v1/templates/{id}", templates::show)
        .add("delete", "/v1/templates/{id}", templates::delete)
        .add("get", "/v1/templates/{id}/mesh.glb", templates::mesh_glb)
        .add("get", "/v1/templates/{id}/tetmesh", templates::tetmesh)
        .add("post", "/v1/templates/{id}/preview", preview::preview)
        .add("get", "/v1/templates/{id}/annotations", annotations::list)
        .add(
            "post",
            "/v1/templates/{id}/annotations",
            annotations::create,
        )
        .add(
            "get",
            "/v1/templates/{id}/annotations/{set_id}",
            annotations::show,
        )
        .add(
            "post",
            "/v1/templates/{id}/annotations/{set_id}/photos/{image_id}",
            annotations::put_photo.layer(DefaultBodyLimit::max(upload_limit)),
        )
        .add(
            "get",
            "/v1/templates/{id}/annotations/{set_id}/photos/{image_id}",
            annotations::photo,
        )
        .add("get", "/v1/jobs", jobs::list)
        .add("post", "/v1/jobs", jobs::create)
        .add("get", "/v1/jobs/{id}", jobs::show)
        .add("post", "/v1/jobs/{id}/cancel", jobs::cancel)
        .add("get", "/v1/jobs/{id}/progress", jobs::progress)
        .add("get", "/v1/jobs/{id}/results", jobs::results)
        .add("get", "/v1/jobs/{id}/results/{file}", jobs::result_file)
        .add("get", "/v1/priors", priors::list)
        .add("post", "/v1/priors", priors::create)
        .add("get", "/v1/priors/{id}", priors::show)
        .add("delete", "/v1/priors/{id}", priors::delete)
        .add("get", "/v1/priors/{id}/stiffness.json", priors::stiffness);
    let streams = Routes::default().add("get", "/v1/jobs/{id}/events", jobs::events);
    let open = Routes::default()
        .add("get", "/healthz", health::healthz)
        .add("get", "/readyz", health::readyz)
        .add("get", "/metrics", health::metrics)
        .add("get", "/openapi.yaml", health::openapi)
        .add("get", "/", ui::index)
        .add("get", "/ui/{file}", ui::asset);
    let list = [&requests.list, &streams.list, &open.list]
        .into_iter()
        .flatten()
        .copied()
        .collect();
    (requests.router, streams.router, open.router, list)
}

/// Every `(method, path)` the router serves, paths as `openapi.yaml` writes them.
pub fn route_list() -> Vec<(&'static str, &'static str)> {
    routes(1).3
}

pub fn router(state: Arc<AppState>) -> Router {
    let config = &state.config;
    let (requests, streams, open, _) = routes(config.max_upload_bytes);
    let v1 = requests
        .layer(middleware::from_fn_with_state(state.clone(), timeout))
        .merge(streams)
        .layer(middleware::from_fn_with_state(state.clone(), authorize));
    let mut app = v1
        .merge(open)
        .route_layer(middleware::from_fn_with_state(state.clone(), count))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(config.max_json_bytes))
        .layer(CompressionLayer::new())
        .layer(TraceLayer::new_for_http())
        .layer(middleware::from_fn(close_when_unread));
    if let Some(cors) = cors(&config.cors_origins) {
        app = app.layer(cors);
    }
    app.with_state(state)
}

fn cors(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()))
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                header::HeaderName::from_static("last-event-id"),
            ])
            .expose_headers([header::LOCATION]),
    )
}

async fn not_found(method: Method, uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("no route {method} {}", uri.path()),
    )
}

async fn method_not_allowed(method: Method, uri: axum::http::Uri) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{method} is not allowed on {}", uri.path()),
    )
}

/// The token of an `Authorization: Bearer TOKEN` header; the scheme's name
/// is case-insensitive (RFC 9110 §11.1).
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim_start_matches(' '))
}

/// The POST routes a read token may call: they compute, and store nothing.
const READ_ONLY_POSTS: &[&str] = &["/v1/templates/{id}/preview"];

/// Bearer tokens: a read token may GET and call [`READ_ONLY_POSTS`],
/// everything else needs a write token.
async fn authorize(State(state): AppStateRef, request: Request, next: Next) -> Response {
    let Some(tokens) = &state.config.tokens else {
        return next.run(request).await;
    };
    let presented = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(bearer_token);
    let Some(presented) = presented else {
        return ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this server needs a bearer token (Authorization: Bearer TOKEN)",
        )
        .into_response();
    };
    let read_only_post = *request.method() == Method::POST
        && request
            .extensions()
            .get::<MatchedPath>()
            .is_some_and(|p| READ_ONLY_POSTS.contains(&p.as_str()));
    let needed = if matches!(*request.method(), Method::GET | Method::HEAD) || read_only_post {
        Access::Read
    } else {
        Access::Write
    };
    match tokens.access(presented.trim()) {
        None => ApiError::new(
            StatusCode::UNAUTHORIZED,
            "invalid_token",
            "the bearer token is not valid",
        )
        .into_response(),
        Some(granted) if granted < needed => ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            "this token may only read: writes need a write token",
        )
        .into_response(),
        Some(_) => next.run(request).await,
    }
}

/// A request body that records whether it was read to its end.
struct ReadToEnd {
    body: Body,
    done: Arc<AtomicBool>,
}

impl HttpBody for ReadToEnd {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let polled = Pin::new(&mut self.body).poll_frame(cx);
        if matches!(polled, Poll::Ready(None)) || self.body.is_end_stream() {
            self.done.store(true, Ordering::Relaxed);
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

/// An answer given before its request's body was read (a 401 or 403 to an
/// upload, a body over its limit) says `Connection: close`. hyper closes
/// such a connection anyway, since the unread rest would be read as the
/// next request; without the header a client may pool it and lose its next
/// request to the close (`IncompleteMessage`).
async fn close_when_unread(request: Request, next: Next) -> Response {
    let (parts, body) = request.into_parts();
    let done = Arc::new(AtomicBool::new(body.is_end_stream()));
    let body = Body::new(ReadToEnd {
        body,
        done: done.clone(),
    });
    let mut response = next.run(Request::from_parts(parts, body)).await;
    if !done.load(Ordering::Relaxed) {
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    response
}

/// HTTP requests by route and status, for `/metrics`.
async fn count(State(state): AppStateRef, request: Request, next: Next) -> Response {
    let method = request.method().to_string();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched".to_string(), |p| p.as_str().to_string());
    let response = next.run(request).await;
    state
        .metrics
        .request(&method, &route, response.status().as_u16());
    response
}

/// Non-streaming requests end within `request_timeout`.
async fn timeout(State(state): AppStateRef, request: Request, next: Next) -> Response {
    match tokio::time::timeout(state.config.request_timeout, next.run(request)).await {
        Ok(response) => response,
        Err(_) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "timeout",
            format!(
                "the request took longer than {} s",
                state.config.request_timeout.as_secs_f64()
            ),
        )
        .into_response(),
    }
}

/// `axum::Json` with rejections as [`ApiError`]s (400 malformed, 413, 415, 422).
pub struct Json<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for Json<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let axum::Json(value) = axum::Json::<T>::from_request(req, state).await?;
        Ok(Json(value))
    }
}

/// `axum::extract::Path` with rejections as [`ApiError`]s.
pub struct Path<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for Path<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Path(value) =
            axum::extract::Path::<T>::from_request_parts(parts, state).await?;
        Ok(Path(value))
    }
}

/// `axum::extract::Query` with rejections as [`ApiError`]s.
pub struct Query<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for Query<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Query(value) =
            axum::extract::Query::<T>::from_request_parts(parts, state).await?;
        Ok(Query(value))
    }
}

/// `?limit=&after=`: at most `limit` (1–1000, default 100) items with ids above `after`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Page {
    pub limit: Option<i64>,
    pub after: Option<i64>,
}

impl Page {
    pub fn limit(&self) -> ApiResult<i64> {
        match self.limit {
            None => Ok(100),
            Some(n) if (1..=1000).contains(&n) => Ok(n),
            Some(n) => Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                "invalid_query",
                format!("limit must be 1 to 1000, not {n}"),
            )),
        }
    }
}

/// A page of items (openapi.yaml's `…Page`), with the `after` of the next
/// page when there may be one.
#[derive(Debug, Serialize)]
pub struct PageOf<T> {
    pub items: Vec<T>,
    pub next_after: Option<i64>,
}

impl<T> PageOf<T> {
    /// `items` of a page of at most `limit`; `last_id` is the id of the last one.
    pub fn new(items: Vec<T>, last_id: Option<i64>, limit: i64) -> PageOf<T> {
        let next_after = last_id.filter(|_| items.len() as i64 == limit);
        PageOf { items, next_after }
    }
}

/// Unix milliseconds, serialised as RFC 3339 UTC text, e.g.
/// `2026-01-02T03:04:05.678Z` (openapi.yaml's `Timestamp`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timestamp(pub i64);

impl std::fmt::Display for Timestamp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (secs, milli) = (self.0.div_euclid(1000), self.0.rem_euclid(1000));
        let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
        // Howard Hinnant's civil-from-days.
        let z = days + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z - era * 146_097;
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = doy - (153 * mp + 2) / 5 + 1;
        let month = if mp < 10 { mp + 3 } else { mp - 9 };
        let year = yoe + era * 400 + i64::from(month <= 2);
        write!(
            f,
            "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{milli:03}Z",
            rem / 3600,
            rem % 3600 / 60,
            rem % 60
        )
    }
}

impl Serialize for Timestamp {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// A stored file as the response body.
pub fn file_response(bytes: Vec<u8>, content_type: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], bytes).into_response()
}

pub fn content_type_of(name: &str) -> &'static str {
    match name.rsplit('.').next() {
        Some("glb") => "model/gltf-binary",
        Some("obj") => "model/obj",
        Some("json") => "application/json",
        Some("jsonl") => "application/x-ndjson",
        _ => "application/octet-stream",
    }
}

/// Runs blocking work (mesh parsing, preparation, file reads) off the async threads.
/// Sets its flag when dropped: the request's future is gone (it timed out,
/// or its client went away), so the work it started stops.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

pub async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> T + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| ApiError::internal(format!("a blocking task failed: {e}")))
}

#[cfg(test)]
mod tests {
    use super::Timestamp;

    #[test]
    fn timestamps_of_known_instants() {
        assert_eq!(Timestamp(0).to_string(), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            Timestamp(951_782_400_123).to_string(),
            "2000-02-29T00:00:00.123Z"
        );
        assert_eq!(
            Timestamp(1_767_225_599_999).to_string(),
            "2025-12-31T23:59:59.999Z"
        );
        assert_eq!(
            serde_json::to_string(&Timestamp(0)).unwrap(),
            "\"1970-01-01T00:00:00.000Z\""
        );
    }
}
