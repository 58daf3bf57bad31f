//! The media directory: recorded episodes' videos and traces as files named by the SHA-256 of
//! their bytes (`<dir>/<first two hex digits>/<sha256>`), written once, atomically (a temporary
//! file renamed into place), never changed. The `media` table says what each address holds;
//! `GET /api/media/{sha256}` serves them.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// Where media files live.
#[derive(Debug, Clone)]
pub struct MediaStore {
    dir: PathBuf,
}

/// The SHA-256 of `bytes`, lowercase hex: a media address.
pub fn address(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Whether `s` is spelled as an address (64 lowercase hex digits).
pub fn is_address(s: &str) -> bool {
    s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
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
    pub fn path(&self, sha256: &str) -> PathBuf {
        debug_assert!(is_address(sha256));
        self.dir.join(&sha256[..2]).join(sha256)
    }

    /// Stores `bytes` under their address; returns whether they were new.
    pub async fn put(&self, sha256: &str, bytes: &[u8]) -> Result<bool> {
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
    pub async fn read(&self, sha256: &str) -> Result<Vec<u8>> {
        let path = self.path(sha256);
        tokio::fs::read(&path).await.map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })
    }
}
