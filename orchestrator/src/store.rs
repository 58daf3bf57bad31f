//! The SQLite store: opening, pragmas, migrations, and the two connection pools.
//!
//! All writes go through one connection (`writer`, a pool of size 1), so write transactions never
//! race each other for SQLite's lock (no `SQLITE_BUSY` upgrades); reads use a small pool of their own
//! and, in WAL mode, never wait for the writer.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use faultgrid_schemas::messages::CellDescription;

use crate::error::{Error, Result};
use crate::scheduler::sql;

/// The `store_meta` key `migrations/0005_range_stiff.sql` leaves for [`recompute_range_stiff_ids`].
const RANGE_STIFF_PENDING: &str = "pending/range-stiff-ids";

/// The embedded migrations (`/migrations`).
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");

/// An open store.
#[derive(Debug, Clone)]
pub struct Store {
    /// The only connection that writes.
    pub(crate) writer: SqlitePool,
    /// Connections for reads.
    pub(crate) reader: SqlitePool,
}

impl Store {
    /// Opens (creating if needed) the SQLite database at `path` and brings its schema up to date.
    pub async fn open(path: &Path) -> Result<Store> {
        let url = format!("sqlite://{}", path.display());
        let options = SqliteConnectOptions::from_str(&url)
            .map_err(Error::Db)?
            .create_if_missing(true)
            // WAL: readers never block the writer; NORMAL: a commit survives a process crash
            // (kill -9), which is the durability an ack promises.
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
            .connect_with(options.clone())
            .await?;
        MIGRATOR.run(&writer).await?;
        recompute_range_stiff_ids(&writer).await?;
        let reader = SqlitePoolOptions::new()
            .max_connections(4)
            .idle_timeout(None)
            .max_lifetime(None)
            .connect_with(options.read_only(true))
            .await?;
        Ok(Store { writer, reader })
    }

    /// The writer pool, for benchmarks and tools that add their own tables. The scheduler's
    /// invariants hold only for writes made through [`crate::Scheduler`].
    pub fn writer_pool(&self) -> &SqlitePool {
        &self.writer
    }

    /// Whether the store answers a trivial query.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1").execute(&self.reader).await?;
        Ok(())
    }

    /// Closes every connection (the last close checkpoints the WAL).
    pub async fn close(&self) {
        self.reader.close().await;
        self.writer.close().await;
    }
}

/// The second half of `migrations/0005_range_stiff.sql`: the cells it turned from `range` into
/// `range-stiff` get the ids their new descriptions hash to, in one transaction with deleting its
/// pending key, so it runs once. A lease granted before names the old id: its reports are refused
/// (`cell`) and its job is redone when the lease lapses, never counted twice.
async fn recompute_range_stiff_ids(writer: &SqlitePool) -> Result<()> {
    let mut tx = writer.begin().await?;
    let pending: Option<String> = sqlx::query_scalar(sql!("store_meta_get"))
        .bind(RANGE_STIFF_PENDING)
        .fetch_optional(&mut *tx)
        .await?;
    if pending.is_none() {
        return Ok(());
    }
    let rows: Vec<(i64, String)> = sqlx::query_as(sql!("cells_of_fault_kind"))
        .bind("range-stiff")
        .fetch_all(&mut *tx)
        .await?;
    for (pk, description) in rows {
        let cell: CellDescription = serde_json::from_str(&description)
            .map_err(|e| Error::Corrupt(format!("cell {pk}'s description: {e}")))?;
        sqlx::query(sql!("cell_set_id"))
            .bind(pk)
            .bind(&cell.id().0)
            .execute(&mut *tx)
            .await?;
    }
    sqlx::query(sql!("store_meta_delete"))
        .bind(RANGE_STIFF_PENDING)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(())
}
