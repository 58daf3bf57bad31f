//! The dashboard, the figures and the sensitivity analysis on a real small sweep (slow: about a
//! minute). `faultgrid serve` on a real port with a real SQLite file, two `faultgrid worker`
//! processes running the scripted backbone on the real scene pack, headless Chromium reading the
//! pages over the DevTools protocol, `faultgrid results plot` writing the figures. Every number
//! a page or a figure shows is compared with what the JSON API answers.
//!
//! Screenshots and figures are kept under `$CARGO_TARGET_TMPDIR/dashboard/` for a look.

#[path = "dashboard/cdp.rs"]
mod cdp;
mod support;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use cdp::Browser;
use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_schemas::api::{ResultRow, ResultsTable, SensitivityReport};
use faultgrid_schemas::sweep::SweepSpec;
use serde_json::{Value, json};
use support::{FAULTGRID, free_port, serve, wait_for, worker};

/// Every figure and table: fault-free, a range limit, whole-episode and released locks, and two
/// friction levels, on a shoulder (j1) and a wrist (j4) joint.
const SPEC: &str = r#"
name = "dashboard-e2e"
suites = ["libero_spatial"]
tasks = [0]
episodes = 2
joints = [1, 4]
faults = [{ kind = "none" }, { kind = "range", ratio = 0.05 }, { kind = "lock" },
          { kind = "lock", release_at = [40, 120] }, { kind = "friction", scale = [150, 300] }]
backbones = ["scripted"]
"#;

/// A second sweep launched while a page is open, to see it appear without a reload.
const LIVE: &str = r#"
name = "live"
suites = ["libero_spatial"]
tasks = [0]
episodes = 1
joints = [2]
faults = [{ kind = "lock" }]
backbones = ["scripted"]
"#;

const AXES: &str = "fault,level,release_at,joint,backbone,calibrator";
const WAIT: Duration = Duration::from_secs(30);

fn out_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn pct(rate: Option<f64>) -> String {
    rate.map_or("–".into(), |r| format!("{:.1}", r * 100.0))
}

/// A results row's identity as the page's and the figures' `data-*` attributes spell it:
/// numbers in their shortest form (`150`, `0.05`, as JavaScript's `String(x)`), empty for null.
fn key(g: &BTreeMap<String, Value>) -> [String; 6] {
    [
        "backbone",
        "calibrator",
        "fault",
        "level",
        "release_at",
        "joint",
    ]
    .map(|a| match &g[a] {
        Value::Null => String::new(),
        Value::String(s) => s.clone(),
        v => format!("{}", v.as_f64().unwrap()),
    })
}

fn by_key(table: &ResultsTable) -> BTreeMap<[String; 6], &ResultRow> {
    table.rows.iter().map(|r| (key(&r.group), r)).collect()
}

