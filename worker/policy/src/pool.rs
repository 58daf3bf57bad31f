//! Running many episodes on this machine: a fixed number of threads, each keeping the envs of
//! the task it is on, taking the next item until none are left.
//!
//! Used by `faultgrid backbone eval`, `train-bc`'s demonstrations, `calibrator collect` and
//! `calibrator eval`. (Distributed runs go through the orchestrator and `faultgrid worker`.)

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use faultgrid_env::{LiberoEnv, ScenePack, TaskData};
use faultgrid_schemas::TaskId;

use crate::error::{Result, WorkerError};

/// Run `work(envs, item)` for every item on `threads` threads. Each thread builds its envs with
/// `make(task data)` when it reaches an item of another task than the one it holds (items are
/// best ordered by task). Results come back in item order. The first error (a task that does not
/// load, or one `work` returns) stops every thread after its current item and is returned.
pub fn run_on_envs<I, S, R>(
    pack: &ScenePack,
    items: &[I],
    task_of: impl Fn(&I) -> TaskId + Sync,
    threads: usize,
    make: impl Fn(TaskData) -> Result<S> + Sync,
    work: impl Fn(&mut S, &I) -> Result<R> + Sync,
) -> Result<Vec<R>>
where
    I: Sync,
    R: Send,
{
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    let first_error: Mutex<Option<WorkerError>> = Mutex::new(None);
    let next = AtomicUsize::new(0);
    let stop = std::sync::atomic::AtomicBool::new(false);
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                let mut held: Option<(TaskId, S)> = None;
                while !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let task = task_of(item);
                    let mut run = || -> Result<R> {
                        if held.as_ref().is_none_or(|(t, _)| *t != task) {
                            held = Some((task, make(pack.load_task(task)?)?));
                        }
                        work(&mut held.as_mut().expect("BUG: loaded above").1, item)
                    };
                    match run() {
                        Ok(r) => results.lock().expect("BUG: no panics while held")[i] = Some(r),
                        Err(e) => {
                            first_error
                                .lock()
                                .expect("BUG: no panics while held")
                                .get_or_insert(e);
                            stop.store(true, Ordering::Relaxed);
                            break;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("BUG: no panics while held") {
        return Err(e);
    }
    Ok(results
        .into_inner()
        .expect("BUG: no panics while held")
        .into_iter()
        .map(|r| r.expect("BUG: every item ran"))
        .collect())
}

/// [`run_on_envs`] with one plain env per thread.
pub fn run_on_env<I, R>(
    pack: &ScenePack,
    items: &[I],
    task_of: impl Fn(&I) -> TaskId + Sync,
    threads: usize,
    work: impl Fn(&mut LiberoEnv, &I) -> Result<R> + Sync,
) -> Result<Vec<R>>
where
    I: Sync,
    R: Send,
{
    run_on_envs(
        pack,
        items,
        task_of,
        threads,
        |t| Ok(LiberoEnv::new(t)?),
        work,
    )
}
