//! `bc`: a small learned policy, a stand-in for a VLA. An MLP trained by behaviour cloning on
//! fault-free demonstrations of [`crate::scripted`]; like a VLA it has only seen healthy-robot
//! trajectories, so under a fault its errors compound off the training distribution.
//!
//! # Layout
//! - [`features`]: what the policy sees ([`features::OBS_LAYOUT`]): hand state, joint state,
//!   the active goal's object and destination and every scene body, in the robot base frame,
//!   plus a one-hot of the task.
//! - [`policy`]: the network, its checkpoint (`model.safetensors` + `config.json`) and the
//!   validation done on load.
//!
//! Demonstrations and training are `faultgrid-research`'s (`faultgrid_research::bc`).
//!
//! Names in the registry: `bc` loads [`default_checkpoint_dir`], `bc:PATH` the checkpoint in
//! `PATH`. The identity's version carries the checkpoint's content hash.

pub mod features;
pub mod policy;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::backbone::{Action, Backbone, BackboneEpisode, BackboneIdentity, EpisodeStart, Query};
use crate::error::{Result, WorkerError};
use features::FeatureExtractor;
use policy::{BcPolicy, CONFIG_FORMAT};

/// Where `bc` (without a path) looks: `$FAULTGRID_BC`, else `$FAULTGRID_CACHE/bc/default`, else
/// `~/.cache/faultgrid/bc/default`.
pub fn default_checkpoint_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("FAULTGRID_BC") {
        return PathBuf::from(p);
    }
    faultgrid_schemas::pack::cache_dir()
        .join("bc")
        .join("default")
}

/// The behaviour-cloned backbone: a loaded checkpoint, shared read-only by its episodes.
#[derive(Debug, Clone)]
pub struct Bc {
    policy: Arc<BcPolicy>,
}

impl Bc {
    /// Registry name.
    pub const NAME: &'static str = "bc";

    /// Load and validate the checkpoint in `dir`.
    pub fn load(dir: &Path) -> Result<Bc> {
        Ok(Bc::new(BcPolicy::load(dir)?))
    }

    /// Wrap a policy (loaded or freshly trained and saved).
    pub fn new(policy: BcPolicy) -> Bc {
        Bc {
            policy: Arc::new(policy),
        }
    }

    /// The policy.
    pub fn policy(&self) -> &BcPolicy {
        &self.policy
    }
}

impl Backbone for Bc {
    fn identity(&self) -> BackboneIdentity {
        let hash = self.policy.hash();
        BackboneIdentity {
            name: Self::NAME.into(),
            version: format!(
                "{}-v{CONFIG_FORMAT}-{}",
                Self::NAME,
                &hash[..hash.len().min(16)]
            ),
        }
    }

    /// Object poses come from the simulation (a VLA would read them off the camera).
    fn uses_privileged_state(&self) -> bool {
        true
    }

    fn start_episode(&self, start: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>> {
        let env = start
            .env
            .ok_or_else(|| WorkerError::NeedsPrivilegedState(Self::NAME.into()))?;
        let have = self.policy.config().chunk_len;
        if start.chunk.chunk_len > have {
            return Err(WorkerError::Unsupported {
                backbone: Self::NAME.into(),
                task: start.task.id.to_string(),
                why: format!(
                    "the checkpoint predicts chunks of {have} actions, {} were asked for",
                    start.chunk.chunk_len
                ),
            });
        }
        Ok(Box::new(BcEpisode {
            policy: Arc::clone(&self.policy),
            features: FeatureExtractor::new(self.policy.layout(), env)?,
        }))
    }
}

struct BcEpisode {
    policy: Arc<BcPolicy>,
    features: FeatureExtractor,
}

impl BackboneEpisode for BcEpisode {
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>> {
        let env = query.privileged(Bc::NAME)?;
        let f = self.features.features(query.observation, env);
        let mut chunk = self.policy.act(&f)?;
        chunk.truncate(query.chunk_len);
        Ok(chunk)
    }
}
