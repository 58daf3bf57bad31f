//! The scene pack's manifest, and the one command that exports what a pack lacks.
//!
//! `worker/env/exporter/export_libero.py` writes `manifest.json`; the env crate reads the pack
//! behind it, and the orchestrator reads only the manifest, to reject a sweep that names a task
//! its pack does not hold before any worker is handed a job for it. Every "not in the pack" error,
//! wherever it is raised, names the same command: [`export_command`].

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::task::{Suite, TaskId};

/// `manifest.json`'s `format`.
pub const FORMAT: &str = "faultgrid-scene-pack";

/// The exporter version this build reads; the pack directory is keyed by it (`libero-v2`).
pub const EXPORTER_VERSION: &str = "2";

/// `manifest.json`: what made the pack and a content hash per task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PackManifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// The exporter's layout version.
    pub exporter_version: String,
    /// Versions of LIBERO, robosuite, MuJoCo, numpy and Python that exported it.
    pub versions: BTreeMap<String, String>,
    /// Exported tasks by `<suite>/<index>`.
    pub tasks: BTreeMap<String, ManifestTask>,
    /// sha256 over every task's hash: changes whenever any exported task does, and whenever a
    /// task is added.
    pub pack_hash: String,
}

/// One task's manifest entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestTask {
    /// sha256 over the task's scene, init states, metadata and the assets it uses.
    pub hash: String,
    /// The instruction.
    pub language: String,
}

impl PackManifest {
    /// Parses `manifest.json` and checks that this build reads its format and version; the error
    /// says what is wrong and what to run.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let m: PackManifest = serde_json::from_str(text).map_err(|e| e.to_string())?;
        if m.format != FORMAT || m.exporter_version != EXPORTER_VERSION {
            return Err(format!(
                "pack format {} v{}, this build reads {FORMAT} v{EXPORTER_VERSION}: rerun `make setup`",
                m.format, m.exporter_version
            ));
        }
        Ok(m)
    }

    /// Whether the pack holds `task`.
    pub fn contains(&self, task: TaskId) -> bool {
        self.tasks.contains_key(&task.to_string())
    }

    /// `task`'s content hash, if the pack holds it: what a cell of `task` is addressed with.
    pub fn task_hash(&self, task: TaskId) -> Option<&str> {
        self.tasks.get(&task.to_string()).map(|t| t.hash.as_str())
    }

    /// The tasks of `wanted` the pack does not hold, sorted, each once.
    pub fn missing(&self, wanted: impl IntoIterator<Item = TaskId>) -> Vec<TaskId> {
        let mut out: Vec<TaskId> = wanted.into_iter().filter(|t| !self.contains(*t)).collect();
        out.sort();
        out.dedup();
        out
    }
}

/// Make `to` a pack holding the tasks of the pack at `from` that `keep` accepts: its manifest
/// without the others, beside links to `from`'s task and asset directories (nothing is copied).
/// The tests use it to have a pack that lacks some tasks whatever the machine has exported.
#[cfg(unix)]
pub fn link_subset(
    from: &Path,
    to: &Path,
    keep: impl Fn(TaskId) -> bool,
) -> std::io::Result<PackManifest> {
    // Every error names the path it met and what to do, as the pack's own errors do.
    let at = |p: &Path, what: &str| {
        let p = p.display().to_string();
        let what = what.to_owned();
        move |e: std::io::Error| std::io::Error::new(e.kind(), format!("{what} {p}: {e}"))
    };
    let manifest_path = from.join("manifest.json");
    let text = std::fs::read_to_string(&manifest_path).map_err(|e| {
        std::io::Error::new(
            e.kind(),
            format!(
                "reading the scene pack manifest {}: {e} (export the pack with `make setup`, or \
                 `faultgrid pack export`)",
                manifest_path.display()
            ),
        )
    })?;
    let mut manifest = PackManifest::from_json(&text).map_err(|why| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("{}: {why}", manifest_path.display()),
        )
    })?;
    manifest
        .tasks
        .retain(|id, _| id.parse().is_ok_and(|t: TaskId| keep(t)));
    std::fs::create_dir_all(to).map_err(at(to, "creating"))?;
    for sub in ["tasks", "assets"] {
        let link = to.join(sub);
        std::os::unix::fs::symlink(from.join(sub), &link).map_err(at(&link, "linking"))?;
    }
    let json = serde_json::to_vec_pretty(&manifest).expect("BUG: a manifest serialises");
    let out = to.join("manifest.json");
    std::fs::write(&out, json).map_err(at(&out, "writing"))?;
    Ok(manifest)
}

