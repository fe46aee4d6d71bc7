//! The real `tactician` binary as a child process, for tests that kill it or limit it.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::Value;

/// A running `tactician serve` process.
pub struct ServerProcess {
    pub child: Child,
    pub address: SocketAddr,
    /// Every JSON line it has logged so far.
    logs: Arc<Mutex<Vec<Value>>>,
}

impl ServerProcess {
    /// Starts the binary on the SQLite file `db_path`, as [`ServerProcess::start_url`].
    pub fn start(db_path: &Path, env: &[(&str, &str)]) -> Self {
        Self::start_url(&format!("sqlite://{}", db_path.display()), env)
    }

    /// Starts the binary on `database_url`, port 0, and waits for the address it logs.
    pub fn start_url(database_url: &str, env: &[(&str, &str)]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_tactician"));
        command
            .args(["serve", "--listen", "127.0.0.1:0", "--log-format", "json"])
            .args(["--database-url", database_url])
            .env("TACTICIAN_RETRAIN_DEBOUNCE_MS", "50")
            .env("TACTICIAN_RETRAIN_MAX_DELAY_MS", "500")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (k, v) in env {
            command.env(k, v);
        }
        let mut child = command.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let logs = Arc::<Mutex<Vec<Value>>>::default();
        let kept = Arc::clone(&logs);
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                // A line that is not JSON (a start refused before logging began) is kept as
                // a string, to show if the start fails.
                let v = serde_json::from_str::<Value>(&line).unwrap_or(Value::String(line));
                // Every role logs the address it serves on (a worker its operations routes).
                if v["fields"]["message"] == "listening"
                    && let Some(tx) = tx.take()
                {
                    let address = v["fields"]["address"].as_str().unwrap_or("").to_string();
                    let _ = tx.send(address);
                }
                kept.lock().unwrap().push(v);
            }
        });
        let address = match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(address) => address.parse().unwrap(),
            Err(e) => {
                let _ = child.kill();
                let status = child.wait();
                // The reader thread ends with the pipe: its lines are all in.
                std::thread::sleep(Duration::from_millis(100));
                panic!(
                    "the server did not log its address ({e}, {status:?}): {:?}",
                    logs.lock().unwrap()
                );
            }
        };
        Self {
            child,
            address,
            logs,
        }
    }

    /// The `fields` of every line logged so far with `message`.
    pub fn logged(&self, message: &str) -> Vec<Value> {
        let logs = self.logs.lock().unwrap();
        logs.iter()
            .filter(|v| v["fields"]["message"] == message)
            .map(|v| v["fields"].clone())
            .collect()
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.address)
    }

    /// SIGKILL, and reap.
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `PRAGMA integrity_check` and every stored (user_id, event_id) with its count, read
/// straight from the file.
pub async fn inspect(db_path: &Path) -> (String, Vec<(String, String, i64)>) {
    use sqlx::{ConnectOptions, Row};
    let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(db_path)
        .connect()
        .await
        .unwrap();
    let integrity: String = sqlx::query("PRAGMA integrity_check")
        .fetch_one(&mut conn)
        .await
        .unwrap()
        .get(0);
    let rows = sqlx::query("SELECT user_id, event_id, COUNT(*) FROM feedback GROUP BY 1, 2")
        .fetch_all(&mut conn)
        .await
        .unwrap();
    let events = rows
        .iter()
        .map(|r| (r.get(0), r.get(1), r.get(2)))
        .collect();
    (integrity, events)
}