/// A `data-*` number as the API's f64 (both are shortest round-trip forms).
fn num(v: &Value) -> Option<f64> {
    v.as_str()
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dashboard_figures_and_sensitivity_from_a_real_sweep() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let dir = tempfile::tempdir().unwrap();
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let _orch = serve(
        &dir.path().join("dash.db"),
        http,
        &zenoh,
        &pack.manifest().pack_hash,
    );
    let client = Client::new(&api, None);
    let launched = client
        .launch(&SweepSpec::from_toml_str(SPEC).unwrap())
        .await
        .unwrap();
    let id = launched.id;
    assert_eq!(launched.cells, 13);
    let workers = [worker(&zenoh, "w1"), worker(&zenoh, "w2")];
    wait_for(&client, id, launched.episodes, Duration::from_secs(600)).await;
    let out = out_dir();
    let mut browser = Browser::start(&dir.path().join("chromium"), 1400, 1000);
    let page = |path: &str| format!("{api}{path}?poll=300");

    // --- sweeps list: the numbers are the API's
    let before = client.list().await.unwrap();
    browser.open(&page("/dashboard/"));
    let rows = browser.json(
        "[...document.querySelectorAll('#sweeps tbody tr')].map(tr => ({
            id: tr.dataset.sweepId, state: tr.querySelector('.state').textContent,
            recorded: tr.querySelector('.recorded').textContent,
            total: tr.querySelector('.total').textContent,
            infra: tr.querySelector('.infra').textContent, rate: tr.querySelector('.rate').textContent,
            eta: tr.querySelector('.eta').textContent,
            bar: tr.querySelector('.progress .label').textContent }))",
    );
    let after = client.list().await.unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 1, "{rows}");
    let (row, s) = (&rows[0], &after.sweeps[0]);
    assert_eq!(row["id"], json!(id.to_string()));
    assert_eq!(row["state"], json!("finished"));
    assert_eq!(row["recorded"], json!(s.progress.recorded.to_string()));
    assert_eq!(row["total"], json!(s.progress.episodes_total.to_string()));
    assert_eq!(row["infra"], json!(s.progress.infra_errors.to_string()));
    assert_eq!(row["eta"], json!("–"), "nothing left: no ETA");
    assert_eq!(row["bar"], json!("26 / 26 (100%)"));
    // The rate only falls once a sweep is done (episodes leave the one-minute window).
    let shown: f64 = row["rate"].as_str().unwrap().parse().unwrap();
    let (hi, lo) = (
        before.sweeps[0].episodes_per_s.unwrap(),
        s.episodes_per_s.unwrap(),
    );
    assert!(
        shown <= hi + 0.005 && shown >= lo - 0.005,
        "{shown} not in [{lo}, {hi}]"
    );
    assert!(hi > 0.0, "the sweep recorded episodes in the last minute");
    browser.screenshot(&out.join("sweeps.png"));

    // --- workers page: who ran what
    browser.open(&page("/dashboard/workers"));
    let shown = browser.json(
        "[...document.querySelectorAll('#workers tbody tr')].map(tr => ({
            worker: tr.dataset.worker, connected: tr.dataset.connected,
            recorded: tr.querySelector('.recorded').textContent,
            infra: tr.querySelector('.infra').textContent,
            backbones: tr.children[2].textContent, slots: tr.children[3].textContent }))",
    );
    let listed = client.workers().await.unwrap().workers;
    assert_eq!(shown.as_array().unwrap().len(), 2, "{shown}");
    let mut total = 0;
    for w in &listed {
        let row = shown
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["worker"] == json!(w.worker))
            .unwrap_or_else(|| panic!("{} missing from {shown}", w.worker));
        assert!(w.connected);
        assert_eq!(row["connected"], json!("true"));
        assert_eq!(row["recorded"], json!(w.episodes_recorded.to_string()));
        assert_eq!(row["infra"], json!(w.infra_errors.to_string()));
        assert_eq!(row["backbones"], json!("scripted"));
        assert_eq!(row["slots"], json!("1"));
        total += w.episodes_recorded;
    }
    assert_eq!(total, launched.episodes);
    // Killed workers' liveliness tokens go: the page shows them disconnected.
    drop(workers);
    browser.wait_for(
        "[...document.querySelectorAll('#workers tbody tr')].every(tr => tr.dataset.connected === 'false')",
        "both workers disconnected",
        WAIT,
    );

    // --- live: a sweep launched, claimed and paused while the page is open shows up without a
    // reload (the marker set on the page survives).
    browser.open(&page("/dashboard/"));
    browser.eval("window.__stay = 42");
    let updates = browser.eval("Number(document.body.dataset.updates)");
    let live = client
        .launch(&SweepSpec::from_toml_str(LIVE).unwrap())
        .await
        .unwrap();
    let row = format!("#sweeps tr[data-sweep-id=\"{}\"]", live.id);
    browser.wait_for(
        &format!("document.querySelector('{row} .state')?.textContent === 'running'"),
        "the new sweep, running",
        WAIT,
    );
    client.act(live.id, "pause").await.unwrap();
    browser.wait_for(
        &format!("document.querySelector('{row} .state')?.textContent === 'paused'"),
        "the new sweep, paused",
        WAIT,
    );
    assert_eq!(
        browser.eval("window.__stay"),
        json!(42),
        "the page was reloaded"
    );
    assert!(
        browser
            .eval("Number(document.body.dataset.updates)")
            .as_f64()
            > updates.as_f64()
    );
    client.act(live.id, "resume").await.unwrap();
    // A worker (speaking the HTTP worker protocol) takes the job: the workers page shows it.
    let http = reqwest::Client::new();
    let grant: Value = http
        .post(format!("{api}/api/worker/claim"))
        .json(&json!({ "worker": "probe-worker", "max_jobs": 1 }))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let lease = grant["jobs"][0]["lease_id"]
        .as_i64()
        .expect("a job to claim");
    browser.open(&page("/dashboard/workers"));
    let li = format!("#workers tr[data-worker=\"probe-worker\"] li[data-lease=\"{lease}\"]");
    browser.wait_for(
        &format!("document.querySelector('{li}')"),
        "the probe's lease",
        WAIT,
    );
    let text = browser.eval(&format!("document.querySelector('{li}').textContent"));
    let running = client.workers().await.unwrap();
    let r = &running
        .workers
        .iter()
        .find(|w| w.worker == "probe-worker")
        .unwrap()
        .running[0];
    assert_eq!(
        text,
        json!(format!(
            "{} {} {}/{}: {}/{} episodes",
            r.task, r.fault, r.backbone, r.calibrator, r.reported, r.episodes
        ))
    );
    assert_eq!(r.fault, "lock:j2");
    browser.screenshot(&out.join("workers.png"));

    // --- the sweep page: heatmaps, the study's tables, a clicked cell's episodes, figures,
    // sensitivity
    let table = client.results(id, AXES).await.unwrap();
    let rows = by_key(&table);
    // Grouped by every axis, one row per cell: an empty table must not pass the loops below.
    assert_eq!(table.rows.len(), 13, "one result row per cell");
    assert_eq!(
        rows.len(),
        table.rows.len(),
        "result rows have distinct keys"
    );
    browser.open(&page(&format!("/dashboard/sweeps/{id}")));
    browser.wait_for(
        "[...document.querySelectorAll('#figures img')].every(i => i.complete && i.naturalWidth > 0)",
        "all four figures loaded",
        WAIT,
    );
    let cells = |selector: &str, b: &mut Browser| {
        b.json(&format!(
            "[...document.querySelectorAll('{selector}')].map(td => ({{ ...td.dataset, text: td.textContent, title: td.title }}))"
        ))
    };
    let heat = cells("table.heatmap td.cell", &mut browser);
    let heat = heat.as_array().unwrap();
    assert_eq!(
        heat.len(),
        table.rows.len(),
        "one heatmap cell per result row"
    );
    let mut seen = std::collections::BTreeSet::new();
    for td in heat.iter().chain(
        cells("table.study td.cell", &mut browser)
            .as_array()
            .unwrap(),
    ) {
        let k = [
            "backbone",
            "calibrator",
            "fault",
            "level",
            "releaseAt",
            "joint",
        ]
        .map(|a| td[a].as_str().unwrap().to_owned());
        let r = rows
            .get(&k)
            .unwrap_or_else(|| panic!("{k:?} is not a result row"));
        assert_eq!(num(&td["rate"]), r.rate, "{k:?}");
        assert_eq!(td["text"], json!(pct(r.rate)), "{k:?}");
        let ci = format!("Wilson 95% [{}, {}]%", pct(r.ci95_low), pct(r.ci95_high));
        assert!(
            td["title"].as_str().unwrap().contains(&ci),
            "{k:?}: {}",
            td["title"]
        );
        assert!(
            td["title"]
                .as_str()
                .unwrap()
                .contains(&format!("n={}", r.n))
        );
        seen.insert(k);
    }
    assert_eq!(seen.len(), rows.len(), "every result row is on the page");
    // Each level's Avg. is the mean of its per-joint rates.
    let avgs = cells("table.study td.avg", &mut browser);
    assert_eq!(
        avgs.as_array().unwrap().len(),
        6,
        "one Avg. per faulted level: {avgs}"
    );
    for td in avgs.as_array().unwrap() {
        let cond: Vec<&str> = td["condition"].as_str().unwrap().split('|').collect();
        let (fault, level, release) = (cond[0], cond[1], cond[2]);
        let rates: Vec<f64> = table
            .rows
            .iter()
            .filter(|r| {
                let k = key(&r.group);
                k[2] == fault
                    && (k[3] == level || (k[3].is_empty() && level == "null"))
                    && (k[4] == release || (k[4].is_empty() && release == "null"))
                    && r.n > 0
            })
            .map(|r| r.rate.unwrap())
            .collect();
        assert_eq!(rates.len(), 2, "{td}: both joints");
        let mean = rates.iter().sum::<f64>() / 2.0;
        assert_eq!(td["text"], json!(pct(Some(mean))), "{td}");
    }
    browser.screenshot(&out.join("sweep.png"));

    // Clicking a cell lists exactly the API's episodes of that cell.
    let target =
        "table.heatmap td.cell[data-fault=\"lock\"][data-joint=\"1\"][data-release-at=\"40\"]";
    browser.eval(&format!("document.querySelector('{target}').click()"));
    browser.wait_for(
        "document.querySelector('#episodes table.episodes')",
        "the episode list",
        WAIT,
    );
    let listed = browser.json(
        "[...document.querySelectorAll('#episodes tbody tr')].map(tr => ({
            cell: tr.dataset.cell, episode: tr.dataset.episode,
            outcome: tr.querySelector('.outcome').textContent }))",
    );
    let want: Value = http
        .get(format!(
            "{api}/api/sweeps/{id}/episodes?fault=lock&joint=1&release_at=40&level=none&backbone=scripted&calibrator=none"
        ))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let want: Vec<Value> = want["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            assert_eq!(e["fault"], json!("lock:j1@0..40"));
            json!({ "cell": e["cell_id"], "episode": e["episode"].to_string(), "outcome": e["outcome"]["kind"] })
        })
        .collect();
    assert_eq!(want.len(), 2);
    assert_eq!(listed, json!(want));
    assert!(
        browser
            .eval("location.hash")
            .as_str()
            .unwrap()
            .starts_with("#cell=")
    );

    // The sensitivity table is the API's.
    let sens = client.sensitivity(id).await.unwrap();
    let shown = browser.json(
        "[...document.querySelectorAll('table.sensitivity tbody tr')].map(tr => ({
            joint: tr.dataset.joint, normalised: tr.querySelector('.normalised').textContent,
            lock: tr.querySelector('.lock').textContent }))",
    );
    assert_eq!(sens.groups.len(), 1, "one policy: {sens:?}");
    let g = &sens.groups[0];
    let shown = shown.as_array().unwrap();
    assert_eq!(g.joints.len(), 7, "one sensitivity per arm joint");
    assert_eq!(
        shown.len(),
        g.joints.len(),
        "one table row per joint: {shown:?}"
    );
    for (row, j) in shown.iter().zip(&g.joints) {
        assert_eq!(row["joint"], json!(j.joint.to_string()));
        assert_eq!(row["normalised"], json!(format!("{:.3}", j.normalised)));
        assert_eq!(
            row["lock"],
            json!(j.lock.as_ref().map_or("–".into(), |l| pct(l.rate)))
        );
    }
    browser.screenshot(&out.join("sweep-episodes.png"));

    // Best in bold (the study's per-backbone comparison) on a hand-made two-calibrator table:
    // the real sweep has only the base policy (calibrators are not in the workers yet).
    let bold = browser.json(
        r#"(() => {
            const row = (calibrator, fault, joint, rate) => ({ group: { backbone: "pi05", calibrator,
                fault, level: null, release_at: null, joint }, n: 10, successes: rate * 10, rate,
                ci95_low: 0, ci95_high: 1, infra_errors: 0 });
            const t = { rows: [row("none", "none", null, 0.9), row("jparc", "none", null, 0.8),
                row("none", "lock", 0, 0.2), row("jparc", "lock", 0, 0.6),
                row("none", "lock", 1, 0.5), row("jparc", "lock", 1, 0.5)] };
            const panel = window.faultgrid.studyTables({ id: 0 }, window.faultgrid.model(t))[0];
            return [...panel.querySelectorAll("tbody tr")].map(tr =>
                [...tr.querySelectorAll("td")].slice(2).map(td => (td.classList.contains("best") ? "*" : "") + td.textContent));
        })()"#,
    );
    assert_eq!(
        bold,
        json!([
            ["*90.0", "80.0"],
            ["20.0", "*60.0"],
            ["*50.0", "*50.0"],
            ["35.0", "*55.0"]
        ]),
        "fault-free, j0, j1 (a tie), Avg."
    );

    // Adaptive stopping and the paired difference, on a hand-made status and cell list (this
    // test's sweep has a plain episode count): the stopped cells' table and the heatmap title.
    let stopping = browser.json(
        r#"(() => {
            const sweep = { stopping: { rule: { max: 50, versus_fault_free: 0.1 }, open: 3,
                stopped: [{ reason: "worse", cells: 1, episodes_saved: 36 }], episodes_saved: 36 } };
            const cells = { cells: [
                { cell: "c1", task: "libero_goal/0", fault: "lock:j1", backbone: "bc", calibrator: "none", n: 14,
                  successes: 0, looked: 14, stop: { n: 14, successes: 0, reason: "worse", interval: [0, 0.3],
                  versus_fault_free: [-0.95, -0.12] } },
                { cell: "c2", task: "libero_goal/0", fault: "none", backbone: "bc", calibrator: "none", n: 20,
                  successes: 16, looked: 20 } ] };
            const [h2, p, table] = window.faultgrid.stoppingPanel(sweep, cells);
            const rows = [...table.querySelectorAll("tbody tr")].map(tr =>
                [...tr.querySelectorAll("td")].map(td => td.textContent));
            const title = window.faultgrid.wilsonTitle({ n: 14, successes: 0, rate: 0, ci95_low: 0,
                ci95_high: 0.2, infra_errors: 0, versus_fault_free: { pairs: 14, only_fault_free: 11,
                only_faulted: 0, delta: -0.786, ci95_low: -0.93, ci95_high: -0.5, p_value: 0.00098 } });
            return { heading: h2.textContent, summary: p.textContent, rows, title };
        })()"#,
    );
    assert_eq!(stopping["heading"], json!("Adaptive stopping"));
    assert_eq!(
        stopping["summary"],
        json!(
            "Rule: max 50, versus_fault_free 0.1, alpha 0.05. 3 cells open; stopped: 1 worse; 36 episodes saved."
        )
    );
    assert_eq!(
        stopping["rows"],
        json!([[
            "libero_goal/0",
            "lock:j1",
            "bc",
            "none",
            "worse",
            "14",
            "0",
            "[0.0, 30.0]%",
            "[−95.0, −12.0]"
        ]]),
        "only stopped cells are listed"
    );
    assert!(
        stopping["title"].as_str().unwrap().ends_with(
            "vs fault-free on 14 paired episodes −78.6 points [−93.0, −50.0], McNemar p < 0.001"
        ),
        "{}",
        stopping["title"]
    );

    // --- figures through the CLI, read back through their data attributes
    let plot = |kind: &str, file: &Path, sweep: i64| {
        Command::new(FAULTGRID)
            .args([
                "results",
                "plot",
                &sweep.to_string(),
                "--kind",
                kind,
                "--api",
                &api,
                "--out",
            ])
            .arg(file)
            .output()
            .unwrap()
    };
    let figure_table = client
        .results(id, "backbone,calibrator,fault,level,release_at,joint")
        .await
        .unwrap();
    let figure_rows = by_key(&figure_table);
    assert_eq!(figure_rows.len(), 13, "one result row per cell");
    for kind in ["heatmap", "friction-curve", "accumulation", "sensitivity"] {
        let file = out.join(format!("{kind}.svg"));
        let o = plot(kind, &file, id);
        assert!(
            o.status.success(),
            "{kind}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let text = std::fs::read_to_string(&file).unwrap();
        let doc = roxmltree::Document::parse(&text).unwrap();
        assert_eq!(doc.root_element().attribute("data-figure"), Some(kind));
        match kind {
            "heatmap" => check_heatmap(&doc, &figure_rows),
            "friction-curve" => check_curve(&doc, &figure_rows, "friction", &[1.0, 150.0, 300.0]),
            "accumulation" => check_curve(&doc, &figure_rows, "lock", &[0.0, 40.0, 120.0]),
            _ => check_sensitivity(&doc, &sens),
        }
    }
    let png = out.join("heatmap.png");
    let o = plot("heatmap", &png, id);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(out.join("heatmap.svg")).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let w: u32 = doc
        .root_element()
        .attribute("width")
        .unwrap()
        .parse()
        .unwrap();
    let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    assert_eq!(width, 2 * w, "PNGs are rendered at twice the SVG's size");
    // A figure the sweep has no cells for says which spec entry adds them.
    let o = plot("friction-curve", &out.join("none.svg"), live.id);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no friction cells") && err.contains("kind = \"friction\""),
        "{err}"
    );

    // --- the sensitivity, recomputed here from the episodes' recorded metrics
    check_sensitivity_from_episodes(&http, &api, id, &sens).await;
}

