//! What can go wrong below the [`Store`](super::Store) interface. Every variant is the
//! server's problem, not the client's; the HTTP layer maps them to statuses (unavailable →
//! `503` with `Retry-After`, corruption → `500`).

use std::sync::Arc;

/// A store failure, with the error it came from.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database refused or failed a read or a write (disk full, I/O error, locked).
    #[error("database unavailable while {operation}")]
    Unavailable {
        /// What the store was doing.
        operation: &'static str,
        /// The driver's error.
        #[source]
        source: sqlx::Error,
    },
    /// A file beside the database (the worker lock) could not be opened or locked.
    #[error("{operation} {path}")]
    File {
        /// What the store was doing.
        operation: &'static str,
        /// The file.
        path: std::path::PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The operating system gave no randomness for the decision secret.
    #[error("no randomness for the decision secret")]
    Randomness(#[source] getrandom::Error),
    /// The write batch this write was committed in failed as a whole and was rolled back;
    /// every write in it gets the same error.
    #[error("the write batch was rolled back")]
    Batch(#[source] Arc<StoreError>),
    /// Stored data could not be decoded: a bug or a corrupted row.
    #[error("stored data is invalid: {0}")]
    Corrupt(String),
    /// The writer task has stopped (shutdown).
    #[error("the store is shutting down")]
    Closed,
    /// The store's settings name nothing it can open (a database URL of no known engine).
    #[error("{0}")]
    Settings(String),
}

impl StoreError {
    /// A decoding failure of stored data.
    pub fn corrupt(what: impl std::fmt::Display) -> Self {
        Self::Corrupt(what.to_string())
    }

    /// Whether stored data is at fault (a bug or corruption), not the database's state.
    pub fn is_corrupt(&self) -> bool {
        match self {
            Self::Corrupt(_) => true,
            Self::Batch(inner) => inner.is_corrupt(),
            _ => false,
        }
    }

    /// The error and each of its sources, joined: what a log line or a 5xx detail says.
    pub fn chain(&self) -> String {
        chain_of(self)
    }
}

/// `error` and each of its sources, joined by ": ", a source left out where the text so far
/// already ends with it (sqlx's I/O error writes its source into its own message).
pub fn chain_of(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let cause_text = cause.to_string();
        if !text.ends_with(&cause_text) {
            text.push_str(": ");
            text.push_str(&cause_text);
        }
        source = cause.source();
    }
    text
}

/// A driver error met by code that does not say what it was doing; the store's methods name
/// the operation with [`During::during`].
impl From<sqlx::Error> for StoreError {
    fn from(source: sqlx::Error) -> Self {
        Self::Unavailable {
            operation: "accessing the database",
            source,
        }
    }
}

/// Names the operation a driver error interrupted.
pub trait During<T> {
    /// The result, with `operation` as what the store was doing when it failed.
    fn during(self, operation: &'static str) -> Result<T, StoreError>;
}

impl<T> During<T> for Result<T, StoreError> {
    fn during(self, operation: &'static str) -> Result<T, StoreError> {
        self.map_err(|e| match e {
            StoreError::Unavailable { source, .. } => StoreError::Unavailable { operation, source },
            other => other,
        })
    }
}

impl<T> During<T> for Result<T, sqlx::Error> {
    fn during(self, operation: &'static str) -> Result<T, StoreError> {
        self.map_err(|source| StoreError::Unavailable { operation, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_names_what_failed_and_keeps_its_source() {
        let e: Result<(), StoreError> = Err(sqlx::Error::PoolTimedOut.into());
        let e = e.during("appending feedback").unwrap_err();
        assert_eq!(
            e.to_string(),
            "database unavailable while appending feedback"
        );
        assert!(matches!(
            std::error::Error::source(&e).and_then(|s| s.downcast_ref::<sqlx::Error>()),
            Some(sqlx::Error::PoolTimedOut)
        ));
        assert!(
            e.chain()
                .starts_with("database unavailable while appending feedback: ")
        );
        let io = StoreError::from(sqlx::Error::Io(std::io::Error::other("connection reset")));
        assert_eq!(
            io.chain(),
            "database unavailable while accessing the database: \
             error communicating with database: connection reset",
            "a source its parent already wrote is not written again"
        );
        let batch = StoreError::Batch(Arc::new(StoreError::corrupt("bad row")));
        assert!(batch.is_corrupt());
        assert!(!StoreError::Closed.is_corrupt());
    }
}
