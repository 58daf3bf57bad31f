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

use crate::error::{Error, Result};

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
