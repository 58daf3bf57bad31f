//! Uploads of recorded episodes' media ([`MediaUpload`], `<ns>/rpc/media` or
//! `POST /api/worker/media`): checked against the uploader's lease and the bytes' address, stored
//! once in the media directory, and recorded in the `media` table. The report that names them
//! links them to the episode (`report.rs`).

use base64::Engine as _;
use faultgrid_schemas::record::{MediaAck, MediaAddress, MediaUpload};

use super::{Scheduler, sql};
use crate::error::{Error, Result};
use crate::media::MediaStore;

/// The largest piece of media accepted (decoded): an episode's video at stride 1 stays well below.
pub const MAX_MEDIA_BYTES: usize = 12 * 1024 * 1024;

impl Scheduler {
    /// Where this orchestrator keeps media; `None` when it keeps none (an in-memory store).
    pub fn media(&self) -> Option<MediaStore> {
        self.config.media_dir.as_ref().map(MediaStore::new)
    }

    /// Stores one upload (see the module docs).
    pub async fn store_media(&self, up: &MediaUpload) -> Result<MediaAck> {
        let store = self.media().ok_or_else(|| {
            Error::Conflict(
                "this orchestrator keeps no media: serve it with a database file (`faultgrid \
                 serve --db FILE` keeps them in FILE's `.media` directory)"
                    .into(),
            )
        })?;
        let holder: Option<String> = sqlx::query_scalar(sql!("lease_worker"))
            .bind(up.lease_id)
            .fetch_optional(&self.store.writer)
            .await?;
        if holder.as_deref() != Some(up.worker.as_str()) {
            return Err(Error::Conflict(format!(
                "lease {} is not worker {}'s: media are accepted only for an episode the worker ran",
                up.lease_id, up.worker
            )));
        }
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(&up.data)
            .map_err(|e| Error::Conflict(format!("media data is not base64: {e}")))?;
        if bytes.len() > MAX_MEDIA_BYTES {
            return Err(Error::Conflict(format!(
                "{} bytes of media: at most {MAX_MEDIA_BYTES} (record at a larger record_stride)",
                bytes.len()
            )));
        }
        let sha256 = MediaAddress::of(&bytes);
        if sha256 != up.sha256 {
            return Err(Error::Conflict(format!(
                "media address {} does not match its bytes ({sha256}): corrupted in transit",
                up.sha256
            )));
        }
        let new = store.put(&sha256, &bytes).await?;
        sqlx::query(sql!("insert_media"))
            .bind(sha256.as_str())
            .bind(up.kind.as_str())
            .bind(bytes.len() as i64)
            .bind(self.clock.now_ms())
            .execute(&self.store.writer)
            .await?;
        Ok(MediaAck { sha256, new })
    }
}
