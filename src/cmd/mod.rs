//! One file per command group, as mini-redis lays out its commands: each holds the group's clap
//! definitions, turns each command's flags into the plain options of a library function and
//! calls it. Only this binary knows clap; the argument groups several commands share are
//! defined here once and flattened into them.

pub mod backbone;
pub mod calibrator;
pub mod certs;
pub mod env;
pub mod results;
pub mod router;
pub mod serve;
pub mod sweep;
pub mod worker;

use std::future::Future;
use std::ops::Range;
use std::path::PathBuf;

use clap::Args;
use faultgrid_env::ScenePack;
use faultgrid_orchestrator::commands::ApiEndpoint;
use faultgrid_orchestrator::serve::ZenohOptions;
use faultgrid_research::options::{RunOptions, TaskSelection};
use faultgrid_schemas::{BackboneSpec, CalibratorSpec, Suite, TaskId};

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

/// Which tasks a command runs on. Commands that need some say so with
/// `#[command(mut_arg("suites", |a| a.required_unless_present_any([...])))]`, naming the flags
/// that stand in for them.
#[derive(Args, Debug, Clone)]
pub struct TaskArgs {
    /// Suites: all ten tasks of each, which the scene pack must hold (a task it lacks stops
    /// the command before it starts, naming the `make pack TASKS=...` that exports it).
    #[arg(long, alias = "suite", value_delimiter = ',')]
    pub suites: Vec<Suite>,
    /// Or explicit tasks, comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<TaskId>,
}

impl From<TaskArgs> for TaskSelection {
    fn from(a: TaskArgs) -> Self {
        TaskSelection {
            suites: a.suites,
            tasks: a.tasks,
        }
    }
}

/// What runs each episode: backbone, calibrator and chunking.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Backbone (policy) to run: `scripted`, `bc` (the default checkpoint), `bc:PATH`,
    /// `openpi:ws://HOST:PORT` (pi0/pi0.5 server) or `openvla-oft:http://HOST:PORT` (OFT's
    /// deploy.py).
    #[arg(long, default_value = "scripted")]
    pub backbone: BackboneSpec,
    /// Calibrator between backbone and robot: `none`, `cik` (oracle constrained IK; lock and
    /// range faults), `jparc` (the default checkpoint, $FAULTGRID_JPARC or
    /// ~/.cache/faultgrid/jparc/default) or `jparc:PATH`.
    #[arg(long, default_value = "none")]
    pub calibrator: CalibratorSpec,
    /// Actions per policy query.
    #[arg(long, default_value_t = 8)]
    pub chunk: usize,
    /// Actions executed before the next query (1..=chunk) [default: 8; remote backbones: their
    /// evaluator's, openpi 5 of each chunk, OFT all 8].
    #[arg(long, alias = "replan")]
    pub replan_steps: Option<usize>,
    /// Remote backbones: seconds to wait for each policy query before the episode becomes an
    /// infrastructure error.
    #[arg(long)]
    pub timeout_s: Option<f64>,
    /// Remote backbones: the environment variable holding the openpi API key.
    #[arg(long)]
    pub api_key_env: Option<String>,
    /// Remote backbones: OFT's un-normalisation key, e.g. libero_spatial_no_noops.
    #[arg(long)]
    pub unnorm_key: Option<String>,
}

impl From<RunArgs> for RunOptions {
    fn from(a: RunArgs) -> Self {
        RunOptions {
            backbone: a.backbone,
            calibrator: a.calibrator,
            chunk: a.chunk,
            replan_steps: a.replan_steps,
            timeout_s: a.timeout_s,
            api_key_env: a.api_key_env,
            unnorm_key: a.unnorm_key,
        }
    }
}

/// How many envs run at once. A command whose default differs says so with
/// `#[command(mut_arg("jobs", |a| a.default_value("1")))]`.
#[derive(Args, Debug, Clone)]
pub struct JobsArgs {
    /// Threads, each with its own env.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
}

/// `--inits A..B`: a non-empty range of init state indices.
pub fn parse_range(s: &str) -> Result<Range<usize>, String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("`{s}`: expected A..B, e.g. 25..50"))?;
    let num = |x: &str| {
        x.trim()
            .parse::<usize>()
            .map_err(|e| format!("`{s}`: {x:?} is not an init index ({e})"))
    };
    let (a, b) = (num(a)?, num(b)?);
    if a >= b {
        return Err(format!("`{s}`: empty range"));
    }
    Ok(a..b)
}

/// Where the API is, for the client subcommands.
#[derive(Args, Debug, Clone)]
pub struct ApiArgs {
    /// Base URL of the orchestrator's API.
    #[arg(long, env = "FAULTGRID_API", default_value = "http://127.0.0.1:7878")]
    pub api: String,
    /// Bearer token, when the orchestrator was started with one.
    #[arg(long, env = "FAULTGRID_TOKEN")]
    pub token: Option<String>,
}

impl From<ApiArgs> for ApiEndpoint {
    fn from(a: ApiArgs) -> Self {
        ApiEndpoint {
            url: a.api,
            token: a.token,
        }
    }
}