/// The shared cache `make setup` fills (venv, libmujoco, packs, default checkpoints):
/// `$FAULTGRID_CACHE`, else `~/.cache/faultgrid`.
pub fn cache_dir() -> PathBuf {
    std::env::var_os("FAULTGRID_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/faultgrid")))
        .unwrap_or_else(|| PathBuf::from(".cache/faultgrid"))
}

/// Where a pack is looked for: `explicit`, else `$FAULTGRID_PACK`, else the link `make setup`
/// leaves at `$FAULTGRID_CACHE/pack` (default `~/.cache/faultgrid/pack`).
pub fn default_dir(explicit: Option<&Path>) -> PathBuf {
    if let Some(p) = explicit {
        return p.to_owned();
    }
    if let Some(p) = std::env::var_os("FAULTGRID_PACK") {
        return PathBuf::from(p);
    }
    cache_dir().join("pack")
}

/// [`export_command`] for the pack at `dir`: names the directory only when it is not the
/// default one ([`default_dir`]), which `make pack` exports into by itself.
pub fn export_command_for(tasks: &[TaskId], dir: &Path) -> String {
    let default = default_dir(None);
    let same = match (dir.canonicalize(), default.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => dir == default,
    };
    export_command(tasks, (!same).then_some(dir))
}

/// The command that exports `tasks` into a pack: `make pack TASKS=...`, run in a faultgrid
/// checkout. A suite all of whose tasks are listed is written as the suite's name
/// (`TASKS=libero_goal`), which the exporter reads as every task of it. `pack` is the pack
/// directory when it is not the default one `make setup` links (`FAULTGRID_PACK=... make pack`).
pub fn export_command(tasks: &[TaskId], pack: Option<&Path>) -> String {
    let mut items: Vec<String> = Vec::new();
    for suite in Suite::ALL {
        let of_suite: Vec<u32> = {
            let mut v: Vec<u32> = tasks
                .iter()
                .filter(|t| t.suite == suite)
                .map(|t| t.index)
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        if of_suite.len() == suite.num_tasks() as usize {
            items.push(suite.as_str().to_owned());
        } else {
            items.extend(of_suite.iter().map(|i| format!("{suite}/{i}")));
        }
    }
    let mut cmd = String::new();
    if let Some(p) = pack {
        let _ = write!(cmd, "FAULTGRID_PACK={} ", p.display());
    }
    let _ = write!(cmd, "make pack TASKS={}", items.join(","));
    cmd
}

/// Tasks a pack lacks, with the command that exports them: the one message every "not in the
/// pack" error carries (`… not in the scene pack at DIR: export them with `make pack …``).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MissingTasks {
    /// The tasks, sorted, each once.
    pub tasks: Vec<TaskId>,
    /// The pack.
    pub pack: PathBuf,
    /// [`export_command_for`] them.
    pub command: String,
}

impl PackManifest {
    /// The tasks of `wanted` the pack at `dir` (this manifest's) lacks, or `None` when it holds
    /// them all.
    pub fn missing_from(
        &self,
        wanted: impl IntoIterator<Item = TaskId>,
        dir: &Path,
    ) -> Option<MissingTasks> {
        let tasks = self.missing(wanted);
        (!tasks.is_empty()).then(|| MissingTasks {
            command: export_command_for(&tasks, dir),
            pack: dir.to_owned(),
            tasks,
        })
    }
}

impl std::fmt::Display for MissingTasks {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} not in the scene pack at {}: export {} with `{}`",
            list_tasks(&self.tasks),
            self.pack.display(),
            if self.tasks.len() == 1 { "it" } else { "them" },
            self.command
        )
    }
}

