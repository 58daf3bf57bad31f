//! J-PARC inference per chunk (regime encoder + residual calibrator, batch 1) on one CPU thread,
//! next to a PyTorch CPU implementation of the same architecture with the same weights, timed in
//! the same run (worker/policy/benches/jparc_torch.py, in the bench venv `tools/setup.sh bench` makes).
//! The PyTorch side also checks that its residuals equal candle's. Goal: candle no slower than
//! PyTorch and under 2 ms per chunk, for the paper's sizes. Run: `make bench` or
//! `cargo bench -p faultgrid-worker --bench jparc` (FAULTGRID_BENCH_ITERS, default 300).

use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use candle_core::Tensor;
use candle_nn::VarMap;
use faultgrid_policy::calibrator::jparc::infer::FastJparc;
use faultgrid_policy::calibrator::jparc::model::{JparcConfig, JparcModel, ResidualShape};
use faultgrid_policy::calibrator::jparc::tokens::{Batch, Context, HistoryStep, STATE_DIM};
use faultgrid_policy::calibrator::jparc::{inputs_of, predict};

fn context() -> Context {
    let state =
        |k: f64| -> [f64; STATE_DIM] { std::array::from_fn(|i| (i as f64 * 0.37 + k).sin()) };
    let past: Vec<HistoryStep> = (0..10)
        .map(|i| {
            let a = [0.1 * (i as f64).cos(), 0.2, -0.1, 0.0, 0.05, 0.0, -1.0];
            HistoryStep::new(
                a,
                &[a[0] + 0.05, a[1], a[2], a[3], a[4], a[5], a[6]],
                state(i as f64),
            )
        })
        .collect();
    let chunk: Vec<_> = (0..8)
        .map(|k| [0.3, -0.2 + 0.01 * k as f64, 0.1, 0.0, 0.0, 0.02, -1.0])
        .collect();
    Context::build(&past, state(11.0), &chunk, 6, 6, 8)
}

fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("FAULTGRID_BENCH_PYTHON") {
        return Some(p.into());
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p = root.join(".venv-bench/bin/python");
    p.exists().then_some(p)
}

