//! The crate's one error type. The HTTP edge maps it to a status code and a JSON body
//! (`api::error`); the CLI prints it.

use faultgrid_schemas::sweep::SpecError;

/// Everything that can go wrong in the orchestrator, its API and its CLI.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// SQLite said no. Usually a full disk or a database another program holds locked.
    #[error("store error: {0}")]
    Db(#[from] sqlx::Error),
    /// The store's schema could not be brought up to date.
    #[error("cannot migrate the store (is it from a newer faultgrid?): {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A sweep spec was rejected.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// No such sweep.
    #[error("no sweep {0}: list sweeps with GET /api/sweeps (or `faultgrid sweep list`)")]
    SweepNotFound(i64),
    /// The request conflicts with the sweep's state.
    #[error("{0}")]
    Conflict(String),
    /// A request was malformed (bad query parameter, bad body).
    #[error("{0}")]
    BadRequest(String),
    /// A figure or analysis needs cells the sweep does not have (the message says which spec
    /// entry adds them).
    #[error("{0}")]
    NoData(String),
    /// An episode has no recording of the kind asked for (the message says how one is made).
    #[error("{0}")]
    NotRecorded(String),
    /// A figure could not be rendered on this machine (the message says what to install).
    #[error("{0}")]
    Render(String),
    /// A mutating request lacked the bearer token.
    #[error(
        "this endpoint needs `Authorization: Bearer <token>` (the token `serve --token` was started with)"
    )]
    Unauthorized,
    /// The Zenoh bus could not be opened (port taken, bad endpoint).
    #[error("zenoh bus: {0}")]
    Bus(String),
    /// A row in the store does not decode: the store was edited by hand or is corrupt.
    #[error("store holds a malformed row: {0}")]
    Corrupt(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// Which file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The CLI's call to the API failed: it could not reach it, or the API answered with an
    /// error (`faultgrid_client::ClientError`, whose message this is).
    #[error(transparent)]
    Client(#[from] faultgrid_client::ClientError),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Each figure error becomes the orchestrator's error of the same name and message.
impl From<faultgrid_plot::Error> for Error {
    fn from(e: faultgrid_plot::Error) -> Self {
        match e {
            faultgrid_plot::Error::NoData(m) => Error::NoData(m),
            faultgrid_plot::Error::BadRequest(m) => Error::BadRequest(m),
            faultgrid_plot::Error::Render(m) => Error::Render(m),
        }
    }
}
