//! Calibrators through the whole system: a sweep naming `none`, `cik` and `jparc:PATH` runs on
//! a real orchestrator and worker (real Zenoh, real SQLite, real MuJoCo), CIK's friction cells
//! are skipped, every episode records its calibrator and checkpoint, and a J-PARC checkpoint
//! whose residual head is zero reproduces the `none` episodes exactly.

mod support;

use std::collections::BTreeMap;
use std::time::Duration;

use candle_nn::VarMap;
use faultgrid_client::Client;
use faultgrid_env::ScenePack;
use faultgrid_policy::calibrator::jparc::model::{JparcConfig, JparcModel, ResidualShape};
use faultgrid_research::jparc::data::{CollectOptions, Dataset, collect};
use faultgrid_schemas::sweep::SweepSpec;
use support::{free_port, serve, wait_for, worker};

/// A deployable checkpoint whose residual is exactly zero; returns its hash.
fn zero_checkpoint(dir: &std::path::Path) -> String {
    let config = JparcConfig::untrained(ResidualShape::CPU);
    let varmap = VarMap::new();
    let mut model = JparcModel::fresh(config, &varmap, 1).unwrap();
    let mut tensors = JparcModel::tensors_of(&varmap);
    for name in ["residual.head.weight", "residual.head.bias"] {
        let z = tensors[name].zeros_like().unwrap();
        tensors.insert(name.into(), z);
    }
    model.save(&tensors, dir).unwrap();
    model.hash
}

#[tokio::test(flavor = "multi_thread")]
async fn a_sweep_compares_calibrators_and_records_which_ran() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("jparc-zero");
    let ckpt_hash = zero_checkpoint(&ckpt);
    let jparc = format!("jparc:{}", ckpt.display());
    let spec = format!(
        r#"
name = "calibrators"
suites = ["libero_spatial"]
tasks = [0]
episodes = 2
joints = [4]
faults = [{{ kind = "none" }}, {{ kind = "lock" }}, {{ kind = "friction", scale = [300] }}]
backbones = ["scripted"]
calibrators = ["none", "cik", "{jparc}"]
"#
    );
    let spec = SweepSpec::from_toml_str(&spec).unwrap();
    let db = dir.path().join("cal.db");
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let _orch = serve(&db, http, &zenoh, &hash);
    let client = Client::new(&api, None);
    let launched = client.launch(&spec).await.unwrap();
    // 3 faults × 3 calibrators, less CIK under friction.
    assert_eq!(launched.cells, 8, "{launched:?}");
    assert_eq!(launched.skipped_cells, 1);
    let _w = worker(&zenoh, "w1");
    wait_for(&client, launched.id, 16, Duration::from_secs(300)).await;
    let status = client.status(launched.id).await.unwrap();
    assert_eq!(status.progress.infra_errors, 0, "{status:?}");

    let body: serde_json::Value = reqwest::get(format!(
        "{api}/api/sweeps/{}/episodes?limit=1000",
        launched.id
    ))
    .await
    .unwrap()
    .json()
    .await
    .unwrap();
    let eps = body["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), 16);
    // Per calibrator: (fault, episode) → (outcome, steps).
    type Episodes = BTreeMap<(String, u64), (String, u64)>;
    let mut by: BTreeMap<String, Episodes> = BTreeMap::new();
    for e in eps {
        let cal = e["calibrator"].as_str().unwrap().to_owned();
        let prov = &e["provenance"];
        let kind = cal.split(':').next().unwrap();
        assert_eq!(prov["calibrator"], kind, "{e}");
        let want = match kind {
            "none" => "none".to_owned(),
            "cik" => "cik-v1".to_owned(),
            _ => ckpt_hash.clone(),
        };
        assert_eq!(prov["calibrator_checkpoint"], want.as_str(), "{e}");
        by.entry(cal).or_default().insert(
            (
                e["fault"].as_str().unwrap().to_owned(),
                e["episode"].as_u64().unwrap(),
            ),
            (
                e["outcome"]["kind"].as_str().unwrap().to_owned(),
                e["steps"].as_u64().unwrap(),
            ),
        );
    }
    assert_eq!(by["none"].len(), 6);
    assert_eq!(by["cik"].len(), 4, "no friction cells for CIK");
    assert!(by["cik"].keys().all(|(f, _)| !f.starts_with("friction")));
    assert_eq!(
        by[&jparc], by["none"],
        "a zero-residual J-PARC must reproduce the base policy's episodes exactly"
    );
}

