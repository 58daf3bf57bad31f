//! The media directory: recorded episodes' videos and traces as files named by the SHA-256 of
//! their bytes (`<dir>/<first two hex digits>/<sha256>`), written once, atomically (a temporary
//! file renamed into place), never changed. The `media` table says what each address holds;
//! `GET /api/media/{sha256}` serves them.

use std::path::{Path, PathBuf};

use faultgrid_schemas::record::MediaAddress;

use crate::error::{Error, Result};

/// Where media files live.
#[derive(Debug, Clone)]
pub struct MediaStore {
    dir: PathBuf,
}

impl MediaStore {
    /// Media under `dir` (made on the first write).
    pub fn new(dir: impl Into<PathBuf>) -> MediaStore {
        MediaStore { dir: dir.into() }
    }

    /// The directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where address `sha256` lives.
    pub fn path(&self, sha256: &MediaAddress) -> PathBuf {
        let hex = sha256.as_str();
        self.dir.join(&hex[..2]).join(hex)
    }

    /// Stores `bytes` under their address; returns whether they were new.
    pub async fn put(&self, sha256: &MediaAddress, bytes: &[u8]) -> Result<bool> {
        let path = self.path(sha256);
        if tokio::fs::try_exists(&path).await.unwrap_or(false) {
            return Ok(false);
        }
        let io = |p: &Path| {
            let p = p.display().to_string();
            move |source| Error::Io { path: p, source }
        };
        let parent = path
            .parent()
            .expect("BUG: an address has a parent directory");
        tokio::fs::create_dir_all(parent)
            .await
            .map_err(io(parent))?;
        let tmp = parent.join(format!(".{sha256}.{}", std::process::id()));
        tokio::fs::write(&tmp, bytes).await.map_err(io(&tmp))?;
        tokio::fs::rename(&tmp, &path).await.map_err(io(&path))?;
        Ok(true)
    }

    /// The bytes at `sha256`.
    pub async fn read(&self, sha256: &MediaAddress) -> Result<Vec<u8>> {
        let path = self.path(sha256);
        tokio::fs::read(&path).await.map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })
    }
}
