//! J-PARC's research pipeline: data collection, the two training stages and the embedding of the
//! regime encoder's latents. The deployable networks live in
//! [`faultgrid_policy::calibrator::jparc`].

pub mod data;
pub mod diagnose;
pub mod embed;
pub mod train;
