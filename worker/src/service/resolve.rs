//! Which backbone a grant's cell runs as: the sweep's `[backbone.NAME]` table, overridden by the
//! worker's own flags where they say where the policy is.

use faultgrid_policy::registry::{self, BackboneOptions};
use faultgrid_schemas::messages::JobGrant;
use faultgrid_schemas::{BackboneSpec, ComponentError};

use super::ServiceConfig;

/// What runs for `job`'s backbone: its `--backbone NAME=KIND:URL` spelling and options.
///
/// Where the policy is (url, timeout, API key) comes from the worker's flags when given, else from
/// the sweep's `[backbone.NAME]` table shipped with the grant. What determines outcomes
/// (`replan_steps`, `unnorm_key`) comes from the table when it says, since it is part of the cell's
/// content address.
pub(super) fn resolve_backbone(
    cfg: &ServiceConfig,
    job: &JobGrant,
) -> Result<(BackboneSpec, BackboneOptions), String> {
    let name = &job.cell.backbone;
    let table = job.backbone.as_ref();
    let mut options = cfg.backbone_options.clone();
    if let Some(t) = table {
        if let Some(r) = t.replan_steps {
            options.replan_steps = Some(r as usize);
        }
        if t.unnorm_key.is_some() {
            options.unnorm_key.clone_from(&t.unnorm_key);
        }
        if options.timeout_s.is_none() {
            options.timeout_s = t.timeout_s;
        }
        if let (None, Some(var)) = (&options.api_key, &t.api_key_env) {
            options.api_key = Some(std::env::var(var).map_err(|_| {
                format!(
                    "backbone `{name}`: the spec's api_key_env `{var}` is not set on worker {}",
                    cfg.worker_id
                )
            })?);
        }
    }
    if let Some(spec) = cfg.backbone_specs.get(name) {
        return Ok((spec.clone(), options));
    }
    match table {
        Some(t) => match t.spec() {
            Some(spec) => Ok((spec.map_err(|e| e.to_string())?, options)),
            None => Err(format!(
                "backbone `{name}`: the sweep's [backbone.{name}] table has no url and worker {} \
                 was given none (--backbone {name}={}:URL)",
                cfg.worker_id,
                t.kind.as_str()
            )),
        },
        None if registry::BUILTIN.contains(&name.as_str()) => Ok((
            name.parse().map_err(|e: ComponentError| e.to_string())?,
            options,
        )),
        None => Err(format!(
            "backbone `{name}`: the sweep has no [backbone.{name}] table and worker {} was given \
             no --backbone {name}=KIND:URL",
            cfg.worker_id
        )),
    }
}

#[cfg(test)]
mod tests {
    use faultgrid_schemas::CalibratorSpec;
    use faultgrid_schemas::messages::{CellDescription, SEED_RULE};
    use faultgrid_schemas::sweep::{BackboneKind, BackboneTable};

    use super::*;

    fn grant(backbone: &str, table: Option<BackboneTable>) -> JobGrant {
        let cell = CellDescription {
            task: "libero_spatial/0".parse().unwrap(),
            fault: "none".parse().unwrap(),
            backbone: backbone.into(),
            backbone_config: "default".into(),
            calibrator: CalibratorSpec::None,
            calibrator_checkpoint: "default".into(),
            seed: 0,
            seed_rule: SEED_RULE.into(),
            scene_pack: "pack".into(),
            stop_stalled: None,
        };
        JobGrant {
            job_id: 1,
            lease_id: 1,
            lease_expires_at_ms: 0,
            lease_ttl_ms: 1,
            cell_id: cell.id(),
            cell,
            episodes: vec![0],
            backbone: table,
            record: None,
        }
    }

    fn pi05(url: Option<&str>) -> BackboneTable {
        BackboneTable {
            kind: BackboneKind::Openpi,
            url: url.map(Into::into),
            timeout_s: Some(7.0),
            replan_steps: Some(4),
            api_key_env: None,
            unnorm_key: None,
            checkpoint: None,
            model: None,
        }
    }

    #[test]
    fn the_specs_table_says_where_the_worker_flags_override() {
        let mut cfg = ServiceConfig::new("w".into(), vec!["pi05".into()]);
        // Names only: the spec's url, timeout and replan steps.
        let (spec, o) =
            resolve_backbone(&cfg, &grant("pi05", Some(pi05(Some("ws://gpu:8000"))))).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://gpu:8000");
        assert_eq!((o.timeout_s, o.replan_steps), (Some(7.0), Some(4)));
        // The worker's url and timeout win; the spec's replan steps (cell identity) still do.
        cfg.backbone_specs
            .insert("pi05".into(), "openpi:ws://tunnel:9000".parse().unwrap());
        cfg.backbone_options.timeout_s = Some(30.0);
        cfg.backbone_options.replan_steps = Some(8);
        let (spec, o) =
            resolve_backbone(&cfg, &grant("pi05", Some(pi05(Some("ws://gpu:8000"))))).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://tunnel:9000");
        assert_eq!((o.timeout_s, o.replan_steps), (Some(30.0), Some(4)));
        // An old grant without a table: the worker's flags alone, as before.
        let (spec, _) = resolve_backbone(&cfg, &grant("pi05", None)).unwrap();
        assert_eq!(spec.to_string(), "openpi:ws://tunnel:9000");
    }

    #[test]
    fn a_remote_backbone_with_no_url_anywhere_is_an_error_that_says_what_to_pass() {
        let cfg = ServiceConfig::new("w".into(), vec!["pi05".into()]);
        let e = resolve_backbone(&cfg, &grant("pi05", Some(pi05(None)))).unwrap_err();
        assert!(e.contains("--backbone pi05=openpi:URL"), "{e}");
        let e = resolve_backbone(&cfg, &grant("pi05", None)).unwrap_err();
        assert!(e.contains("no [backbone.pi05] table"), "{e}");
        let (spec, _) = resolve_backbone(&cfg, &grant("scripted", None)).unwrap();
        assert_eq!(spec, BackboneSpec::Scripted);
    }

    #[test]
    fn a_bc_table_names_its_checkpoint() {
        let cfg = ServiceConfig::new("w".into(), vec!["mine".into()]);
        let table = BackboneTable {
            kind: BackboneKind::Bc,
            checkpoint: Some("/ckpt/bc-small".into()),
            ..pi05(None)
        };
        let (spec, _) = resolve_backbone(&cfg, &grant("mine", Some(table))).unwrap();
        assert_eq!(spec.to_string(), "bc:/ckpt/bc-small");
    }
}
