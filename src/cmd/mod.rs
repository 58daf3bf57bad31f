//! One file per command group, as mini-redis lays out its commands: each holds the group's clap
//! definitions and hands each command to one library function. Argument groups several commands
//! share are defined here once.

pub mod backbone;
pub mod calibrator;
pub mod env;
pub mod router;
pub mod worker;

use std::path::PathBuf;

use clap::Args;
use faultgrid_env::ScenePack;

/// Where the scene pack is.
#[derive(Args, Debug, Clone)]
pub struct PackArgs {
    /// Scene pack directory [default: $FAULTGRID_PACK, else ~/.cache/faultgrid/pack from `make setup`].
    #[arg(long, env = "FAULTGRID_PACK")]
    pub pack: Option<PathBuf>,
}

impl PackArgs {
    /// The pack, or the error that says how to make one.
    pub fn open(&self) -> faultgrid_env::Result<ScenePack> {
        ScenePack::open_default(self.pack.as_deref())
    }
}
