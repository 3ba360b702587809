//! Errors of the database layer: each names the database file and, where there is
//! one, the table and row (image id, pair) concerned.
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rusqlite::ErrorCode;

/// Everything that can go wrong reading or writing a COLMAP database.
#[derive(Debug, thiserror::Error)]
pub enum DatabaseError {
    /// Another connection held the write lock (or, outside WAL mode, any lock).
    /// `waited` is how long this call actually waited, where it was measured (SQLite
    /// can report a lock at once, without using the busy timeout).
    #[error(
        "database {path} is locked by another process ({}); \
         close the other program using it (COLMAP GUI, a running matcher) and retry",
        describe_wait(.waited, .busy_timeout)
    )]
    Locked {
        path: PathBuf,
        waited: Option<Duration>,
        busy_timeout: Duration,
    },

    /// An SQLite failure that is not a lock.
    #[error("database {path}: {context}: {source}")]
    Sqlite {
        path: PathBuf,
        context: String,
        #[source]
        source: rusqlite::Error,
    },

    /// `create` was asked for a file that already exists.
    #[error("database {path} already exists; tiepoint never replaces an existing database")]
    AlreadyExists { path: PathBuf },

    /// `open` was asked for a file that does not exist.
    #[error("database {path} does not exist")]
    NotFound { path: PathBuf },

    /// The file is an SQLite database without COLMAP's tables.
    #[error("{path} is not a COLMAP database: missing tables {missing:?}")]
    NotAColmapDatabase { path: PathBuf, missing: Vec<String> },

    /// The schema lacks a column tiepoint needs, or has one it cannot fill.
    #[error("database {path}: table {table}, column {column}: {reason}")]
    UnsupportedSchema {
        path: PathBuf,
        table: &'static str,
        column: String,
        reason: String,
    },

    /// A stored row that cannot be decoded (sizes that disagree, unknown ids, ...).
    #[error("database {path}: table {table}, {key}: {what}")]
    Corrupt {
        path: PathBuf,
        table: &'static str,
        key: String,
        what: String,
    },

    /// A value the caller asked to write that COLMAP could not use.
    #[error("database {path}: table {table}, {key}: {what}")]
    InvalidInput {
        path: PathBuf,
        table: &'static str,
        key: String,
        what: String,
    },
}

/// The wait of a [`DatabaseError::Locked`], as it was.
fn describe_wait(waited: &Option<Duration>, busy_timeout: &Duration) -> String {
    match waited {
        Some(w) => format!(
            "gave up after {:.1} s, busy timeout {:.1} s",
            w.as_secs_f64(),
            busy_timeout.as_secs_f64()
        ),
        None => format!("busy timeout {:.1} s", busy_timeout.as_secs_f64()),
    }
}

/// Where an error happened: the database file and its busy timeout.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Ctx<'a> {
    pub path: &'a Path,
    pub busy_timeout: Duration,
}

impl Ctx<'_> {
    /// Wraps an SQLite error; lock and busy errors become [`DatabaseError::Locked`]
    /// (how long it waited unknown).
    pub(crate) fn err(&self, context: &str, source: rusqlite::Error) -> DatabaseError {
        self.wrap(context, source, None)
    }

    /// [`Ctx::err`] for a call that began at `started`: a lock error says how long it
    /// waited.
    pub(crate) fn err_since(
        &self,
        context: &str,
        source: rusqlite::Error,
        started: Instant,
    ) -> DatabaseError {
        self.wrap(context, source, Some(started.elapsed()))
    }

    fn wrap(
        &self,
        context: &str,
        source: rusqlite::Error,
        waited: Option<Duration>,
    ) -> DatabaseError {
        match source.sqlite_error_code() {
            Some(ErrorCode::DatabaseBusy) | Some(ErrorCode::DatabaseLocked) => {
                DatabaseError::Locked {
                    path: self.path.to_path_buf(),
                    waited,
                    busy_timeout: self.busy_timeout,
                }
            }
            _ => DatabaseError::Sqlite {
                path: self.path.to_path_buf(),
                context: context.to_string(),
                source,
            },
        }
    }

    pub(crate) fn path_buf(&self) -> PathBuf {
        self.path.to_path_buf()
    }
}
