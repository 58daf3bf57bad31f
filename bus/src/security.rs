//! The secure bus: who may join, and what they may say once joined. Everything here is Zenoh's
//! own machinery, configured: TLS links (mutual TLS where configured), username/password
//! authentication, and access control per key expression. faultgrid adds no protocol.
//!
//! - [`Security`] says how one process proves who it is ([`Tls`] certificate, [`Login`]) and whom
//!   it accepts (the CA with mutual TLS, a `user:password` dictionary), and which
//!   [`AccessControl`] its session enforces. [`Security::apply`] writes it into a Zenoh config.
//! - [`check_exposure`] is the `--insecure-bus` guard: a session that listens on a non-loopback
//!   address must authenticate whoever connects.
//! - Credentials only come from files or environment variables ([`Login::from_file`],
//!   [`Login::from_env`]); certificates and keys are read by Zenoh from the files named.
//!
//! What the access control allows (default: deny), with `<ns>` the deployment's namespace:
//! - remote sessions (authenticated workers) may *ask* `<ns>/rpc/*` and receive the replies, and
//!   hold liveliness tokens under `<ns>/workers/*`; nothing else (no publications, no
//!   queryables, no replies of their own);
//! - only the orchestrator answers `<ns>/rpc/*`: on its own session (the default topology) the
//!   queryables are local; on a router ([`AccessControl::Router`]) only the sessions named as
//!   orchestrators (certificate common name or username) may declare them and reply.

use std::path::{Path, PathBuf};

use serde_json::json;

use crate::{BusError, Result};

/// How a session secures its links, authenticates, and limits what remote sessions may do.
/// The default is the plain bus: TCP, nobody authenticated, no access control.
#[derive(Debug, Clone, Default)]
pub struct Security {
    /// TLS links (`tls/HOST:PORT` endpoints).
    pub tls: Option<Tls>,
    /// The username and password this session presents when it connects.
    pub login: Option<Login>,
    /// Listening side: the file of `user:password` lines whose users may connect.
    pub users_file: Option<PathBuf>,
    /// The access-control rules this session enforces on its remote sessions.
    pub acl: Option<AccessControl>,
}

/// TLS files, all PEM.
#[derive(Debug, Clone)]
pub struct Tls {
    /// The CA certificate that signed the other sides' certificates.
    pub ca: PathBuf,
    /// This session's certificate: needed to listen, and to connect under mutual TLS.
    pub cert: Option<PathBuf>,
    /// Its private key.
    pub key: Option<PathBuf>,
    /// Listening side: require every connecting session to present a certificate signed by
    /// `ca` (mutual TLS).
    pub mutual: bool,
}

/// A username and password for Zenoh's username/password authentication.
#[derive(Clone)]
pub struct Login {
    /// The user name.
    pub user: String,
    password: String,
}

impl std::fmt::Debug for Login {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Login")
            .field("user", &self.user)
            .field("password", &"<redacted>")
            .finish()
    }
}

impl Login {
    /// `user` with the password on the first line of `path`.
    pub fn from_file(user: &str, path: &Path) -> Result<Login> {
        let text = std::fs::read_to_string(path).map_err(|e| BusError::Config {
            what: format!("password file {}", path.display()),
            why: format!("{e}: give a readable file whose first line is the password"),
        })?;
        Login::new(
            user,
            text.lines().next().unwrap_or_default(),
            &format!("password file {}", path.display()),
        )
    }

    /// `user` with the password in the environment variable `var`.
    pub fn from_env(user: &str, var: &str) -> Result<Login> {
        let password = std::env::var(var).map_err(|_| BusError::Config {
            what: format!("environment variable {var}"),
            why: "not set: export the bus password in it, or use a password file".into(),
        })?;
        Login::new(user, &password, &format!("environment variable {var}"))
    }

    fn new(user: &str, password: &str, source: &str) -> Result<Login> {
        let password = password.trim_end_matches(['\r', '\n']);
        if user.is_empty() || user.contains(':') {
            return Err(BusError::Config {
                what: "bus user".into(),
                why: format!("`{user}`: a user name is non-empty and has no `:`"),
            });
        }
        if password.is_empty() {
            return Err(BusError::Config {
                what: source.into(),
                why: "the password is empty".into(),
            });
        }
        Ok(Login {
            user: user.to_owned(),
            password: password.to_owned(),
        })
    }
}

