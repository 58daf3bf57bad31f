//! `faultgrid certs`: the files of a test deployment of the secure bus, made with rcgen: a CA,
//! a certificate for the orchestrator and for a router (valid for the host names given), one
//! per worker, and optionally a username/password dictionary with one password file per
//! worker. Each certificate's common name is its holder's name (`orchestrator`, `router`,
//! `worker-1`, …): the name a router's access control knows the orchestrator by.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};

use crate::{BusError, Result};

/// What to make.
#[derive(Debug, Clone)]
pub struct CertsRequest {
    /// The directory to write into (created; files already there are never overwritten).
    pub out: PathBuf,
    /// How many worker certificates.
    pub workers: usize,
    /// Names and addresses the orchestrator and router certificates are valid for (what
    /// workers put in `tls/HOST:PORT`).
    pub hosts: Vec<String>,
    /// Also write `users.txt` (the dictionary the orchestrator or router accepts) and
    /// `NAME.password` for the orchestrator and each worker.
    pub passwords: bool,
}

/// What was written, by file name.
#[derive(Debug, Clone)]
pub struct CertsWritten {
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
    /// The certificate holders' names: `orchestrator`, `router`, `worker-1`, ….
    pub names: Vec<String>,
}

/// Makes the files of `req`. Refuses to write into a directory that already holds any of them.
pub fn generate(req: &CertsRequest) -> Result<CertsWritten> {
    let err = |what: &str, e: rcgen::Error| BusError::Config {
        what: what.to_owned(),
        why: e.to_string(),
    };
    std::fs::create_dir_all(&req.out).map_err(|e| io_error(&req.out, e))?;
    let mut names = vec!["orchestrator".to_owned(), "router".to_owned()];
    names.extend((1..=req.workers).map(|i| format!("worker-{i}")));
    let mut planned = vec![req.out.join("ca.pem")];
    for n in &names {
        planned.push(req.out.join(format!("{n}.pem")));
        planned.push(req.out.join(format!("{n}.key")));
    }
    if req.passwords {
        planned.push(req.out.join("users.txt"));
        planned.extend(
            names
                .iter()
                .filter(|n| *n != "router")
                .map(|n| req.out.join(format!("{n}.password"))),
        );
    }
    if let Some(taken) = planned.iter().find(|p| p.exists()) {
        return Err(BusError::Config {
            what: format!("{}", taken.display()),
            why: "already exists: certificates are never overwritten; choose another --out".into(),
        });
    }

    let ca_key = KeyPair::generate().map_err(|e| err("CA key", e))?;
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(|e| err("CA", e))?;
    ca.distinguished_name = name("faultgrid test CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key).map_err(|e| err("CA", e))?;
    let issuer = Issuer::new(ca, ca_key);

    let mut files = Vec::new();
    write(&req.out.join("ca.pem"), &ca_cert.pem(), false, &mut files)?;
    for n in &names {
        let hosts = if n.starts_with("worker-") {
            vec![]
        } else {
            req.hosts.clone()
        };
        let mut params = CertificateParams::new(hosts).map_err(|e| err(n, e))?;
        params.distinguished_name = name(n);
        params.is_ca = IsCa::ExplicitNoCa;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        // Either end of a link: the orchestrator listens to workers and may connect to a
        // router; every holder presents its certificate under mutual TLS.
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate().map_err(|e| err(n, e))?;
        let cert = params.signed_by(&key, &issuer).map_err(|e| err(n, e))?;
        write(
            &req.out.join(format!("{n}.pem")),
            &cert.pem(),
            false,
            &mut files,
        )?;
        write(
            &req.out.join(format!("{n}.key")),
            &key.serialize_pem(),
            true,
            &mut files,
        )?;
    }
    if req.passwords {
        let mut dictionary = String::new();
        for n in names.iter().filter(|n| *n != "router") {
            let password = random_password()?;
            dictionary.push_str(&format!("{n}:{password}\n"));
            write(
                &req.out.join(format!("{n}.password")),
                &format!("{password}\n"),
                true,
                &mut files,
            )?;
        }
        write(&req.out.join("users.txt"), &dictionary, true, &mut files)?;
    }
    Ok(CertsWritten { files, names })
}

fn name(common_name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, common_name);
    dn.push(DnType::OrganizationName, "faultgrid");
    dn
}

/// 24 random bytes from the kernel, hex: 192 bits.
fn random_password() -> Result<String> {
    let mut bytes = [0u8; 24];
    let mut f =
        std::fs::File::open("/dev/urandom").map_err(|e| io_error(Path::new("/dev/urandom"), e))?;
    std::io::Read::read_exact(&mut f, &mut bytes)
        .map_err(|e| io_error(Path::new("/dev/urandom"), e))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Writes a new file (never replacing one); secrets are readable by their owner only.
fn write(path: &Path, text: &str, secret: bool, files: &mut Vec<PathBuf>) -> Result<()> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        options.mode(if secret { 0o600 } else { 0o644 });
    }
    let mut f = options.open(path).map_err(|e| io_error(path, e))?;
    f.write_all(text.as_bytes())
        .map_err(|e| io_error(path, e))?;
    files.push(path.to_owned());
    Ok(())
}

fn io_error(path: &Path, e: std::io::Error) -> BusError {
    BusError::Config {
        what: path.display().to_string(),
        why: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_ca_and_one_certificate_per_holder_and_never_overwrites() {
        let dir = tempfile::tempdir().unwrap();
        let req = CertsRequest {
            out: dir.path().join("certs"),
            workers: 2,
            hosts: vec!["localhost".into(), "127.0.0.1".into()],
            passwords: true,
        };
        let made = generate(&req).unwrap();
        assert_eq!(
            made.names,
            ["orchestrator", "router", "worker-1", "worker-2"]
        );
        for f in [
            "ca.pem",
            "orchestrator.pem",
            "worker-2.key",
            "users.txt",
            "worker-1.password",
        ] {
            assert!(req.out.join(f).is_file(), "{f}");
        }
        let key = std::fs::read_to_string(req.out.join("worker-1.key")).unwrap();
        assert!(key.starts_with("-----BEGIN PRIVATE KEY-----"), "{key}");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = std::fs::metadata(req.out.join("worker-1.key"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "a key is private: {mode:o}");
        }
        let users = std::fs::read_to_string(req.out.join("users.txt")).unwrap();
        let pw = std::fs::read_to_string(req.out.join("worker-2.password")).unwrap();
        assert!(
            users.contains(&format!("worker-2:{}", pw.trim())),
            "{users}"
        );
        assert_eq!(
            users.lines().count(),
            3,
            "orchestrator and two workers: {users}"
        );
        let again = generate(&req).unwrap_err().to_string();
        assert!(again.contains("already exists"), "{again}");
    }
}
