//! The one error type of the API: `{"error": {"code", "message", "details"}}`
//! with the status of docs/design.md §4 (400 malformed, 401/403 tokens, 404, 409
//! state conflict, 413 too large, 415 content type, 422 invalid).

use axum::extract::rejection::{BytesRejection, JsonRejection, PathRejection, QueryRejection};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde_json::{json, Value};
use sqlx::error::ErrorKind;

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
    pub details: Value,
    /// Seconds for a `Retry-After` header (503 `busy`).
    pub retry_after: Option<u32>,
}

pub type ApiResult<T> = Result<T, ApiError>;

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError {
            status,
            code,
            message: message.into(),
            details: Value::Null,
            retry_after: None,
        }
    }

    pub fn details(mut self, details: Value) -> ApiError {
        self.details = details;
        self
    }

    pub fn malformed(message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, "malformed", message)
    }

    pub fn invalid(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }

    pub fn not_found(what: &str, id: i64) -> ApiError {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no {what} with id {id}"),
        )
        .details(json!({ "resource": what, "id": id }))
    }

    pub fn conflict(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::CONFLICT, code, message)
    }

    pub fn too_large(limit: usize) -> ApiError {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            format!("the request body is over the limit of {limit} bytes"),
        )
        .details(json!({ "limit_bytes": limit }))
    }

    pub fn unsupported_media_type(message: impl Into<String>) -> ApiError {
        ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            message,
        )
    }

    /// 503 `busy`: try again in `retry_after` seconds.
    pub fn busy(message: impl Into<String>, retry_after: u32) -> ApiError {
        ApiError {
            retry_after: Some(retry_after),
            ..ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "busy", message)
        }
    }

    pub fn internal(message: impl std::fmt::Display) -> ApiError {
        tracing::error!("internal error: {message}");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            message.to_string(),
        )
    }
}

/// The body of an error response (openapi.yaml's `Error`).
#[derive(Debug, Serialize)]
struct ErrorBody<'a> {
    error: ErrorFields<'a>,
}

#[derive(Debug, Serialize)]
struct ErrorFields<'a> {
    code: &'static str,
    message: &'a str,
    details: &'a Value,
}

impl ApiError {
    /// The body of the response: `{"error": {"code", "message", "details"}}`.
    pub fn body_json(&self) -> Vec<u8> {
        let body = ErrorBody {
            error: ErrorFields {
                code: self.code,
                message: &self.message,
                details: &self.details,
            },
        };
        serde_json::to_vec(&body).expect("an error body serialises")
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let content_type = [(header::CONTENT_TYPE, "application/json")];
        let mut response = (self.status, content_type, self.body_json()).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        if let Some(seconds) = self.retry_after {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
        }
        response
    }
}

/// SQLite's primary result code for a full disk (or database size limit).
const SQLITE_FULL: &str = "13";

/// 507 `storage_full`: nothing was stored; retry once space is freed.
fn storage_full(e: impl std::fmt::Display) -> ApiError {
    tracing::error!("storage full: {e}");
    ApiError::new(
        StatusCode::INSUFFICIENT_STORAGE,
        "storage_full",
        format!("the server's disk is full, nothing was stored: {e}"),
    )
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> ApiError {
        match &e {
            sqlx::Error::Database(d) if d.code().is_some_and(|c| c == SQLITE_FULL) => {
                storage_full(format!("database: {e}"))
            }
            // A row this request refers to was deleted, or one it creates
            // was created, by a request that committed first (PostgreSQL
            // runs write transactions side by side).
            sqlx::Error::Database(d)
                if matches!(
                    d.kind(),
                    ErrorKind::ForeignKeyViolation | ErrorKind::UniqueViolation
                ) =>
            {
                ApiError::conflict(
                    "concurrent_change",
                    format!("a concurrent request changed what this one uses; retry ({e})"),
                )
            }
            _ => ApiError::internal(format!("database: {e}")),
        }
    }
}

impl From<std::io::Error> for ApiError {
    fn from(e: std::io::Error) -> ApiError {
        match e.kind() {
            std::io::ErrorKind::StorageFull => storage_full(format!("storage: {e}")),
            _ => ApiError::internal(format!("storage: {e}")),
        }
    }
}

/// A body over its limit shows as a 413 inside axum's rejections.
fn body_error(status: StatusCode, text: String) -> ApiError {
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(status, "payload_too_large", text)
    } else {
        ApiError::malformed(text)
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> ApiError {
        match &r {
            JsonRejection::MissingJsonContentType(_) => {
                ApiError::unsupported_media_type("expected Content-Type: application/json")
            }
            JsonRejection::JsonDataError(_) => ApiError::invalid("invalid_body", r.body_text()),
            JsonRejection::JsonSyntaxError(_) => {
                ApiError::new(StatusCode::BAD_REQUEST, "malformed_json", r.body_text())
            }
            _ => body_error(r.status(), r.body_text()),
        }
    }
}

impl From<BytesRejection> for ApiError {
    fn from(r: BytesRejection) -> ApiError {
        body_error(r.status(), r.body_text())
    }
}

impl From<QueryRejection> for ApiError {
    fn from(r: QueryRejection) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", r.body_text())
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, "invalid_path", r.body_text())
    }
}