/// `a, b, c` for a short list of tasks, `a, b, … (N in all)` for a long one.
pub fn list_tasks(tasks: &[TaskId]) -> String {
    const SHOWN: usize = 6;
    let shown: Vec<String> = tasks.iter().take(SHOWN).map(ToString::to_string).collect();
    if tasks.len() > SHOWN {
        format!("{}, … ({} in all)", shown.join(", "), tasks.len())
    } else {
        shown.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(s: &str) -> TaskId {
        s.parse().unwrap()
    }

    fn manifest(tasks: &[&str]) -> PackManifest {
        PackManifest {
            format: FORMAT.into(),
            exporter_version: EXPORTER_VERSION.into(),
            versions: BTreeMap::new(),
            tasks: tasks
                .iter()
                .map(|k| {
                    let e = ManifestTask {
                        hash: "h".into(),
                        language: "l".into(),
                    };
                    ((*k).to_owned(), e)
                })
                .collect(),
            pack_hash: "p".into(),
        }
    }

    #[test]
    fn missing_is_sorted_and_deduplicated() {
        let m = manifest(&["libero_spatial/0", "libero_goal/1"]);
        let wanted = [
            t("libero_goal/3"),
            t("libero_spatial/0"),
            t("libero_goal/3"),
            t("libero_spatial/2"),
        ];
        assert_eq!(
            m.missing(wanted),
            vec![t("libero_spatial/2"), t("libero_goal/3")]
        );
        assert!(m.missing([t("libero_goal/1")]).is_empty());
    }

    #[test]
    fn export_command_names_tasks_and_whole_suites() {
        let mut tasks: Vec<TaskId> = (0..10).map(|i| t(&format!("libero_goal/{i}"))).collect();
        tasks.push(t("libero_10/9"));
        tasks.push(t("libero_10/3"));
        assert_eq!(
            export_command(&tasks, None),
            "make pack TASKS=libero_goal,libero_10/3,libero_10/9"
        );
        assert_eq!(
            export_command(&[t("libero_object/4")], Some(Path::new("/data/pack"))),
            "FAULTGRID_PACK=/data/pack make pack TASKS=libero_object/4"
        );
    }

    #[test]
    fn from_json_rejects_other_versions_with_what_to_run() {
        let mut m = manifest(&["libero_spatial/0"]);
        let ok = serde_json::to_string(&m).unwrap();
        assert_eq!(PackManifest::from_json(&ok).unwrap(), m);
        m.exporter_version = "1".into();
        let err = PackManifest::from_json(&serde_json::to_string(&m).unwrap()).unwrap_err();
        assert!(err.contains("v1") && err.contains("make setup"), "{err}");
        assert!(PackManifest::from_json("{").is_err());
    }

    #[test]
    fn list_tasks_elides_long_lists() {
        let tasks: Vec<TaskId> = (0..8).map(|i| t(&format!("libero_10/{i}"))).collect();
        assert_eq!(list_tasks(&tasks[..2]), "libero_10/0, libero_10/1");
        assert!(list_tasks(&tasks).ends_with("… (8 in all)"));
    }

    #[cfg(unix)]
    #[test]
    fn link_subset_names_the_path_it_failed_on_and_what_to_do() {
        let dir =
            std::env::temp_dir().join(format!("faultgrid-link-subset-{}", std::process::id()));
        let from = dir.join("no-pack-here");
        let e = link_subset(&from, &dir.join("sub"), |_| true).unwrap_err();
        let msg = e.to_string();
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        assert!(
            msg.contains(&from.join("manifest.json").display().to_string()),
            "{msg}"
        );
        assert!(msg.contains("make setup"), "{msg}");

        // A manifest that is not one: its path and why.
        std::fs::create_dir_all(&from).unwrap();
        std::fs::write(from.join("manifest.json"), "{").unwrap();
        let e = link_subset(&from, &dir.join("sub"), |_| true).unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::InvalidData);
        assert!(e.to_string().contains("manifest.json"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
