//! `faultgrid backbone …`: evaluate the built-in backbones, train `bc`.

use faultgrid_research::cli::BackboneCommand;

pub fn run(cmd: &BackboneCommand) -> anyhow::Result<()> {
    match cmd {
        BackboneCommand::Eval(args) => faultgrid_research::cli::eval(args).map(drop)?,
        BackboneCommand::TrainBc(args) => faultgrid_research::cli::train_bc(args).map(drop)?,
    }
    Ok(())
}