/// Which access-control rules a session enforces.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AccessControl {
    /// The orchestrator's own session, workers connected to it directly: remote sessions may ask
    /// `<namespace>/rpc/*` and hold `<namespace>/workers/*` tokens, nothing else.
    Orchestrator {
        /// The deployment's key-expression namespace.
        namespace: String,
    },
    /// A router between orchestrators and workers, for any namespace: everyone connected may ask
    /// `**/rpc/*` and hold `**/workers/*` tokens; only the sessions whose certificate common
    /// name or username is in `orchestrators` may answer `**/rpc/*` and watch the workers.
    Router {
        /// Certificate common names or usernames of the orchestrators.
        orchestrators: Vec<String>,
    },
}

impl AccessControl {
    /// The `access_control` section of a Zenoh config.
    pub fn zenoh_json(&self) -> serde_json::Value {
        let (rpc, workers) = match self {
            AccessControl::Orchestrator { namespace } => (
                format!("{namespace}/rpc/*"),
                format!("{namespace}/workers/*"),
            ),
            AccessControl::Router { .. } => ("**/rpc/*".to_owned(), "**/workers/*".to_owned()),
        };
        let rule = |id: &str, messages: &[&str], flow: &str, key: &str| {
            json!({
                "id": id, "messages": messages, "flows": [flow],
                "permission": "allow", "key_exprs": [key],
            })
        };
        let mut rules = vec![
            rule("ask", &["query"], "ingress", &rpc),
            rule(
                "hear-answers",
                &["reply", "declare_queryable"],
                "egress",
                &rpc,
            ),
            rule("be-alive", &["liveliness_token"], "ingress", &workers),
        ];
        let mut subjects = vec![json!({ "id": "anyone-connected" })];
        let mut policies = vec![json!({
            "id": "workers",
            "rules": ["ask", "hear-answers", "be-alive"],
            "subjects": ["anyone-connected"],
        })];
        if let AccessControl::Router { orchestrators } = self {
            rules.push(rule(
                "answer",
                &["declare_queryable", "reply"],
                "ingress",
                &rpc,
            ));
            rules.push(rule("be-asked", &["query"], "egress", &rpc));
            rules.push(rule(
                "watch-workers",
                &["declare_liveliness_subscriber", "liveliness_query"],
                "ingress",
                &workers,
            ));
            rules.push(rule(
                "see-workers",
                &["liveliness_token", "reply"],
                "egress",
                &workers,
            ));
            // A name matches either way it can be proven: certificate or login.
            let mut ids = Vec::new();
            for (i, name) in orchestrators.iter().enumerate() {
                for (how, field) in [("cert", "cert_common_names"), ("user", "usernames")] {
                    let id = format!("orchestrator-{how}-{i}");
                    subjects.push(json!({ "id": id, field: [name] }));
                    ids.push(id);
                }
            }
            if !ids.is_empty() {
                policies.push(json!({
                    "id": "orchestrators",
                    "rules": ["answer", "be-asked", "watch-workers", "see-workers"],
                    "subjects": ids,
                }));
            }
        }
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        })
    }
}

impl Security {
    /// Whether a session listening with this configuration authenticates whoever connects
    /// (mutual TLS, or a username/password dictionary).
    pub fn authenticates(&self) -> bool {
        self.users_file.is_some() || self.tls.as_ref().is_some_and(|t| t.mutual)
    }

