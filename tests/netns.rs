//! A deployment across hosts, secured as the README's "A secure multi-host deployment" says: the
//! orchestrator and two workers each run in their own network namespace (their own interface and
//! address, `ip netns` + veth) and meet through a Zenoh router (`faultgrid router`, what `zenohd`
//! does) on this host, under a non-default key namespace, over mutual TLS with certificates from
//! `faultgrid certs`. Cutting one worker's link mid-job re-queues its work, which the other worker
//! finishes: every episode recorded exactly once, none counted as a failure.
//!
//! Needs root (CAP_NET_ADMIN) for `ip netns`; CI runs as root. Elsewhere set
//! `FAULTGRID_SKIP_NETNS=1` to skip it (it says so).

mod support;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;
use std::time::Duration;

use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::sweep::SweepSpec;
use support::{certs, episodes, free_port, router, serve_with, strs, tls, wait_for, worker_with};

const SPEC: &str = r#"
name = "netns"
suites = ["libero_spatial"]
tasks = [0]
episodes = 6
shard_size = 3
joints = [1]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
calibrators = ["none"]
seed = 0
"#;

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run `ip` (Debian package iproute2): {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// A network namespace joined to this one by a veth pair: `host_addr` on our side,
/// `addr` inside. Deleted (with its link) on drop.
struct Host {
    ns: String,
    link: String,
    host_addr: String,
    addr: String,
}

impl Host {
    fn new(index: u32) -> Result<Host, String> {
        let tag = std::process::id() % 10_000;
        let (ns, link, peer) = (
            format!("fg{tag}h{index}"),
            format!("fg{tag}r{index}"),
            format!("fg{tag}n{index}"),
        );
        // A /30 per host, from the pid, so concurrent runs do not collide.
        let net = 4 * ((tag * 2 + index) % 16_000);
        let (hi, lo) = (net / 256 % 256, net % 256);
        let host_addr = format!("10.213.{hi}.{}", lo + 1);
        let addr = format!("10.213.{hi}.{}", lo + 2);
        let _ = ip(&["netns", "del", &ns]);
        ip(&["netns", "add", &ns])?;
        let host = Host {
            ns: ns.clone(),
            link: link.clone(),
            host_addr: host_addr.clone(),
            addr: addr.clone(),
        };
        ip(&["link", "add", &link, "type", "veth", "peer", "name", &peer])?;
        ip(&["link", "set", &peer, "netns", &ns])?;
        ip(&["addr", "add", &format!("{host_addr}/30"), "dev", &link])?;
        ip(&["link", "set", &link, "up"])?;
        let inside = |args: &[&str]| {
            let mut full = vec!["netns", "exec", &ns, "ip"];
            full.extend_from_slice(args);
            ip(&full)
        };
        inside(&["addr", "add", &format!("{addr}/30"), "dev", &peer])?;
        inside(&["link", "set", &peer, "up"])?;
        inside(&["link", "set", "lo", "up"])?;
        Ok(host)
    }

    /// Take the link down: packets stop in both directions, no reset is sent.
    fn cut(&self) {
        ip(&["link", "set", &self.link, "down"]).unwrap();
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = ip(&["link", "del", &self.link]);
        let _ = ip(&["netns", "del", &self.ns]);
    }
}

impl Host {
    /// `ip netns exec NS`: run a command on this host.
    fn exec(&self) -> Vec<String> {
        ["ip", "netns", "exec", &self.ns]
            .map(str::to_owned)
            .to_vec()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn workers_in_other_namespaces_join_through_a_router_and_a_cut_worker_is_requeued() {
    let hosts = match (Host::new(1), Host::new(2), Host::new(3)) {
        (Ok(a), Ok(b), Ok(c)) => (a, b, c),
        (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
            if std::env::var_os("FAULTGRID_SKIP_NETNS").is_some() {
                eprintln!("SKIPPED (FAULTGRID_SKIP_NETNS is set): {e}");
                return;
            }
            panic!(
                "this test puts workers in network namespaces and needs root (CAP_NET_ADMIN): \
                 {e}\nrun it as root, or set FAULTGRID_SKIP_NETNS=1 to skip it"
            );
        }
    };
    let (h1, h2, h3) = (&hosts.0, &hosts.1, &hosts.2);
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    let dir = tempfile::tempdir().unwrap();
    let (http, zport) = (free_port(), free_port());
    // The router listens on every interface of this host, over TLS, and admits only holders of
    // the deployment's certificates; each host reaches it at its link's far end, so the router's
    // certificate names those addresses.
    let certs_dir = dir.path().join("certs");
    let addrs = [&h1.host_addr, &h2.host_addr, &h3.host_addr];
    let host_flags: Vec<&str> = addrs.iter().flat_map(|a| ["--host", a.as_str()]).collect();
    certs(&certs_dir, &host_flags);
    let mut router_flags = vec!["--mtls".to_owned()];
    router_flags.extend(tls(&certs_dir, Some("router")));
    let _router = router(&[], &format!("tls/0.0.0.0:{zport}"), &strs(&router_flags));
    let via = |h: &Host| format!("tls/{}:{zport}", h.host_addr);
    let with_cert = |holder: &str| {
        let mut v = vec!["--namespace".to_owned(), "fgnetns".to_owned()];
        v.extend(tls(&certs_dir, Some(holder)));
        v
    };
    let (x1, x2, x3) = (h1.exec(), h2.exec(), h3.exec());
    let zenoh3 = via(h3);
    let _orch = serve_with(
        &strs(&x3),
        &dir.path().join("netns.db"),
        &format!("{}:{http}", h3.addr),
        &[
            &["--zenoh-mode", "client", "--zenoh-connect", &zenoh3][..],
            &strs(&with_cert("orchestrator")),
        ]
        .concat(),
        &hash,
    );
    let api = format!("http://{}:{http}", h3.addr);
    let client = Client::new(&api, None);
    let id = client
        .launch(&SweepSpec::from_toml_str(SPEC).unwrap())
        .await
        .unwrap()
        .id;
    let total = 12;

    // w1 joins from its host and starts a job (3 episodes); cut its link after its first
    // episode, mid-job. w2 joins from another host and must finish everything, w1's job
    // included.
    let _w1 = worker_with(&strs(&x1), &via(h1), "w1", &strs(&with_cert("worker-1")));
    wait_for(&client, id, 1, Duration::from_secs(180)).await;
    h1.cut();
    let _w2 = worker_with(&strs(&x2), &via(h2), "w2", &strs(&with_cert("worker-2")));
    wait_for(&client, id, total, Duration::from_secs(300)).await;
    let status = client.status(id).await.unwrap();
    assert_eq!(status.progress.recorded, total);
    assert_eq!(
        status.progress.infra_errors, 0,
        "a cut-off worker's episodes must not count as failures"
    );
    let rows = episodes(&api, id).await;
    assert_eq!(rows.len(), total as usize);
    let distinct: BTreeSet<_> = rows.iter().map(|r| (&r.cell, r.episode)).collect();
    assert_eq!(distinct.len(), rows.len(), "an episode was recorded twice");
    let by = |w: &str| rows.iter().filter(|r| r.worker == w).count();
    assert!(
        by("w1") >= 1,
        "w1 recorded nothing before the cut: {rows:?}"
    );
    assert!(by("w2") >= 1, "w2 recorded nothing: {rows:?}");
    assert_eq!(by("w1") + by("w2"), rows.len());
    // The job w1 was cut off in: some shard has episodes from both workers.
    let mut shards: BTreeMap<(&str, u32), BTreeSet<&str>> = BTreeMap::new();
    for r in &rows {
        shards
            .entry((&r.cell, r.episode / 3))
            .or_default()
            .insert(&r.worker);
    }
    assert!(
        shards.values().any(|w| w.len() == 2),
        "no job was finished by w2 after w1 was cut off mid-job: {shards:?}"
    );
}
