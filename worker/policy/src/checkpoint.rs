//! The checkpoint directory both learned models use (`bc`, J-PARC): `config.json` beside
//! `model.safetensors`, identified by the SHA-256 of the two files, written through temporary
//! files and renames so a reader never sees half a checkpoint.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::Tensor;

use sha2::{Digest, Sha256};

use crate::error::{Result, WorkerError};

/// The config file in a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";
/// The weights file in a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// The bytes of `dir`'s config and weights; a missing file becomes `missing(dir, file name)`.
pub fn read(
    dir: &Path,
    missing: impl Fn(PathBuf, String) -> WorkerError,
) -> Result<(Vec<u8>, Vec<u8>)> {
    let mut out = Vec::with_capacity(2);
    for name in [CONFIG_FILE, WEIGHTS_FILE] {
        let p = dir.join(name);
        if !p.is_file() {
            return Err(missing(dir.to_owned(), name.to_owned()));
        }
        out.push(std::fs::read(&p).map_err(|source| WorkerError::Io { path: p, source })?);
    }
    let weights = out.pop().expect("BUG: two files read");
    let config = out.pop().expect("BUG: two files read");
    Ok((config, weights))
}

/// Write `config` and `tensors` into `dir` (created if needed); returns the checkpoint's hash.
pub fn write(dir: &Path, config: &[u8], tensors: &HashMap<String, Tensor>) -> Result<String> {
    let weights_tmp = staging(dir)?;
    candle_core::safetensors::save(tensors, &weights_tmp)?;
    let weights = std::fs::read(&weights_tmp).map_err(|source| WorkerError::Io {
        path: weights_tmp.clone(),
        source,
    })?;
    commit(dir, &weights_tmp, config, &weights)
}

/// Write a checkpoint's two files as given into `dir` (created if needed); returns the
/// checkpoint's hash.
pub fn write_bytes(dir: &Path, config: &[u8], weights: &[u8]) -> Result<String> {
    let weights_tmp = staging(dir)?;
    std::fs::write(&weights_tmp, weights).map_err(|source| WorkerError::Io {
        path: weights_tmp.clone(),
        source,
    })?;
    commit(dir, &weights_tmp, config, weights)
}

/// Creates `dir`; the temporary path the weights are written to before [`commit`].
fn staging(dir: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|source| WorkerError::Io {
        path: dir.to_owned(),
        source,
    })?;
    Ok(dir.join(format!("{WEIGHTS_FILE}.tmp")))
}

/// Writes the config beside the staged weights, then renames both into place, so a reader
/// never sees half a checkpoint; returns the hash.
fn commit(dir: &Path, weights_tmp: &Path, config: &[u8], weights: &[u8]) -> Result<String> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| WorkerError::Io { path, source }
    };
    let weights_path = dir.join(WEIGHTS_FILE);
    let config_path = dir.join(CONFIG_FILE);
    let ctmp = dir.join(format!("{CONFIG_FILE}.tmp"));
    std::fs::write(&ctmp, config).map_err(io(&ctmp))?;
    std::fs::rename(weights_tmp, &weights_path).map_err(io(&weights_path))?;
    std::fs::rename(&ctmp, &config_path).map_err(io(&config_path))?;
    Ok(checkpoint_hash(config, weights))
}

/// SHA-256 (hex) of a checkpoint's two files.
pub fn checkpoint_hash(config: &[u8], weights: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update(config);
    h.update(weights);
    hex::encode(h.finalize())
}
