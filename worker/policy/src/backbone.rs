//! The backbone interface: what every policy (built-in or remote VLA) implements. The
//! backbones themselves are built by name in [`crate::registry`].
//!
//! A [`Backbone`] is the long-lived, shareable policy (weights, configuration). For each episode
//! the runner asks it for a fresh [`BackboneEpisode`], which holds everything that changes during
//! an episode (plans, history, RNG); episodes are never shared across envs, so two episodes of the
//! same backbone cannot leak state into each other.

use faultgrid_env::{CameraImages, LiberoEnv, Observation, TaskData};
use serde::{Deserialize, Serialize};

use crate::error::{Result, WorkerError};

/// One 7-D LIBERO action: `[dx, dy, dz, droll, dpitch, dyaw, gripper]` in [−1, 1], scaled by the
/// OSC_POSE controller to 0.05 m and 0.5 rad; gripper −1 opens, +1 closes.
pub type Action = [f64; 7];

/// How actions are chunked: the policy returns `chunk_len` actions, the runner executes the
/// first `replan_steps` of them and queries again (openpi and OpenVLA-OFT evaluators).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkConfig {
    /// Actions per query.
    pub chunk_len: usize,
    /// Actions executed before the next query, `1..=chunk_len`.
    pub replan_steps: usize,
}

impl ChunkConfig {
    /// The study's setting: 8-step chunks, all executed.
    pub const STUDY: ChunkConfig = ChunkConfig {
        chunk_len: 8,
        replan_steps: 8,
    };

    /// A checked configuration.
    pub fn new(chunk_len: usize, replan_steps: usize) -> Result<ChunkConfig> {
        if replan_steps == 0 || replan_steps > chunk_len {
            return Err(WorkerError::BadChunkConfig {
                chunk_len,
                replan_steps,
            });
        }
        Ok(ChunkConfig {
            chunk_len,
            replan_steps,
        })
    }
}

impl Default for ChunkConfig {
    fn default() -> Self {
        ChunkConfig::STUDY
    }
}

/// Which backbone produced a result, recorded with every episode.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BackboneIdentity {
    /// The registry name (`scripted`, `bc`, ...).
    pub name: String,
    /// What exactly ran: code version and, for learned backbones, the checkpoint's hash. Two
    /// results with the same identity came from the same policy.
    pub version: String,
}

/// What a backbone learns when an episode starts.
pub struct EpisodeStart<'a> {
    /// The task (metadata with goal atoms resolved, init states).
    pub task: &'a TaskData,
    /// The instruction, as the policy is prompted.
    pub prompt: &'a str,
    /// The chunking the runner will use.
    pub chunk: ChunkConfig,
    /// The env right after `reset`, only for backbones that declare
    /// [`Backbone::uses_privileged_state`]. Gives model ids and poses, never the fault.
    pub env: Option<&'a LiberoEnv>,
}

/// One query for an action chunk.
pub struct Query<'a> {
    /// What the policy sees now.
    pub observation: &'a Observation,
    /// The instruction.
    pub prompt: &'a str,
    /// Control steps taken so far (wait steps excluded).
    pub step: u32,
    /// Actions to return.
    pub chunk_len: usize,
    /// Both cameras (256×256, rotated as the evaluators rotate them), only for backbones that
    /// declare [`Backbone::uses_images`].
    pub images: Option<&'a CameraImages>,
    /// The live env, only for backbones that declare [`Backbone::uses_privileged_state`]:
    /// object and fixture poses, contacts, joint positions. The fault is not exposed through it.
    pub env: Option<&'a LiberoEnv>,
}

impl Query<'_> {
    /// The env, or the error a privileged backbone reports without it.
    pub fn privileged(&self, backbone: &str) -> Result<&LiberoEnv> {
        self.env
            .ok_or_else(|| WorkerError::NeedsPrivilegedState(backbone.to_owned()))
    }
}

/// A policy. Object-safe: the runner holds `&dyn Backbone`.
pub trait Backbone: Send + Sync {
    /// Name and version, recorded with every result.
    fn identity(&self) -> BackboneIdentity;

    /// Whether the runner must pass the env (privileged state) in [`Query::env`]. Only built-in
    /// experts say yes; a VLA sees only the observation and the prompt.
    fn uses_privileged_state(&self) -> bool {
        false
    }

    /// Whether the runner must render the cameras for every query ([`Query::images`]). Rendering
    /// costs a GL context and milliseconds per frame, so only VLAs say yes.
    fn uses_images(&self) -> bool {
        false
    }

    /// The chunking this backbone's own evaluator uses, when it dictates one (openpi executes 5
    /// of 10, OFT 8 of 8); `None` leaves it to the runner's configuration.
    fn chunk(&self) -> Option<ChunkConfig> {
        None
    }

    /// Fresh per-episode state, called once after `reset`.
    fn start_episode(&self, start: &EpisodeStart<'_>) -> Result<Box<dyn BackboneEpisode>>;
}

/// The per-episode half of a backbone.
pub trait BackboneEpisode: Send {
    /// The next `query.chunk_len` actions.
    fn next_chunk(&mut self, query: &Query<'_>) -> Result<Vec<Action>>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunk_config_rejects_replan_outside_the_chunk() {
        assert!(ChunkConfig::new(8, 8).is_ok());
        assert!(ChunkConfig::new(8, 4).is_ok());
        assert!(ChunkConfig::new(8, 0).is_err());
        assert!(ChunkConfig::new(4, 8).is_err());
    }
}
