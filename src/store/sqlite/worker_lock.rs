//! One retraining worker per database file, however many processes open it.
//!
//! Two workers on one database would each schedule every waiting user and could train the
//! same user at once, against "one job per user at a time" (`docs/retraining.md`) — a rolling
//! restart that overlaps two processes, or a second `--role worker` started by mistake. The
//! worker that runs holds an exclusive advisory lock (`flock`) on a file beside the database,
//! `<database>.worker-lock`; any other waits for it. The kernel drops the lock when the holding
//! process ends, however it ends, so a crashed worker leaves nothing stale behind. The file's
//! contents are never read or written, but it must stay while servers run: a new file under
//! the name would be a new lock. SQLite's own locks are on the database and its `-shm` file and
//! are not touched.

use std::fs::{OpenOptions, TryLockError};
use std::path::PathBuf;

use crate::store::StoreError;
use crate::store::database::WorkerLock;

/// The lock file of the database at `database_file` (SQLite's name for it; empty for an
/// in-memory or temporary database).
fn lock_path(database_file: &str) -> PathBuf {
    PathBuf::from(format!("{database_file}.worker-lock"))
}

/// Takes the worker lock of the database at `database_file`: `None` while another holder
/// has it. A database with no file is this process's alone and needs no lock.
pub fn try_lock(database_file: &str) -> Result<Option<WorkerLock>, StoreError> {
    if database_file.is_empty() {
        return Ok(Some(WorkerLock::unshared()));
    }
    let path = lock_path(database_file);
    let unavailable = |source: std::io::Error| StoreError::File {
        operation: "taking the worker lock",
        path: path.clone(),
        source,
    };
    // A lock file made by another user (a server once run as root) may not be writable, and
    // a lock needs none: only creating the file does.
    let file = match OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
    {
        Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
            OpenOptions::new().read(true).open(&path)
        }
        opened => opened,
    }
    .map_err(unavailable)?;
    match file.try_lock() {
        Ok(()) => Ok(Some(WorkerLock::held(file))),
        Err(TryLockError::WouldBlock) => Ok(None),
        Err(TryLockError::Error(e)) => Err(unavailable(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_holder_at_a_time_and_free_again_once_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("t.db").display().to_string();
        let held = try_lock(&db).unwrap().expect("nobody holds it yet");
        // Another open of the same file, as another process would make, finds it taken.
        assert!(try_lock(&db).unwrap().is_none());
        let other = dir.path().join("other.db").display().to_string();
        assert!(
            try_lock(&other).unwrap().is_some(),
            "each database has its own"
        );
        drop(held);
        assert!(try_lock(&db).unwrap().is_some());
        assert!(
            lock_path(&db).exists(),
            "the file stays; only the lock goes"
        );
    }

    #[test]
    fn a_database_without_a_file_needs_no_lock() {
        let first = try_lock("").unwrap();
        assert!(first.is_some());
        assert!(try_lock("").unwrap().is_some());
    }

    /// What the fallback for a lock file this user may not write relies on: a file opened
    /// read-only takes the same lock.
    #[test]
    fn a_read_only_open_of_the_lock_file_locks_it_too() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir.path().join("t.db").display().to_string();
        drop(try_lock(&db).unwrap());
        let read_only = OpenOptions::new().read(true).open(lock_path(&db)).unwrap();
        read_only.try_lock().unwrap();
        assert!(try_lock(&db).unwrap().is_none());
        drop(read_only);
        assert!(try_lock(&db).unwrap().is_some());
    }

    #[test]
    fn a_lock_file_that_cannot_be_made_is_an_error_not_a_wait() {
        let dir = tempfile::tempdir().unwrap();
        let db = dir
            .path()
            .join("missing-dir")
            .join("t.db")
            .display()
            .to_string();
        let err = try_lock(&db).unwrap_err();
        assert!(err.to_string().contains("worker lock"), "{err}");
    }
}
