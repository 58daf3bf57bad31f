//! The HTTP edge of [`Error`]: status codes, the stable JSON error shape, and extractors whose
//! rejections use it.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use faultgrid_client::ClientError;
use faultgrid_schemas::api::{ApiError, ApiErrorBody};
use faultgrid_schemas::sweep::SpecError;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;

use crate::error::Error;

impl Error {
    /// The HTTP status this error answers with.
    pub fn status_code(&self) -> StatusCode {
        match self {
            Error::Spec(SpecError::Parse { .. }) | Error::BadRequest(_) => StatusCode::BAD_REQUEST,
            Error::Spec(SpecError::Invalid(_)) => StatusCode::UNPROCESSABLE_ENTITY,
            Error::SweepNotFound(_) | Error::NoData(_) | Error::NotRecorded(_) => {
                StatusCode::NOT_FOUND
            }
            Error::Render(_) => StatusCode::SERVICE_UNAVAILABLE,
            Error::Conflict(_) => StatusCode::CONFLICT,
            Error::Unauthorized => StatusCode::UNAUTHORIZED,
            Error::Client(ClientError::Api { status, .. }) => {
                StatusCode::from_u16(*status).unwrap_or(StatusCode::BAD_GATEWAY)
            }
            Error::Client(ClientError::Unreachable { .. } | ClientError::CorruptMedia { .. }) => {
                StatusCode::BAD_GATEWAY
            }
            Error::Db(_)
            | Error::Migrate(_)
            | Error::Corrupt(_)
            | Error::Bus(_)
            | Error::Io { .. } => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    fn code(&self) -> &'static str {
        match self {
            Error::Spec(_) => "invalid_spec",
            Error::BadRequest(_) => "bad_request",
            Error::SweepNotFound(_) => "not_found",
            Error::Conflict(_) => "conflict",
            Error::Unauthorized => "unauthorized",
            Error::NoData(_) => "no_data",
            Error::NotRecorded(_) => "not_recorded",
            Error::Render(_) => "unavailable",
            _ => "internal",
        }
    }
}

/// An error answer with an explicit status and code (extractor rejections, fallbacks).
pub struct HttpError {
    /// Status.
    pub status: StatusCode,
    /// Stable code.
    pub code: &'static str,
    /// Message.
    pub message: String,
}

impl HttpError {
    /// A new error answer.
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        HttpError {
            status,
            code,
            message: message.into(),
        }
    }
}

fn body(
    code: &str,
    message: String,
    issues: Vec<faultgrid_schemas::SpecIssue>,
) -> axum::Json<ApiError> {
    axum::Json(ApiError {
        error: ApiErrorBody {
            code: code.to_owned(),
            message,
            issues,
        },
    })
}

impl IntoResponse for HttpError {
    fn into_response(self) -> Response {
        (self.status, body(self.code, self.message, vec![])).into_response()
    }
}

impl From<Error> for HttpError {
    fn from(e: Error) -> Self {
        HttpError::new(e.status_code(), e.code(), e.to_string())
    }
}

impl IntoResponse for Error {
    fn into_response(self) -> Response {
        let status = self.status_code();
        // A render error says what to install on this host: not an internal detail.
        if status.is_server_error() && !matches!(self, Error::Render(_)) {
            // Internal details go to the log, not to the client.
            tracing::error!(error = %self, "request failed");
            return (
                status,
                body(
                    "internal",
                    "internal error; the orchestrator's log has the details".into(),
                    vec![],
                ),
            )
                .into_response();
        }
        let issues = match &self {
            Error::Spec(e) => e.issues(),
            _ => vec![],
        };
        let mut response = (status, body(self.code(), self.to_string(), issues)).into_response();
        if matches!(self, Error::Unauthorized) {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

/// A JSON body parsed with the field path in its error (`reports[3].outcome: unknown variant`),
/// answering 400 on malformed JSON, 413 on an oversized body and 415 on a non-JSON content type.
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + JsonSchema> FromRequest<S> for ApiJson<T> {
    type Rejection = HttpError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if let Some(ct) = req.headers().get(header::CONTENT_TYPE) {
            let ct = ct.to_str().unwrap_or_default();
            if !ct.starts_with("application/json") {
                return Err(HttpError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    "unsupported_media_type",
                    format!("content type `{ct}` is not supported: send application/json"),
                ));
            }
        }
        let bytes = read_body(req, state).await?;
        parse_json(&bytes).map(ApiJson)
    }
}

/// Reads a whole body, mapping the body-limit rejection to 413.
pub async fn read_body<S: Send + Sync>(req: Request, state: &S) -> Result<Bytes, HttpError> {
    Bytes::from_request(req, state).await.map_err(|rejection| {
        let status = rejection.status();
        let code = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "payload_too_large"
        } else {
            "bad_request"
        };
        HttpError::new(status, code, rejection.body_text())
    })
}

/// Parses JSON bytes with the failing field's path in the error. A body the type refuses only
/// because it sends an integer as `2893.0` (which JSON Schema, and so the API document, counts as
/// an integer) is read again with those numbers as integers.
pub fn parse_json<T: DeserializeOwned + JsonSchema>(bytes: &[u8]) -> Result<T, HttpError> {
    match parse_json_exact(bytes) {
        Err(refused) => match integral_floats_fixed::<T>(bytes) {
            Some(fixed) => parse_json_exact(&fixed),
            None => Err(refused),
        },
        ok => ok,
    }
}

/// `bytes` with every integral float that `T`'s schema declares `integer` written as an integer,
/// if `bytes` is JSON and has one.
pub fn integral_floats_fixed<T: JsonSchema>(bytes: &[u8]) -> Option<Vec<u8>> {
    let mut value: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    let document = serde_json::to_value(schemars::schema_for!(T)).expect("BUG: a schema is JSON");
    faultgrid_schemas::json_schema::integral_floats_as_integers(&mut value, &document)
        .then(|| serde_json::to_vec(&value).expect("BUG: a value serialises"))
}

fn parse_json_exact<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, HttpError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut *de).map_err(|e| {
        HttpError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("malformed JSON body at `{}`: {}", e.path(), e.inner()),
        )
    })?;
    de.end().map_err(|e| {
        HttpError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            format!("malformed JSON body: {e}"),
        )
    })?;
    Ok(value)
}
