//! Re-addressing the cells of a pack (issue 19). Launches before it addressed every cell with the
//! whole pack's hash, so a cell's id changed whenever the pack gained a task; launches now use the
//! task's own hash from the manifest. [`Scheduler::readdress_cells`] moves the old cells of the
//! orchestrator's current pack to their new addresses, so a relaunch of their spec finds them and
//! reuses their episodes. Cells of other packs keep their ids (their tasks' hashes are not
//! known): `docs/COMPATIBILITY.md` says so.

use faultgrid_schemas::messages::CellDescription;
use faultgrid_schemas::pack::PackManifest;
use serde::{Deserialize, Serialize};

use super::{Scheduler, sql};
use crate::error::{Error, Result};

/// What one [`Scheduler::readdress_cells`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Readdressed {
    /// Cells moved to their task's address.
    pub cells: u64,
    /// Cells left at the pack's address: their task is not in the manifest, or a cell already
    /// holds the new address.
    pub kept: u64,
    /// When it ran (scheduler clock, Unix ms).
    pub at_ms: i64,
}

impl Scheduler {
    /// Re-addresses every cell addressed with `manifest`'s whole-pack hash with its task's own
    /// hash, in one transaction, and records that it ran (`store_meta`), so it runs once per
    /// pack hash. Returns `None` when it had already run for this pack. A cell keeps its pk, so
    /// its jobs, recorded episodes and sweeps follow it; a lease granted before it ran names the
    /// old address, so its reports are refused (`cell`) and its job is redone when it lapses.
    pub async fn readdress_cells(&self, manifest: &PackManifest) -> Result<Option<Readdressed>> {
        let key = format!("readdressed/{}", manifest.pack_hash);
        let mut tx = self.store.writer.begin().await?;
        let done: Option<String> = sqlx::query_scalar(sql!("store_meta_get"))
            .bind(&key)
            .fetch_optional(&mut *tx)
            .await?;
        if done.is_some() {
            return Ok(None);
        }
        let rows: Vec<(i64, String)> = sqlx::query_as(sql!("cells_on_pack"))
            .bind(&manifest.pack_hash)
            .fetch_all(&mut *tx)
            .await?;
        let mut out = Readdressed {
            at_ms: self.now_ms(),
            ..Readdressed::default()
        };
        for (pk, description) in rows {
            let mut cell: CellDescription = serde_json::from_str(&description)
                .map_err(|e| Error::Corrupt(format!("cell {pk}'s description: {e}")))?;
            let Some(hash) = manifest.task_hash(cell.task) else {
                out.kept += 1;
                continue;
            };
            cell.scene_pack = hash.to_owned();
            let moved = sqlx::query(sql!("cell_readdress"))
                .bind(pk)
                .bind(&cell.id().0)
                .bind(serde_json::to_string(&cell).expect("BUG: a cell serialises"))
                .bind(hash)
                .execute(&mut *tx)
                .await?
                .rows_affected();
            if moved == 1 {
                out.cells += 1;
            } else {
                out.kept += 1;
            }
        }
        sqlx::query(sql!("store_meta_put"))
            .bind(&key)
            .bind(serde_json::to_string(&out).expect("BUG: counts serialise"))
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Some(out))
    }
}