fn elements<'a>(doc: &'a roxmltree::Document, class: &str) -> Vec<roxmltree::Node<'a, 'a>> {
    doc.descendants()
        .filter(|n| {
            n.attribute("class")
                .is_some_and(|c| c.split(' ').any(|c| c == class))
        })
        .collect()
}

fn attr(n: &roxmltree::Node, name: &str) -> Option<f64> {
    n.attribute(name).map(|v| v.parse().unwrap())
}

fn check_heatmap(doc: &roxmltree::Document, rows: &BTreeMap<[String; 6], &ResultRow>) {
    let cells = elements(doc, "cell");
    assert_eq!(cells.len(), rows.len(), "one heatmap cell per result row");
    for c in &cells {
        let a = |n: &str| c.attribute(n).unwrap_or_default().to_owned();
        let k = [
            a("data-backbone"),
            a("data-calibrator"),
            a("data-fault"),
            a("data-level"),
            a("data-release-at"),
            a("data-joint"),
        ];
        let r = rows
            .get(&k)
            .unwrap_or_else(|| panic!("{k:?} is not a result row"));
        assert_eq!(attr(c, "data-rate"), r.rate, "{k:?}");
        assert_eq!(attr(c, "data-ci-low"), r.ci95_low, "{k:?}");
        assert_eq!(attr(c, "data-n"), Some(r.n as f64));
        let label = c
            .descendants()
            .find(|n| n.has_tag_name("text"))
            .unwrap()
            .text();
        assert_eq!(label, Some(pct(r.rate).as_str()), "{k:?}");
    }
}