/// Where the orchestrator meets its workers on Zenoh.
#[derive(Args, Debug, Clone)]
pub struct BusArgs {
    /// Zenoh endpoint to listen on for workers (`tcp/0.0.0.0:7447` to accept other hosts);
    /// ignored in `client` mode, where everything goes through the router.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub zenoh_listen: Vec<String>,
    /// Zenoh endpoints to connect to, e.g. a `zenohd` router shared by several deployments.
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// Zenoh mode: `router` (workers connect here directly) or `peer`/`client` (behind zenohd).
    #[arg(long, default_value = "router")]
    pub zenoh_mode: faultgrid_bus::Mode,
    /// Key-expression namespace, so several deployments can share one router.
    #[arg(long, default_value = "faultgrid")]
    pub namespace: String,
    /// Serve HTTP only (workers then use the HTTP worker protocol, if at all).
    #[arg(long)]
    pub no_zenoh: bool,
    #[command(flatten)]
    pub identity: BusIdentityArgs,
    #[command(flatten)]
    pub admission: BusAdmissionArgs,
}

impl BusArgs {
    /// The Zenoh side these flags describe; `None` with `--no-zenoh`.
    pub fn zenoh(self) -> anyhow::Result<Option<ZenohOptions>> {
        if self.no_zenoh {
            return Ok(None);
        }
        Ok(Some(ZenohOptions {
            mode: self.zenoh_mode,
            listen: self.zenoh_listen,
            connect: self.zenoh_connect,
            namespace: self.namespace,
            security: self.admission.security(&self.identity)?,
            insecure: self.admission.insecure_bus,
        }))
    }
}

/// How a process proves who it is on the secure bus (see README, "A secure deployment").
/// Secrets come from files or environment variables, never from the command line.
#[derive(Args, Debug, Clone, Default)]
pub struct BusIdentityArgs {
    /// TLS: the CA certificate (PEM) that signed the deployment's certificates. Endpoints are
    /// then `tls/HOST:PORT`. `faultgrid certs --out DIR` makes a test set.
    #[arg(long, env = "FAULTGRID_TLS_CA", value_name = "FILE")]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this process's certificate (PEM), signed by the CA: needed to listen, and to connect
    /// to a listener that requires mutual TLS.
    #[arg(
        long,
        env = "FAULTGRID_TLS_CERT",
        value_name = "FILE",
        requires = "tls_ca"
    )]
    pub tls_cert: Option<PathBuf>,
    /// TLS: the private key (PEM) of `--tls-cert`.
    #[arg(
        long,
        env = "FAULTGRID_TLS_KEY",
        value_name = "FILE",
        requires = "tls_cert"
    )]
    pub tls_key: Option<PathBuf>,
    /// Username/password authentication: the user this process logs in as (its password from
    /// `--bus-password-file` or `--bus-password-env`).
    #[arg(long, env = "FAULTGRID_BUS_USER", value_name = "NAME")]
    pub bus_user: Option<String>,
    /// A file whose first line is the password of `--bus-user`.
    #[arg(
        long,
        env = "FAULTGRID_BUS_PASSWORD_FILE",
        value_name = "FILE",
        requires = "bus_user"
    )]
    pub bus_password_file: Option<PathBuf>,
    /// The environment variable holding the password of `--bus-user`.
    #[arg(
        long,
        value_name = "VAR",
        requires = "bus_user",
        conflicts_with = "bus_password_file"
    )]
    pub bus_password_env: Option<String>,
}

impl BusIdentityArgs {
    /// The connecting side's security: TLS files and login, no admission rules.
    pub fn security(&self) -> anyhow::Result<faultgrid_bus::Security> {
        let login = match (
            &self.bus_user,
            &self.bus_password_file,
            &self.bus_password_env,
        ) {
            (None, _, _) => None,
            (Some(user), Some(file), _) => Some(faultgrid_bus::Login::from_file(user, file)?),
            (Some(user), None, Some(var)) => Some(faultgrid_bus::Login::from_env(user, var)?),
            (Some(_), None, None) => anyhow::bail!(
                "--bus-user needs its password: --bus-password-file FILE or --bus-password-env VAR"
            ),
        };
        Ok(faultgrid_bus::Security {
            tls: self.tls_ca.as_ref().map(|ca| faultgrid_bus::Tls {
                ca: ca.clone(),
                cert: self.tls_cert.clone(),
                key: self.tls_key.clone(),
                mutual: false,
            }),
            login,
            ..faultgrid_bus::Security::default()
        })
    }
}

/// Whom a listening process (the orchestrator, a router) admits on the secure bus.
#[derive(Args, Debug, Clone, Default)]
pub struct BusAdmissionArgs {
    /// TLS: require every connecting process to present a certificate signed by `--tls-ca`
    /// (mutual TLS).
    #[arg(long, requires = "tls_cert")]
    pub mtls: bool,
    /// Username/password authentication: the file of `user:password` lines allowed to connect
    /// (`faultgrid certs --passwords` writes one).
    #[arg(long, env = "FAULTGRID_BUS_USERS", value_name = "FILE")]
    pub bus_users: Option<PathBuf>,
    /// Listen on a non-loopback address although nobody who connects is authenticated (anyone
    /// who reaches the port could then join as a worker and report results).
    #[arg(long)]
    pub insecure_bus: bool,
}

impl BusAdmissionArgs {
    /// The listening side's security: `identity`'s, plus whom it admits.
    pub fn security(&self, identity: &BusIdentityArgs) -> anyhow::Result<faultgrid_bus::Security> {
        let mut security = identity.security()?;
        if let Some(tls) = &mut security.tls {
            tls.mutual = self.mtls;
        }
        security.users_file = self.bus_users.clone();
        Ok(security)
    }
}

/// Runs an async library command on a new multi-threaded tokio runtime.
pub fn block_on<T, E>(f: impl Future<Output = Result<T, E>>) -> anyhow::Result<T>
where
    E: std::error::Error + Send + Sync + 'static,
{
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    Ok(rt.block_on(f)?)
}
