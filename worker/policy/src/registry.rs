//! Every backbone and calibrator by the name sweep specs and command lines give it. The only
//! module that knows them all: the interfaces ([`crate::backbone`], [`crate::calibrator`]) know
//! none of their implementations.

use std::path::Path;

use faultgrid_schemas::{BackboneSpec, CalibratorSpec};

use crate::backbone::Backbone;
use crate::bc::Bc;
use crate::calibrator::cik::Cik;
use crate::calibrator::jparc::teacher::TAU_DEMO;
use crate::calibrator::jparc::{self, JParc};
use crate::calibrator::{Calibrator, NoCalibrator};
use crate::collect::Teacher;
use crate::error::{Result, WorkerError};
use crate::remote::{RemoteConfig, RemoteKind};
use crate::scripted::Scripted;

/// Backbone options from the command line or a sweep spec (remote backbones only). Equal and
/// hashed by value (the timeout by its bits), so a worker can cache what it built per
/// (spec, options).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BackboneOptions {
    /// Per-query timeout in seconds (default [`crate::remote::DEFAULT_TIMEOUT`]).
    pub timeout_s: Option<f64>,
    /// Actions executed per query.
    pub replan_steps: Option<usize>,
    /// API key for openpi servers that check one.
    pub api_key: Option<String>,
    /// OFT's un-normalisation key.
    pub unnorm_key: Option<String>,
}

impl Eq for BackboneOptions {}

impl std::hash::Hash for BackboneOptions {
    fn hash<H: std::hash::Hasher>(&self, h: &mut H) {
        self.timeout_s.map(f64::to_bits).hash(h);
        self.replan_steps.hash(h);
        self.api_key.hash(h);
        self.unnorm_key.hash(h);
    }
}

/// Names of the built-in backbones.
pub const BUILTIN: [&str; 2] = BackboneSpec::BUILTIN;

/// The remote configuration of `kind` at `url` with `options` applied.
pub fn remote_config(
    kind: RemoteKind,
    url: &str,
    options: &BackboneOptions,
) -> Result<RemoteConfig> {
    let mut cfg = RemoteConfig::new(kind, url);
    if let Some(t) = options.timeout_s {
        if !(t.is_finite() && t > 0.0) {
            return Err(WorkerError::BadRemote(format!(
                "timeout {t} s: must be a positive number of seconds"
            )));
        }
        cfg.timeout = std::time::Duration::from_secs_f64(t);
    }
    if let Some(r) = options.replan_steps {
        cfg.replan_steps = r;
    }
    cfg.api_key.clone_from(&options.api_key);
    cfg.unnorm_key.clone_from(&options.unnorm_key);
    Ok(cfg)
}

/// The backbone a spec names: a built-in one, or a client of a remote policy server (no
/// connection is made until an episode starts).
pub fn backbone(spec: &BackboneSpec, options: &BackboneOptions) -> Result<Box<dyn Backbone>> {
    match spec {
        BackboneSpec::Scripted => Ok(Box::new(Scripted)),
        BackboneSpec::Bc { checkpoint: None } => {
            Ok(Box::new(Bc::load(&crate::bc::default_checkpoint_dir())?))
        }
        BackboneSpec::Bc {
            checkpoint: Some(path),
        } => Ok(Box::new(Bc::load(Path::new(path))?)),
        BackboneSpec::Openpi { url } => remote_config(RemoteKind::Openpi, url, options)?.backbone(),
        BackboneSpec::OpenvlaOft { url } => {
            remote_config(RemoteKind::OpenvlaOft, url, options)?.backbone()
        }
    }
}

/// The calibrator a spec names.
pub fn calibrator(spec: &CalibratorSpec) -> Result<Box<dyn Calibrator>> {
    match spec {
        CalibratorSpec::None => Ok(Box::new(NoCalibrator)),
        CalibratorSpec::Cik => Ok(Box::new(Cik::default())),
        CalibratorSpec::Jparc { checkpoint: None } => {
            Ok(Box::new(JParc::load(&jparc::default_checkpoint_dir())?))
        }
        CalibratorSpec::Jparc {
            checkpoint: Some(path),
        } => Ok(Box::new(JParc::load(Path::new(path))?)),
        CalibratorSpec::JparcTeacher { rule } => Ok(Box::new(Teacher::new(TAU_DEMO, *rule))),
    }
}

/// The API key read from the environment variable `var`, if one is named.
pub fn api_key(var: Option<&str>) -> Result<Option<String>> {
    let Some(var) = var else { return Ok(None) };
    std::env::var(var).map(Some).map_err(|_| {
        WorkerError::BadRemote(format!("--api-key-env {var}: the variable is not set"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultgrid_schemas::TeacherRule;

    #[test]
    fn registry_names_what_exists() {
        assert_eq!(
            backbone(&BackboneSpec::Scripted, &BackboneOptions::default())
                .unwrap()
                .identity()
                .name,
            "scripted"
        );
        let err = backbone(
            &BackboneSpec::Bc {
                checkpoint: Some("/nonexistent".into()),
            },
            &BackboneOptions::default(),
        )
        .err()
        .expect("no checkpoint there")
        .to_string();
        assert!(err.contains("train-bc"), "{err}");
    }

    #[test]
    fn every_calibrator_spec_builds_the_calibrator_of_its_name() {
        for spec in [
            CalibratorSpec::None,
            CalibratorSpec::Cik,
            CalibratorSpec::JparcTeacher {
                rule: TeacherRule::PAPER,
            },
        ] {
            let c = calibrator(&spec).unwrap();
            assert_eq!(c.identity().name, spec.kind());
        }
        assert!(
            calibrator(&CalibratorSpec::JparcTeacher {
                rule: TeacherRule::PAPER
            })
            .unwrap()
            .uses_oracle_fault()
        );
        let err = calibrator(&CalibratorSpec::Jparc {
            checkpoint: Some("/nonexistent".into()),
        })
        .err()
        .expect("no checkpoint there");
        assert!(
            matches!(err, WorkerError::CalibratorMissing { .. }),
            "{err:?}"
        );
    }
}
