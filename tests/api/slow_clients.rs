//! Slow and idle clients cannot hold the service: a head that trickles in is cut at the
//! header-read timeout, an idle kept-alive connection at the keep-alive timeout, and beyond
//! the connection cap a connection is closed at once, so a server whose file limit is
//! smaller than the crowd answers a new client again once the crowd's heads time out.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::helpers::{eventually, spawn_app_with};

/// Waits until the server closes `stream` (a read of 0 bytes or an error); how long it took.
async fn closed_after(stream: &mut TcpStream, limit: Duration) -> Duration {
    let started = Instant::now();
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(limit, stream.read(&mut buf)).await {
            Err(_) => panic!("still open after {limit:?}"),
            Ok(Ok(0) | Err(_)) => return started.elapsed(),
            Ok(Ok(_)) => {}
        }
    }
}

#[tokio::test]
async fn a_trickling_head_is_cut_at_the_header_read_timeout() {
    let app = spawn_app_with(|a| {
        a.header_read_timeout_secs = 1;
        a.keep_alive_timeout_secs = 30;
    })
    .await;
    let mut stream = TcpStream::connect(app.address).await.unwrap();
    let head = b"GET /healthz HTTP/1.1\r\nhost: t\r\n";
    let trickle = async {
        for byte in head.iter().cycle() {
            if stream.write_all(&[*byte]).await.is_err() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    let cut = tokio::time::timeout(Duration::from_secs(5), trickle).await;
    assert!(cut.is_ok(), "the server kept reading a head for 5 s");
}

#[tokio::test]
async fn an_idle_connection_waits_the_keep_alive_timeout_not_the_header_one() {
    let app = spawn_app_with(|a| {
        a.header_read_timeout_secs = 1;
        a.keep_alive_timeout_secs = 3;
    })
    .await;
    let mut stream = TcpStream::connect(app.address).await.unwrap();
    let request = b"GET /healthz HTTP/1.1\r\nhost: t\r\n\r\n";
    for _ in 0..2 {
        stream.write_all(request).await.unwrap();
        let mut buf = [0u8; 1024];
        let n = stream.read(&mut buf).await.unwrap();
        assert!(buf[..n].starts_with(b"HTTP/1.1 200"));
        // Longer than the header-read timeout: still open for the next request.
        tokio::time::sleep(Duration::from_millis(1500)).await;
    }
    let idle = closed_after(&mut stream, Duration::from_secs(5)).await;
    assert!(
        idle < Duration::from_secs(3),
        "closed {idle:?} after the last 1.5 s wait"
    );
}

/// The binary under a file limit of 256 descriptors, with a 2 s header-read timeout.
struct Limited {
    child: std::process::Child,
    address: String,
    _dir: tempfile::TempDir,
}

impl Drop for Limited {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn limited_server() -> Limited {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("server.log");
    let script = format!(
        "ulimit -n 256 && exec \"$0\" serve --listen 127.0.0.1:0 --log-format json --database-url sqlite://{}/t.db --header-read-timeout-secs 2 2> {}",
        dir.path().display(),
        log.display()
    );
    let child = Command::new("sh")
        .args(["-c", &script, env!("CARGO_BIN_EXE_tactician")])
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    let address = loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if let Some(at) = text.find("\"address\":\"") {
            let rest = &text[at + 11..];
            break rest[..rest.find('"').unwrap()].to_string();
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no address: {text}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    Limited {
        child,
        address,
        _dir: dir,
    }
}

async fn healthz(address: &str) -> Option<()> {
    let mut stream = TcpStream::connect(address).await.ok()?;
    stream
        .write_all(b"GET /healthz HTTP/1.1\r\nhost: t\r\nconnection: close\r\n\r\n")
        .await
        .ok()?;
    let mut answer = Vec::new();
    tokio::time::timeout(Duration::from_secs(1), stream.read_to_end(&mut answer))
        .await
        .ok()?
        .ok()?;
    answer.starts_with(b"HTTP/1.1 200").then_some(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crowd_of_half_sent_heads_beyond_the_file_limit_does_not_lock_new_clients_out() {
    let server = limited_server();
    assert!(healthz(&server.address).await.is_some(), "serving at first");
    let mut crowd = Vec::new();
    for _ in 0..400 {
        if let Ok(mut stream) = TcpStream::connect(&server.address).await {
            let _ = stream.write_all(b"GET /healthz HTTP/1.1\r\nho").await;
            crowd.push(stream);
        }
    }
    let crowded = Instant::now();
    // Once the crowd's heads pass the header-read timeout (2 s) their places are free.
    eventually(
        Duration::from_secs(5),
        "/healthz on a new connection",
        || healthz(&server.address),
    )
    .await;
    assert!(
        crowded.elapsed() < Duration::from_secs(5),
        "answered {:?} after the crowd arrived",
        crowded.elapsed()
    );
    drop(crowd);
    assert!(healthz(&server.address).await.is_some());
}