/// J-PARC's data collection as ordinary distributed jobs: a `jparc-teacher` sweep on a real
/// orchestrator and worker gives, through `faultgrid calibrator collect --from-sweep`, the same
/// dataset as collecting on this machine.
#[tokio::test(flavor = "multi_thread")]
async fn teacher_rollouts_collected_as_a_sweep_equal_a_local_collection() {
    let pack = ScenePack::open_default(None).unwrap_or_else(|e| panic!("{e}"));
    let hash = pack.manifest().pack_hash.clone();
    let dir = tempfile::tempdir().unwrap();
    let spec = SweepSpec::from_toml_str(
        r#"
name = "teacher"
suites = ["libero_object"]
tasks = [0]
episodes = 2
joints = [2, 4]
faults = [{ kind = "none" }, { kind = "lock" }]
backbones = ["scripted"]
calibrators = ["jparc-teacher"]
"#,
    )
    .unwrap();
    let (http, zport) = (free_port(), free_port());
    let zenoh = format!("tcp/127.0.0.1:{zport}");
    let api = format!("http://127.0.0.1:{http}");
    let _orch = serve(&dir.path().join("t.db"), http, &zenoh, &hash);
    let client = Client::new(&api, None);
    let launched = client.launch(&spec).await.unwrap();
    assert_eq!(
        (launched.cells, launched.skipped_cells),
        (2, 1),
        "{launched:?}"
    );
    let _w = worker(&zenoh, "w1");
    wait_for(&client, launched.id, 4, Duration::from_secs(300)).await;

    let out = dir.path().join("from-sweep");
    let o = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "collect", "--from-sweep"])
        .arg(launched.id.to_string())
        .args(["--api", &api, "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let remote = Dataset::load(&out).unwrap();

    let mut opts = CollectOptions::study(vec!["libero_object/0".parse().unwrap()], vec![0, 1], 2);
    opts.joints = vec![2, 4];
    let scripted = faultgrid_policy::registry::backbone(
        &faultgrid_schemas::BackboneSpec::Scripted,
        &Default::default(),
    )
    .unwrap();
    let local = collect(
        &pack,
        scripted.as_ref(),
        &opts,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!(remote.meta.rollouts, local.meta.rollouts);
    assert_eq!(remote.rows, local.rows, "rows differ bit for bit");
    assert_eq!(remote.chunk_row, local.chunk_row);

    // `calibrator diagnose` on the same real dataset: its counts, recomputed here from the rows.
    let o = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "diagnose", "--json", "--data"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let groups: BTreeMap<String, serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["group"].as_str().unwrap().to_owned(), v)
        })
        .collect();
    // (scripted-v5 with the teacher solves three of the four locked rollouts of libero_object/0
    // from init states 0 and 1, so there are teacher steps to count.)
    let kept: Vec<_> = remote.kept_teacher().collect();
    assert!(
        !kept.is_empty(),
        "no successful teacher rollout to diagnose"
    );
    let steps: usize = kept.iter().map(|r| r.rows[1] - r.rows[0]).sum();
    let nonzero = kept
        .iter()
        .flat_map(|r| &remote.rows[r.rows[0]..r.rows[1]])
        .filter(|row| (0..3).any(|x| row.exec[x] != row.base[x]))
        .count();
    let all = &groups["all locks"];
    assert_eq!(all["rollouts"], kept.len());
    assert_eq!(all["steps"], steps);
    let share = all["nonzero_share"].as_f64().unwrap();
    assert!(
        (share - nonzero as f64 / steps as f64).abs() < 1e-12,
        "{all}"
    );
    let free = &groups["fault-free"];
    let references = remote
        .meta
        .rollouts
        .iter()
        .filter(|r| r.joint.is_none())
        .count();
    assert_eq!(free["rollouts"], references);
    assert_eq!(
        free["nonzero_share"], 0.0,
        "a reference rollout has no teacher"
    );
    assert_eq!(
        free["tube_p90_m"], 0.0,
        "a reference rollout compares x_i with itself"
    );
}