/// Each joint's series holds the fault-free point and the API's rates at `xs`.
fn check_curve(
    doc: &roxmltree::Document,
    rows: &BTreeMap<[String; 6], &ResultRow>,
    fault: &str,
    xs: &[f64],
) {
    let series = elements(doc, "series");
    let joints: Vec<Option<f64>> = series.iter().map(|s| attr(s, "data-joint")).collect();
    assert_eq!(joints, [Some(1.0), Some(4.0)], "one series per joint");
    let row = |k: [&str; 6]| *rows.get(&k.map(str::to_owned)).unwrap();
    for s in &series {
        let j = s.attribute("data-joint").unwrap();
        let points: Vec<(f64, Option<f64>, Option<f64>)> = s
            .descendants()
            .filter(|n| n.attribute("class") == Some("point"))
            .map(|p| {
                (
                    attr(&p, "data-x").unwrap(),
                    attr(&p, "data-rate"),
                    attr(&p, "data-ci-high"),
                )
            })
            .collect();
        let got_x: Vec<f64> = points.iter().map(|p| p.0).collect();
        assert_eq!(got_x, xs, "series j{j}");
        for (x, rate, hi) in points {
            let r = if x == xs[0] {
                row(["scripted", "none", "none", "", "", ""])
            } else if fault == "friction" {
                row(["scripted", "none", "friction", &x.to_string(), "", j])
            } else {
                row(["scripted", "none", "lock", "", &x.to_string(), j])
            };
            assert_eq!((rate, hi), (r.rate, r.ci95_high), "j{j} at {x}");
        }
        if fault == "lock" {
            let reference = s
                .descendants()
                .find(|n| n.attribute("class") == Some("reference"))
                .expect("the whole-episode lock as a reference line");
            assert_eq!(
                attr(&reference, "data-rate"),
                row(["scripted", "none", "lock", "", "", j]).rate
            );
        }
    }
}

