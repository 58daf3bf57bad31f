//! Recorded episodes' media: `GET /api/media/{sha256}` serves the stored bytes (a video with
//! byte ranges, so a browser's `<video>` can seek; a trace as gzip-encoded JSON), immutable and
//! cached by address; `GET /api/cells/{cell}/episodes/{episode}/media` lists an episode's video
//! and trace, or says why there is none.

use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use faultgrid_schemas::record::{MediaAddress, MediaKind, MediaRef};

use super::ApiContext;
use crate::error::Error;

pub(super) fn router() -> Router<ApiContext> {
    Router::new()
        .route("/api/media/{sha256}", get(media))
        .route(
            "/api/cells/{cell}/episodes/{episode}/media",
            get(episode_media),
        )
}

async fn media(
    State(ctx): State<ApiContext>,
    Path(sha256): Path<String>,
    headers: HeaderMap,
) -> Result<Response, Error> {
    let sha256: MediaAddress = sha256.parse().map_err(Error::BadRequest)?;
    let Some((kind, _)) = ctx.views.media_row(sha256.as_str()).await? else {
        return Err(Error::NoData(format!("no media stored at {sha256}")));
    };
    let store = ctx.scheduler.media().ok_or_else(|| {
        Error::NoData("this orchestrator keeps no media (it runs without a database file)".into())
    })?;
    let bytes = store.read(&sha256).await?;
    let mut out = HeaderMap::new();
    out.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(kind.content_type()),
    );
    if let Some(enc) = kind.content_encoding() {
        out.insert(header::CONTENT_ENCODING, HeaderValue::from_static(enc));
    }
    out.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("public, max-age=31536000, immutable"),
    );
    out.insert(
        header::ETAG,
        HeaderValue::from_str(&format!("\"{sha256}\"")).expect("BUG: hex is a header value"),
    );
    out.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    let range = headers
        .get(header::RANGE)
        .and_then(|v| v.to_str().ok())
        .filter(|_| kind == MediaKind::Video);
    match range.map(|r| byte_range(r, bytes.len())) {
        None => Ok((StatusCode::OK, out, bytes).into_response()),
        Some(Some((start, end))) => {
            out.insert(
                header::CONTENT_RANGE,
                HeaderValue::from_str(&format!("bytes {start}-{end}/{}", bytes.len()))
                    .expect("BUG: digits are a header value"),
            );
            Ok((
                StatusCode::PARTIAL_CONTENT,
                out,
                bytes[start..=end].to_vec(),
            )
                .into_response())
        }
        Some(None) => {
            out.insert(
                header::CONTENT_RANGE,
                HeaderValue::from_str(&format!("bytes */{}", bytes.len()))
                    .expect("BUG: digits are a header value"),
            );
            Ok((StatusCode::RANGE_NOT_SATISFIABLE, out).into_response())
        }
    }
}

/// The one range of `bytes=START-END`, `bytes=START-` or `bytes=-SUFFIX` within `len` bytes, as
/// inclusive bounds; `None` when it is malformed, several, or outside the file.
fn byte_range(spec: &str, len: usize) -> Option<(usize, usize)> {
    let (a, b) = spec.strip_prefix("bytes=")?.split_once('-')?;
    if len == 0 || b.contains(',') {
        return None;
    }
    let (start, end) = match (a.trim(), b.trim()) {
        ("", suffix) => {
            let n: usize = suffix.parse().ok()?;
            (len.checked_sub(n.min(len))?, len - 1)
        }
        (s, "") => (s.parse().ok()?, len - 1),
        (s, e) => (s.parse().ok()?, e.parse::<usize>().ok()?.min(len - 1)),
    };
    (start <= end && start < len).then_some((start, end))
}

/// What an episode has recorded (each piece at `/api/media/{sha256}`), or why nothing.
async fn episode_media(
    State(ctx): State<ApiContext>,
    path: Result<Path<(String, String)>, PathRejection>,
) -> Result<Json<Vec<MediaRef>>, Error> {
    let Path((cell, episode)) =
        path.map_err(|e| Error::BadRequest(format!("bad path: {}", e.body_text())))?;
    let episode = super::sweeps::parse_id(&episode)
        .ok()
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| {
            Error::BadRequest(format!("bad episode `{episode}`: an index 0..=4294967295"))
        })?;
    let media = ctx.views.episode_media(&cell, episode).await?;
    if media.is_empty() {
        let why = match ctx.views.cell_identity(&cell, episode).await? {
            None => format!("no cell {cell}: cell ids are in GET /api/sweeps/{{id}}/cells"),
            Some((task, _, _, _, false)) => {
                format!("episode {episode} of cell {cell} ({task}) is not stored (yet)")
            }
            Some((task, fault, backbone, calibrator, true)) => format!(
                "episode {episode} of cell {cell} was not recorded: a sweep records the episodes \
                 it runs when its spec sets `record` (\"failures\", \"all\" or \"sample:K\"), \
                 and an episode already stored is not run again. Render this one by deterministic \
                 replay with `faultgrid env run --task {task} --init {episode} --fault {fault} \
                 --backbone {backbone} --calibrator {calibrator} --video ep.mp4 --trace ep.json` \
                 (a built-in backbone gives the frames the sweep would have recorded)"
            ),
        };
        return Err(Error::NotRecorded(why));
    }
    Ok(Json(media))
}

#[cfg(test)]
mod tests {
    use super::byte_range;

    #[test]
    fn ranges_are_read_as_rfc_9110_says() {
        assert_eq!(byte_range("bytes=0-99", 1000), Some((0, 99)));
        assert_eq!(byte_range("bytes=900-", 1000), Some((900, 999)));
        assert_eq!(byte_range("bytes=-100", 1000), Some((900, 999)));
        assert_eq!(byte_range("bytes=990-2000", 1000), Some((990, 999)));
        assert_eq!(byte_range("bytes=1000-", 1000), None);
        assert_eq!(byte_range("bytes=5-1", 1000), None);
        assert_eq!(byte_range("bytes=0-1,5-9", 1000), None);
        assert_eq!(byte_range("items=0-1", 1000), None);
    }
}