fn main() {
    // One thread for candle's matrix products, as the goal is stated for one core.
    // SAFETY: set before any other thread exists.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    let iters: usize = std::env::var("FAULTGRID_BENCH_ITERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let py = python();
    let header = format!(
        "{:<7} {:>10} {:>16} {:>17} {:>9} {:>14}",
        "preset", "params", "faultgrid ms/chunk", "pytorch ms/chunk", "ratio", "max |Δ| resid"
    );
    let mut rows = Vec::new();
    for (name, shape) in [("paper", ResidualShape::PAPER), ("cpu", ResidualShape::CPU)] {
        let config = JparcConfig::untrained(shape);
        let varmap = VarMap::new();
        let model = JparcModel::fresh(config.clone(), &varmap, 11).unwrap();
        let tensors = JparcModel::tensors_of(&varmap);
        let params: usize = tensors
            .iter()
            .filter(|(n, _)| !n.contains("_head"))
            .map(|(_, t)| t.elem_count())
            .sum();
        let ctx = context();
        let one = std::slice::from_ref(&ctx);
        for _ in 0..iters / 10 + 3 {
            predict(&model, one).unwrap();
        }
        let t0 = Instant::now();
        for _ in 0..iters {
            std::hint::black_box(predict(&model, one).unwrap());
        }
        let candle_ms = t0.elapsed().as_secs_f64() * 1e3 / iters as f64;
        // The deployment path: the same networks on flat buffers (infer.rs).
        let fast = FastJparc::new(&model).unwrap();
        let run_fast = || {
            let mut b = Batch::default();
            b.push(&ctx, &config.norm);
            fast.forward(&b)
        };
        for _ in 0..iters / 10 + 3 {
            std::hint::black_box(run_fast());
        }
        let t0 = Instant::now();
        for _ in 0..iters {
            std::hint::black_box(run_fast());
        }
        let fast_ms = t0.elapsed().as_secs_f64() * 1e3 / iters as f64;
        let fast_out = run_fast();
        // Where candle's time goes: the encoder alone, the calibrator alone.
        let mut b = Batch::default();
        b.push(&ctx, &config.norm);
        let (_, _, _, _, dq) = b.tensors(6, 6, 8).unwrap();
        let inputs = inputs_of(&model, &b, 6, 6, 8).unwrap();
        let time = |f: &dyn Fn()| {
            let t0 = Instant::now();
            for _ in 0..iters {
                f();
            }
            t0.elapsed().as_secs_f64() * 1e3 / iters as f64
        };
        let enc_ms = time(&|| {
            std::hint::black_box(model.encoder.encode(&dq).unwrap());
        });
        let res_ms = time(&|| {
            std::hint::black_box(model.residual.as_ref().unwrap().forward(&inputs).unwrap());
        });
        let cand = predict(&model, one).unwrap().remove(0);
        let fast_diff = cand
            .iter()
            .zip(&fast_out)
            .flat_map(|(a, b)| (0..3).map(move |i| (a[i] - f64::from(b[i])).abs()))
            .fold(0.0, f64::max);
        println!(
            "{name:<7} candle tensors: encoder {enc_ms:.3} ms, calibrator {res_ms:.3} ms (timed apart), whole chunk {candle_ms:.3} ms; fast path max |Δ| vs candle {fast_diff:.2e}"
        );

        let torch = py.as_ref().map(|py| {
            let dir = tempfile::tempdir().unwrap();
            let (w, x, c) = (
                dir.path().join("w.safetensors"),
                dir.path().join("x.safetensors"),
                dir.path().join("config.json"),
            );
            candle_core::safetensors::save(&tensors, &w).unwrap();
            let mut b = Batch::default();
            b.push(&ctx, &config.norm);
            let inputs = inputs_of(&model, &b, 6, 6, 8).unwrap();
            let out = model.residual.as_ref().unwrap().forward(&inputs).unwrap();
            let (_, _, _, _, dq) = b.tensors(6, 6, 8).unwrap();
            let mut xs: HashMap<String, Tensor> = HashMap::new();
            xs.insert("current".into(), inputs.current);
            xs.insert("history".into(), inputs.history);
            xs.insert("history_mask".into(), inputs.history_mask);
            xs.insert("actions".into(), inputs.actions);
            xs.insert("dq".into(), dq);
            xs.insert("candle_out".into(), out);
            candle_core::safetensors::save(&xs, &x).unwrap();
            std::fs::write(&c, serde_json::to_string(&config).unwrap()).unwrap();
            let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/jparc_torch.py");
            let o = Command::new(py)
                .arg(&script)
                .args([&w, &x, &c])
                .arg(iters.to_string())
                .env("OMP_NUM_THREADS", "1")
                .output()
                .expect("run the PyTorch reference");
            assert!(
                o.status.success(),
                "PyTorch reference failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let v: serde_json::Value = serde_json::from_slice(
                o.stdout
                    .split(|&b| b == b'\n')
                    .find(|l| l.starts_with(b"{"))
                    .unwrap(),
            )
            .unwrap();
            (
                v["ms_per_chunk"].as_f64().unwrap(),
                v["max_abs_diff"].as_f64().unwrap(),
            )
        });
        rows.push(match torch {
            Some((torch_ms, diff)) => format!(
                "{name:<7} {params:>10} {fast_ms:>18.3} {torch_ms:>17.3} {:>8.2}x {diff:>14.2e}",
                fast_ms / torch_ms
            ),
            None => format!(
                "{name:<7} {params:>10} {fast_ms:>18.3} {:>17} {:>9} {:>14}",
                "skipped", "-", "-"
            ),
        });
    }
    println!("{header}");
    for r in rows {
        println!("{r}");
    }
    if py.is_none() {
        println!(
            "PyTorch reference skipped: run `tools/setup.sh bench` (or `make bench`) to create .venv-bench"
        );
    }
    println!(
        "faultgrid = the deployment path (jparc/infer.rs: candle's gemm kernels on flat buffers); \
         ratio = faultgrid / PyTorch per chunk (below 1: faster), both on one thread; \
         max |Δ| = PyTorch's residuals against candle's on the same weights and inputs"
    );
}