/// `faultgrid calibrator embed`: the latents of every rollout, projected, and the figure that
/// shows them (one panel per fault kind, fault-free in grey in each, points coloured by joint)
/// holding exactly the JSON's numbers.
#[test]
fn embedding_figure_shows_every_latent_of_every_rollout() {
    use faultgrid_schemas::api::EmbeddingReport;
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("ckpt");
    let hash = zero_checkpoint(&ckpt);
    let (svg_path, json_path) = (dir.path().join("e.svg"), dir.path().join("e.json"));
    let o = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "embed", "--checkpoint"])
        .arg(&ckpt)
        .args([
            "--tasks",
            "libero_spatial/0",
            "--backbone",
            "scripted",
            "--inits",
            "0..2",
            "--joints",
            "1,4",
            "--out",
        ])
        .arg(&svg_path)
        .arg("--points")
        .arg(&json_path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: EmbeddingReport =
        serde_json::from_slice(&std::fs::read(&json_path).unwrap()).unwrap();
    assert_eq!(report.encoder, hash);
    assert_eq!(report.latent_dim, 128);
    assert!(report.explained[0] >= report.explained[1] && report.explained[0] > 0.0);
    assert!(report.explained[0] + report.explained[1] <= 1.0 + 1e-9);

    // Every requested rollout (none + lock + friction on j1 and j4, inits 0 and 1) gave
    // latents, at chunk boundaries with a full window behind them, in step order.
    let mut by_rollout: BTreeMap<(String, usize), Vec<usize>> = BTreeMap::new();
    for p in &report.points {
        assert_eq!(p.task, "libero_spatial/0");
        assert_eq!(p.joint.is_some(), p.kind != "none", "{p:?}");
        by_rollout
            .entry((p.fault.clone(), p.init))
            .or_default()
            .push(p.step);
    }
    let mut want: Vec<(String, usize)> = Vec::new();
    for f in [
        "none",
        "lock:j1",
        "lock:j4",
        "friction:j1:300",
        "friction:j4:300",
    ] {
        for init in 0..2 {
            want.push((f.to_string(), init));
        }
    }
    want.sort();
    assert_eq!(by_rollout.keys().cloned().collect::<Vec<_>>(), want);
    for (k, steps) in &by_rollout {
        assert!(steps.len() >= 3, "{k:?}: {steps:?}");
        assert!(steps.windows(2).all(|w| w[0] < w[1]), "{k:?}: {steps:?}");
        assert!(
            steps.iter().all(|s| *s >= 6 && s % 8 == 0),
            "{k:?}: {steps:?}"
        );
    }

    // The figure: a panel per fault kind holding that kind's points and every fault-free one,
    // each with the JSON's exact coordinates.
    let text = std::fs::read_to_string(&svg_path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let panels: Vec<_> = doc
        .descendants()
        .filter(|n| n.attribute("class") == Some("panel"))
        .collect();
    let kinds: Vec<&str> = panels
        .iter()
        .filter_map(|p| p.attribute("data-kind"))
        .collect();
    assert_eq!(kinds, ["lock", "friction"]);
    for panel in &panels {
        let kind = panel.attribute("data-kind").unwrap();
        let mut shown: Vec<(String, u64, u64, u64, u64)> = panel
            .descendants()
            .filter(|n| n.attribute("class") == Some("point"))
            .map(|n| {
                let a = |k: &str| n.attribute(k).unwrap().to_string();
                (
                    a("data-fault"),
                    a("data-init").parse().unwrap(),
                    a("data-step").parse().unwrap(),
                    a("data-x").parse::<f64>().unwrap().to_bits(),
                    a("data-y").parse::<f64>().unwrap().to_bits(),
                )
            })
            .collect();
        let mut expected: Vec<(String, u64, u64, u64, u64)> = report
            .points
            .iter()
            .filter(|p| p.kind == kind || p.kind == "none")
            .map(|p| {
                (
                    p.fault.clone(),
                    p.init as u64,
                    p.step as u64,
                    p.x.to_bits(),
                    p.y.to_bits(),
                )
            })
            .collect();
        shown.sort();
        expected.sort();
        assert_eq!(shown, expected, "panel {kind}");
    }

    // --replot draws the same figure from the JSON alone.
    let again = dir.path().join("again.svg");
    let o = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "embed", "--replot"])
        .arg(&json_path)
        .arg("--out")
        .arg(&again)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(&again).unwrap(), text);
}

