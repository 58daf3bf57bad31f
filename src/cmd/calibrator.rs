//! `faultgrid calibrator …`: J-PARC's pipeline (collect, train-encoder, train), the calibrator
//! comparison (eval) and the encoder's embedding figure (embed).

use faultgrid_research::calibrator_cli::{
    CalibratorCommand, EmbedArgs, collect_cmd, embed_cmd, eval_cmd, train_cmd, train_encoder_cmd,
};

pub fn run(cmd: &CalibratorCommand) -> anyhow::Result<()> {
    match cmd {
        CalibratorCommand::Collect(a) => collect_cmd(a)?,
        CalibratorCommand::TrainEncoder(a) => train_encoder_cmd(a)?,
        CalibratorCommand::Train(a) => train_cmd(a)?,
        CalibratorCommand::Eval(a) => eval_cmd(a).map(drop)?,
        CalibratorCommand::Embed(a) => embed(a)?,
    }
    Ok(())
}

/// `calibrator embed`: the research crate computes the projected latents, the figure code draws
/// them.
fn embed(a: &EmbedArgs) -> anyhow::Result<()> {
    use faultgrid_plot as plot;
    let format = plot::Format::of_path(&a.out)?;
    let report = embed_cmd(a)?;
    let svg = plot::embedding(&report)?;
    let bytes = match format {
        plot::Format::Svg => svg.into_bytes(),
        plot::Format::Png => plot::to_png(&svg)?,
    };
    std::fs::write(&a.out, &bytes)
        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", a.out.display()))?;
    println!(
        "wrote {} ({} latents of {} rollouts; PC1 {:.0}%, PC2 {:.0}% of variance)",
        a.out.display(),
        report.points.len(),
        report
            .points
            .iter()
            .map(|p| (&p.task, p.init, &p.fault))
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        report.explained[0] * 100.0,
        report.explained[1] * 100.0
    );
    Ok(())
}