fn check_sensitivity(doc: &roxmltree::Document, sens: &SensitivityReport) {
    assert_eq!(sens.groups.len(), 1, "one policy");
    let g = &sens.groups[0];
    let bars = elements(doc, "sensitivity");
    assert_eq!(bars.len(), 7);
    assert_eq!(
        g.joints.len(),
        bars.len(),
        "one bar per joint of the report"
    );
    for (b, j) in bars.iter().zip(&g.joints) {
        assert_eq!(attr(b, "data-joint"), Some(f64::from(j.joint)));
        assert_eq!(attr(b, "data-value"), Some(j.normalised));
    }
    let locks = elements(doc, "lock");
    let want: Vec<(f64, Option<f64>)> = g
        .joints
        .iter()
        .filter_map(|j| Some((f64::from(j.joint), j.lock.as_ref()?.rate)))
        .collect();
    let got: Vec<(f64, Option<f64>)> = locks
        .iter()
        .map(|b| (attr(b, "data-joint").unwrap(), attr(b, "data-rate")))
        .collect();
    assert_eq!(got, want);
    assert_eq!(want.len(), 2, "locks on j1 and j4");
}

/// ū_j, κ̄_j and S̃ computed here from the episodes' metrics, against the API's report.
async fn check_sensitivity_from_episodes(
    http: &reqwest::Client,
    api: &str,
    id: i64,
    sens: &SensitivityReport,
) {
    let page: Value = http
        .get(format!(
            "{api}/api/sweeps/{id}/episodes?fault=none&outcome=success"
        ))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let episodes = page["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2, "scripted solves both fault-free inits");
    let v = |e: &Value, k: &str, j: usize| e["metrics"][k][j].as_f64().unwrap();
    assert_eq!(sens.groups.len(), 1, "one policy");
    let g = &sens.groups[0];
    assert_eq!(g.episodes, 2);
    assert_eq!(g.joints.len(), 7, "one sensitivity per arm joint");
    let s: Vec<f64> = g
        .joints
        .iter()
        .enumerate()
        .map(|(j, got)| {
            let usage: f64 = episodes
                .iter()
                .map(|e| v(e, "joint_range_used", j) / v(e, "joint_span", j))
                .sum::<f64>()
                / 2.0;
            let kappa: f64 = episodes
                .iter()
                .map(|e| v(e, "probe_jacobian_norm", j))
                .sum::<f64>()
                / 2.0;
            assert!((got.usage - usage).abs() < 1e-12, "j{j} usage");
            assert!((got.kappa - kappa).abs() < 1e-12, "j{j} kappa");
            assert!(
                kappa > 0.0 && usage > 0.0,
                "j{j}: the arm moved every joint"
            );
            usage * kappa
        })
        .collect();
    let max = s.iter().copied().fold(0.0, f64::max);
    for (j, (got, s)) in g.joints.iter().zip(&s).enumerate() {
        assert!((got.normalised - s / max).abs() < 1e-12, "j{j} normalised");
    }
}
