//! The real `tactician` binary as a child process, for tests that kill it or limit it.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;

/// A running `tactician serve` process.
pub struct ServerProcess {
    pub child: Child,
    pub address: SocketAddr,
}

impl ServerProcess {
    /// Starts the binary on `db_path`, port 0, and waits for the address it logs (a worker-only
    /// process gets `127.0.0.1:0`).
    pub fn start(db_path: &Path, env: &[(&str, &str)]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_tactician"));
        command
            .args(["serve", "--listen", "127.0.0.1:0", "--log-format", "json"])
            .args(["--database-url", &format!("sqlite://{}", db_path.display())])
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
        std::thread::spawn(move || {
            let mut tx = Some(tx);
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let Ok(v) = serde_json::from_str::<Value>(&line) else {
                    continue;
                };
                let message = v["fields"]["message"].as_str().unwrap_or("");
                // A worker-only process serves no HTTP: its start is the signal.
                let address = match message {
                    "listening" => v["fields"]["address"].as_str().unwrap_or("").to_string(),
                    m if m.starts_with("worker only") => "127.0.0.1:0".to_string(),
                    _ => continue,
                };
                if let Some(tx) = tx.take() {
                    let _ = tx.send(address);
                }
            }
        });
        let address = rx
            .recv_timeout(Duration::from_secs(20))
            .expect("the server did not log its address")
            .parse()
            .unwrap();
        Self { child, address }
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