/// `calibrator eval` prints success per fault with family averages and pairs each calibrator
/// with the base on the same episodes; `calibrator compare` prints the same tables from the
/// eval's result file, and refuses the same episodes given twice. A zero-residual J-PARC is
/// `none` episode for episode, so every one of its pairs is concordant.
#[test]
fn eval_pairs_each_calibrator_with_the_base_and_compare_reprints_it_from_the_results() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("zero");
    zero_checkpoint(&ckpt);
    let out = dir.path().join("eval.jsonl");
    let o = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "eval", "--tasks", "libero_object/0"])
        .args(["--backbone", "scripted", "--inits", "0..2", "--jobs", "2"])
        .args(["--faults", "none,lock:j2,lock:j4", "--calibrators"])
        .arg(format!("none,cik,jparc:{}", ckpt.display()))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8(o.stdout).unwrap();
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(&out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 3 * 3 * 2);
    let solved = |cal: &str, fault: &str| {
        rows.iter()
            .filter(|r| {
                r["fault"] == fault
                    && r["calibrator_spec"].as_str().unwrap().starts_with(cal)
                    && r["success"] == true
            })
            .count()
    };
    let line = |label: &str| {
        table
            .lines()
            .find(|l| l.starts_with(&format!("| {label} |")))
            .unwrap_or_else(|| panic!("no `{label}` row in:\n{table}"))
            .to_owned()
    };
    // The success table's lock average pools both lock rows (4 episodes per calibrator).
    let avg = line("lock — average");
    let k = solved("none", "lock:j2") + solved("none", "lock:j4");
    assert!(avg.contains(&format!("({k}/4)")), "{avg}");
    // The paired table: the zero residual changes no episode; CIK's discordant pairs are the
    // episodes where exactly one of it and `none` succeeded.
    let paired = table.split("Paired against `none`").nth(1).expect(&table);
    for label in ["none", "lock:j2", "lock:j4", "lock — average"] {
        let row = paired
            .lines()
            .find(|l| l.starts_with(&format!("| {label} |")))
            .unwrap();
        let cols: Vec<&str> = row.split(" | ").collect();
        assert_eq!(
            cols[2].trim_end_matches(" |"),
            "+0.0 (+0 −0, p = 1.000)",
            "{row}"
        );
    }
    let by_episode = |cal: &str| -> BTreeMap<(String, u64), bool> {
        rows.iter()
            .filter(|r| r["calibrator_spec"].as_str().unwrap().starts_with(cal))
            .map(|r| {
                let key = (
                    r["fault"].as_str().unwrap().to_owned(),
                    r["init"].as_u64().unwrap(),
                );
                (key, r["success"] == true)
            })
            .collect()
    };
    let (none, cik) = (by_episode("none"), by_episode("cik"));
    for (label, faults) in [
        ("none", &["none"][..]),
        ("lock — average", &["lock:j2", "lock:j4"][..]),
    ] {
        let keys: Vec<(String, u64)> = faults
            .iter()
            .flat_map(|f| (0..2).map(move |i| (f.to_string(), i)))
            .collect();
        let gained = keys.iter().filter(|k| !none[*k] && cik[*k]).count();
        let lost = keys.iter().filter(|k| none[*k] && !cik[*k]).count();
        let row = paired
            .lines()
            .find(|l| l.starts_with(&format!("| {label} |")))
            .unwrap();
        assert!(row.contains(&format!("(+{gained} −{lost}, p = ")), "{row}");
    }

    // compare: the same tables from the file; the file twice is refused.
    let c = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "compare"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    assert_eq!(String::from_utf8(c.stdout).unwrap(), table);
    let twice = std::process::Command::new(support::FAULTGRID)
        .args(["calibrator", "compare"])
        .arg(&out)
        .arg(&out)
        .output()
        .unwrap();
    assert!(!twice.status.success());
    let err = String::from_utf8_lossy(&twice.stderr);
    assert!(err.contains("appears twice for `none`"), "{err}");
}
