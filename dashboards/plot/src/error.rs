//! The crate's one error type. The orchestrator maps each variant onto its own error of the same
//! name (same message, same HTTP status).

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A figure needs cells the sweep does not have (the message says which spec entry adds
    /// them).
    #[error("{0}")]
    NoData(String),
    /// The figure was asked for wrongly (an unknown format, a missing report).
    #[error("{0}")]
    BadRequest(String),
    /// A figure could not be rendered on this machine (the message says what to install).
    #[error("{0}")]
    Render(String),
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