    /// Writes this configuration into `c` (the TLS files are checked for existence first, so a
    /// typo says which flag is wrong rather than failing inside the handshake). `listens`: the
    /// session has listen endpoints (Zenoh has one mutual-TLS switch for both directions: a
    /// listener requires client certificates with it, a connecting session presents its own
    /// only with it).
    pub(crate) fn apply(&self, c: &mut zenoh::Config, listens: bool) -> Result<()> {
        let set = crate::set_config;
        if let Some(tls) = &self.tls {
            let file = |what: &str, p: &Path| -> Result<serde_json::Value> {
                if !p.is_file() {
                    return Err(BusError::Config {
                        what: format!("{what} {}", p.display()),
                        why: "no such file: make one with `faultgrid certs --out DIR`".into(),
                    });
                }
                Ok(json!(p.display().to_string()))
            };
            set(
                c,
                "transport/link/tls/root_ca_certificate",
                file("TLS CA certificate", &tls.ca)?,
            )?;
            match (&tls.cert, &tls.key) {
                (Some(cert), Some(key)) => {
                    let (cert, key) = (file("TLS certificate", cert)?, file("TLS key", key)?);
                    set(c, "transport/link/tls/listen_certificate", cert.clone())?;
                    set(c, "transport/link/tls/listen_private_key", key.clone())?;
                    set(c, "transport/link/tls/connect_certificate", cert)?;
                    set(c, "transport/link/tls/connect_private_key", key)?;
                }
                (None, None) => {}
                _ => {
                    return Err(BusError::Config {
                        what: "TLS certificate and key".into(),
                        why: "give both --tls-cert and --tls-key, or neither".into(),
                    });
                }
            }
            let presents = !listens && tls.cert.is_some();
            set(
                c,
                "transport/link/tls/enable_mtls",
                json!(tls.mutual || presents),
            )?;
        }
        if let Some(login) = &self.login {
            set(c, "transport/auth/usrpwd/user", json!(login.user))?;
            set(c, "transport/auth/usrpwd/password", json!(login.password))?;
        }
        if let Some(users) = &self.users_file {
            if !users.is_file() {
                return Err(BusError::Config {
                    what: format!("bus users file {}", users.display()),
                    why: "no such file: one `user:password` line per user who may connect \
                          (`faultgrid certs --out DIR --passwords` writes one)"
                        .into(),
                });
            }
            set(
                c,
                "transport/auth/usrpwd/dictionary_file",
                json!(users.display().to_string()),
            )?;
        }
        if let Some(acl) = &self.acl {
            set(c, "access_control", acl.zenoh_json())?;
        }
        Ok(())
    }
}

/// The `--insecure-bus` guard: listening on a non-loopback address requires that whoever
/// connects is authenticated (mutual TLS or a users file), unless `allow_insecure`. A `tcp/`
/// endpoint under TLS settings is refused too: its traffic would not be encrypted.
pub fn check_exposure(listen: &[String], security: &Security, allow_insecure: bool) -> Result<()> {
    for endpoint in listen {
        let (proto, address) = endpoint.split_once('/').unwrap_or(("", endpoint));
        if security.tls.is_some() && proto != "tls" && !allow_insecure {
            return Err(BusError::Config {
                what: format!("listen endpoint {endpoint}"),
                why: format!(
                    "TLS is configured but this endpoint is `{proto}`: listen on tls/{address}"
                ),
            });
        }
        if allow_insecure || is_loopback(address) || security.authenticates() {
            continue;
        }
        return Err(BusError::Config {
            what: format!("listen endpoint {endpoint}"),
            why: "anyone who reaches this address could join as a worker and report results: \
                  authenticate workers (--tls-ca/--tls-cert/--tls-key with --mtls, or --bus-users; \
                  `faultgrid certs --out DIR` makes the files), listen on 127.0.0.1, or pass \
                  --insecure-bus to accept the risk"
                .into(),
        });
    }
    Ok(())
}

/// Connect endpoints must be `tls/` under TLS settings (a `tcp/` one would connect in clear).
pub fn check_connect(connect: &[String], security: &Security) -> Result<()> {
    if security.tls.is_none() {
        return Ok(());
    }
    match connect.iter().find(|e| !e.starts_with("tls/")) {
        None => Ok(()),
        Some(endpoint) => Err(BusError::Config {
            what: format!("connect endpoint {endpoint}"),
            why: format!(
                "TLS is configured but this endpoint is not `tls/`: connect to tls/{}",
                endpoint
                    .split_once('/')
                    .map_or(endpoint.as_str(), |(_, a)| a)
            ),
        }),
    }
}

