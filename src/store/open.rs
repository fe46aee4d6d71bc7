//! Choosing the store by the database URL's scheme: `sqlite:` is the embedded default,
//! `postgres:` (or `postgresql:`) the engine several processes share.

use std::sync::Arc;
use std::time::Duration;

use super::postgres::{PostgresSettings, PostgresStore};
use super::sqlite::{SqliteSettings, SqliteStore};
use super::{ChangeSink, Store, StoreError};

/// The database engines a URL can name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// SQLite, in one file.
    Sqlite,
    /// PostgreSQL, on a server.
    Postgres,
}

impl Engine {
    /// The engine `url` names; an error that says what is accepted otherwise.
    pub fn of(url: &str) -> Result<Self, String> {
        let scheme = url.split_once(':').map_or("", |(s, _)| s);
        match scheme.to_ascii_lowercase().as_str() {
            "sqlite" => Ok(Self::Sqlite),
            "postgres" | "postgresql" => Ok(Self::Postgres),
            _ => Err(format!(
                "database url {:?} names no engine this build has: use sqlite://path or postgres://host/database",
                redacted(url)
            )),
        }
    }
}

/// `url` without the password its user part may carry, for messages and logs.
pub fn redacted(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let (authority, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
    match authority.rsplit_once('@') {
        Some((user, host)) => match user.split_once(':') {
            Some((name, _)) => format!("{scheme}://{name}:***@{host}{path}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// How to open either store.
#[derive(Debug, Clone)]
pub struct StoreSettings {
    /// The database URL.
    pub url: String,
    /// Most writes committed in one transaction.
    pub max_batch: usize,
    /// The longest a batch waits for more writes after the previous commit started.
    pub batch_wait: Duration,
    /// SQLite: reader connections.
    pub sqlite_readers: u32,
    /// PostgreSQL: connections per process.
    pub pool_size: u32,
}

/// Opens (creating where the engine does, and migrating) the store `settings.url` names,
/// with its writer task, which ends once the store is dropped and its queue is committed.
pub async fn open(
    settings: &StoreSettings,
    sink: Arc<dyn ChangeSink>,
    on_batch: Arc<dyn Fn(usize) + Send + Sync>,
) -> Result<(Arc<dyn Store>, tokio::task::JoinHandle<()>), StoreError> {
    let engine = Engine::of(&settings.url).map_err(StoreError::Settings)?;
    Ok(match engine {
        Engine::Sqlite => {
            let (store, task) = SqliteStore::open(
                &SqliteSettings {
                    url: settings.url.clone(),
                    max_batch: settings.max_batch,
                    readers: settings.sqlite_readers,
                    batch_wait: settings.batch_wait,
                },
                sink,
                on_batch,
            )
            .await?;
            (Arc::new(store), task)
        }
        Engine::Postgres => {
            let (store, task) = PostgresStore::open(
                &PostgresSettings {
                    url: settings.url.clone(),
                    pool_size: settings.pool_size,
                    max_batch: settings.max_batch,
                    batch_wait: settings.batch_wait,
                },
                sink,
                on_batch,
            )
            .await?;
            (Arc::new(store), task)
        }
    })
}

/// Migrates the database at `url` (creating a SQLite file); what it runs on, for
/// `tactician migrate`.
pub async fn migrate(url: &str) -> Result<String, StoreError> {
    match Engine::of(url).map_err(StoreError::Settings)? {
        Engine::Sqlite => Ok(format!("SQLite {}", super::sqlite::migrate(url).await?)),
        Engine::Postgres => Ok(format!(
            "PostgreSQL {}",
            super::postgres::migrate(url).await?
        )),
    }
}

/// Why a command that works on an existing database (`tactician token`, `tactician backup`)
/// cannot use the one at a URL. Only `serve` and `migrate` create or migrate a database.
#[derive(Debug, thiserror::Error)]
pub enum ExistingError {
    /// No file at the URL.
    #[error("no database at {0}: `tactician serve` or `tactician migrate` creates one")]
    Missing(String),
    /// The database's migrations are not this binary's.
    #[error(
        "the database at {url} has migrations {applied:?}, this binary has 1 to {expected}: migrate it with `tactician migrate` (or use the binary that matches it)"
    )]
    Migrations {
        /// The database.
        url: String,
        /// The versions applied to it.
        applied: Vec<i64>,
        /// The newest version this binary has.
        expected: i64,
    },
    /// The database could not be read.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl ExistingError {
    /// `Ok` when the `applied` migrations (version, checksum) of the database at `url` are
    /// exactly `migrator`'s.
    pub fn unless_migrated(
        url: &str,
        migrator: &sqlx::migrate::Migrator,
        applied: Vec<(i64, Vec<u8>)>,
    ) -> Result<(), Self> {
        let ours: Vec<(i64, Vec<u8>)> = migrator
            .iter()
            .map(|m| (m.version, m.checksum.to_vec()))
            .collect();
        if applied == ours {
            return Ok(());
        }
        Err(Self::Migrations {
            url: redacted(url),
            applied: applied.into_iter().map(|(v, _)| v).collect(),
            expected: ours.last().map_or(0, |(v, _)| *v),
        })
    }
}

/// Opens the existing database at `url` for a command beside a running server, with the
/// settings such a command needs: nothing is created or migrated, and a database whose
/// migrations are not exactly this binary's is refused. Close the store and await the task
/// when done.
pub async fn open_existing(
    url: &str,
) -> Result<(Arc<dyn Store>, tokio::task::JoinHandle<()>), ExistingError> {
    match Engine::of(url).map_err(StoreError::Settings)? {
        Engine::Sqlite => {
            use sqlx::Connection;
            super::sqlite::open_existing(url)
                .await?
                .close()
                .await
                .map_err(StoreError::from)?;
        }
        Engine::Postgres => super::postgres::connection::check_existing(url).await?,
    }
    let settings = StoreSettings {
        url: url.to_string(),
        max_batch: 16,
        batch_wait: Duration::ZERO,
        sqlite_readers: 1,
        pool_size: 2,
    };
    struct Ignore;
    impl ChangeSink for Ignore {
        fn apply(&self, _: &super::Change) {}
    }
    Ok(open(&settings, Arc::new(Ignore), Arc::new(|_| ())).await?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scheme_names_the_engine() {
        assert_eq!(Engine::of("sqlite://t.db"), Ok(Engine::Sqlite));
        assert_eq!(Engine::of("sqlite::memory:"), Ok(Engine::Sqlite));
        assert_eq!(Engine::of("postgres://h/db"), Ok(Engine::Postgres));
        assert_eq!(Engine::of("PostgreSQL://h/db"), Ok(Engine::Postgres));
        let refused = Engine::of("mysql://u:pw@h/db").unwrap_err();
        assert!(
            refused.contains("sqlite://") && !refused.contains("pw"),
            "{refused}"
        );
        assert!(Engine::of("t.db").is_err());
    }

    #[test]
    fn a_password_never_reaches_a_message() {
        assert_eq!(
            redacted("postgres://app:s3cret@db:5432/fleet?sslmode=require"),
            "postgres://app:***@db:5432/fleet?sslmode=require"
        );
        assert_eq!(
            redacted("postgres://app@db/fleet"),
            "postgres://app@db/fleet"
        );
        assert_eq!(redacted("sqlite:///data/t.db"), "sqlite:///data/t.db");
    }
}