/// Whether an endpoint's `HOST:PORT` (Zenoh's form, `#…` options allowed) names a loopback
/// address. Unknown host names count as exposed.
fn is_loopback(address: &str) -> bool {
    let address = address.split('#').next().unwrap_or_default();
    let host = match address.rsplit_once(':') {
        Some((host, _port)) => host,
        None => address,
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_listens_without_authentication() {
        let plain = Security::default();
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:0",
            "tcp/127.0.0.2:1#iface=lo",
        ] {
            check_exposure(&[ok.into()], &plain, false).unwrap();
        }
        for exposed in [
            "tcp/0.0.0.0:7447",
            "tcp/10.0.0.1:7447",
            "tcp/[::]:7447",
            "tcp/myhost:7447",
        ] {
            let e = check_exposure(&[exposed.into()], &plain, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains(exposed) && e.contains("--insecure-bus"), "{e}");
            check_exposure(&[exposed.into()], &plain, true).unwrap();
        }
        let users = Security {
            users_file: Some("users.txt".into()),
            ..Security::default()
        };
        check_exposure(&["tcp/0.0.0.0:7447".into()], &users, false).unwrap();
        let tls_only = Security {
            tls: Some(Tls {
                ca: "ca.pem".into(),
                cert: None,
                key: None,
                mutual: false,
            }),
            ..Security::default()
        };
        // Encrypted but nobody authenticated: still refused off loopback.
        assert!(check_exposure(&["tls/0.0.0.0:7447".into()], &tls_only, false).is_err());
        check_exposure(&["tls/127.0.0.1:7447".into()], &tls_only, false).unwrap();
        // TLS settings with a TCP endpoint: the traffic would be in clear.
        let e = check_exposure(&["tcp/127.0.0.1:7447".into()], &tls_only, false).unwrap_err();
        assert!(e.to_string().contains("tls/127.0.0.1:7447"), "{e}");
    }

    #[test]
    fn logins_come_from_files_or_the_environment_and_never_print_the_password() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pw");
        std::fs::write(&path, "s3cret\nignored\n").unwrap();
        let login = Login::from_file("worker-1", &path).unwrap();
        assert_eq!(
            (login.user.as_str(), login.password.as_str()),
            ("worker-1", "s3cret")
        );
        assert!(!format!("{login:?}").contains("s3cret"));
        std::fs::write(&path, "\n").unwrap();
        assert!(Login::from_file("worker-1", &path).is_err());
        assert!(Login::from_file("a:b", &dir.path().join("pw")).is_err());
        let missing = Login::from_env("w", "FAULTGRID_TEST_NO_SUCH_VARIABLE").unwrap_err();
        assert!(
            missing
                .to_string()
                .contains("FAULTGRID_TEST_NO_SUCH_VARIABLE"),
            "{missing}"
        );
    }

    #[test]
    fn access_control_is_a_valid_zenoh_config_that_denies_by_default() {
        for acl in [
            AccessControl::Orchestrator {
                namespace: "fg".into(),
            },
            AccessControl::Router {
                orchestrators: vec!["orchestrator".into()],
            },
        ] {
            let mut c = zenoh::Config::default();
            Security {
                acl: Some(acl.clone()),
                ..Security::default()
            }
            .apply(&mut c, true)
            .unwrap();
            let v = acl.zenoh_json();
            assert_eq!(v["default_permission"], "deny");
            let text = v.to_string();
            // Workers may never answer the RPC keys, or publish anything.
            let ingress_answers = v["rules"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|r| r["flows"][0] == "ingress")
                .filter(|r| {
                    r["messages"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|m| m == "reply" || m == "declare_queryable")
                })
                .collect::<Vec<_>>();
            match acl {
                AccessControl::Orchestrator { .. } => {
                    assert!(ingress_answers.is_empty(), "{text}");
                    assert!(text.contains("fg/rpc/*"), "{text}");
                }
                AccessControl::Router { .. } => {
                    assert_eq!(ingress_answers.len(), 1, "{text}");
                    assert!(
                        text.contains("\"cert_common_names\":[\"orchestrator\"]"),
                        "{text}"
                    );
                }
            }
            assert!(!text.contains("\"put\""), "{text}");
        }
    }
}
