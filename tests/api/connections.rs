//! A request refused before its body is read says `Connection: close`, so a client that
//! reuses kept-alive connections does not send its next request into a closed one.

use std::time::Duration;

use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::helpers::{create_token, spawn_app, spawn_app_with};

/// Sends `head` and `body` (after `delay` when given) on a new connection and returns the
/// answer's head, lower-cased.
async fn answer_head(
    address: std::net::SocketAddr,
    head: &str,
    body: &[u8],
    delay: Option<Duration>,
) -> String {
    let mut stream = TcpStream::connect(address).await.unwrap();
    match delay {
        None => {
            let mut all = head.as_bytes().to_vec();
            all.extend_from_slice(body);
            stream.write_all(&all).await.unwrap();
        }
        Some(delay) => {
            stream.write_all(head.as_bytes()).await.unwrap();
            tokio::time::sleep(delay).await;
            // The server may have answered and closed already.
            let _ = stream.write_all(body).await;
        }
    }
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while !got.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf))
            .await
            .expect("an answer within 5 s")
            .unwrap();
        assert!(n > 0, "the connection closed without an answer");
        got.extend_from_slice(&buf[..n]);
    }
    String::from_utf8_lossy(&got).to_lowercase()
}

fn request(path: &str, content_type: &str, auth: Option<&str>, len: usize) -> String {
    let auth = auth.map_or(String::new(), |t| format!("authorization: Bearer {t}\r\n"));
    format!(
        "POST {path} HTTP/1.1\r\nhost: t\r\ncontent-type: {content_type}\r\n{auth}content-length: {len}\r\n\r\n"
    )
}

#[tokio::test]
async fn every_refusal_before_the_body_is_read_says_connection_close() {
    let open = spawn_app().await;
    let slow = spawn_app_with(|a| a.request_timeout_secs = 1).await;
    let closed = spawn_app().await;
    let (_, fleet) = create_token(&closed, None, json!({"role": "fleet"})).await;
    let limited = spawn_app_with(|a| a.rate_limit_per_second = 1).await;
    let (_, tight) = create_token(&limited, None, json!({"role": "admin"})).await;
    tokio::time::sleep(Duration::from_millis(800)).await;

    let small = br#"{"reward": 1}"#.to_vec();
    let large = vec![b' '; 30 * 1024];
    let over = vec![b' '; 65 * 1024];
    let json = "application/json";
    let cases: Vec<(&str, std::net::SocketAddr, String, &Vec<u8>)> = vec![
        (
            "401",
            closed.address,
            request("/v1/users/u/feedback", json, None, small.len()),
            &small,
        ),
        (
            "403",
            closed.address,
            request("/v1/users/u/feedback", json, Some(&fleet), large.len()),
            &large,
        ),
        (
            "413",
            open.address,
            request("/v1/users/u/feedback", json, None, over.len()),
            &over,
        ),
        (
            "415",
            open.address,
            request("/v1/users/u/feedback", "text/plain", None, large.len()),
            &large,
        ),
    ];
    for (status, address, head, body) in &cases {
        for delay in [None, Some(Duration::from_millis(50))] {
            let answer = answer_head(*address, head, body, delay).await;
            assert!(
                answer.starts_with(&format!("http/1.1 {status}")),
                "{status}: {answer}"
            );
            assert!(
                answer.contains("connection: close"),
                "{status} {delay:?}: {answer}"
            );
        }
    }
    // 503: a body that trickles in slower than the request timeout is cut like a slow
    // handler, and the connection with it.
    let trickle = answer_head(
        slow.address,
        &request("/v1/users/u/feedback", json, None, 100),
        b"{",
        None,
    )
    .await;
    assert!(trickle.starts_with("http/1.1 503"), "{trickle}");
    assert!(trickle.contains("connection: close"), "{trickle}");

    // 429: the first request takes the token's only place this second.
    let head = request("/v1/users/u/feedback", json, Some(&tight), large.len());
    let mut answers = Vec::new();
    for _ in 0..3 {
        answers.push(answer_head(limited.address, &head, &large, None).await);
    }
    let limited_answer = answers
        .iter()
        .find(|a| a.starts_with("http/1.1 429"))
        .expect("one of three was over the limit");
    assert!(
        limited_answer.contains("connection: close"),
        "{limited_answer}"
    );

    // An answered request keeps its connection.
    let ok = answer_head(
        open.address,
        &request("/v1/users/u/decisions", json, None, 72),
        br#"{"context": {"front_gap_m": 50, "rear_gap_m": 30, "rear_speed_kph": 90}}"#,
        None,
    )
    .await;
    assert!(
        ok.starts_with("http/1.1 200") && !ok.contains("connection: close"),
        "{ok}"
    );
}

/// Reads one answer from `stream`: its head (lower-cased) once the body its
/// `content-length` announces has arrived too.
async fn read_answer(stream: &mut TcpStream) -> Result<String, String> {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        if let Some(end) = got.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&got[..end]).to_lowercase();
            let length: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .and_then(|v| v.trim().parse().ok())
                .unwrap_or(0);
            if got.len() >= end + 4 + length {
                return Ok(head);
            }
        }
        let n = tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf))
            .await
            .map_err(|_| "no answer within 5 s".to_string())?
            .map_err(|e| e.to_string())?;
        if n == 0 {
            return Err("the connection closed".into());
        }
        got.extend_from_slice(&buf[..n]);
    }
}

/// What the header is for: a client that keeps its connection unless told otherwise sends
/// its next request after each kind of refusal, and gets its answer. (An HTTP client
/// library would hide a failure here: it retries a request that met a reset.)
#[tokio::test]
async fn the_next_request_after_each_refusal_is_answered() {
    let open = spawn_app().await;
    let closed = spawn_app().await;
    let (_, fleet) = create_token(&closed, None, json!({"role": "fleet"})).await;
    tokio::time::sleep(Duration::from_millis(800)).await;
    let small = br#"{"reward": 1}"#.to_vec();
    let large = vec![b' '; 30 * 1024];
    let over = vec![b' '; 65 * 1024];
    let json = "application/json";
    let feedback = "/v1/users/u/feedback";
    let cases = [
        (
            "401",
            closed.address,
            request(feedback, json, None, small.len()),
            &small,
        ),
        (
            "401",
            closed.address,
            request(feedback, json, None, large.len()),
            &large,
        ),
        (
            "403",
            closed.address,
            request(feedback, json, Some(&fleet), large.len()),
            &large,
        ),
        (
            "413",
            open.address,
            request(feedback, json, None, over.len()),
            &over,
        ),
        (
            "415",
            open.address,
            request(feedback, "text/plain", None, small.len()),
            &small,
        ),
        (
            "415",
            open.address,
            request(feedback, "text/plain", None, large.len()),
            &large,
        ),
    ];
    let next = "GET /healthz HTTP/1.1\r\nhost: t\r\n\r\n";
    for (status, address, head, body) in &cases {
        for delay in [None, Some(Duration::from_millis(50))] {
            let mut stream = TcpStream::connect(address).await.unwrap();
            stream.write_all(head.as_bytes()).await.unwrap();
            if let Some(delay) = delay {
                tokio::time::sleep(delay).await;
            }
            let _ = stream.write_all(body).await;
            let answer = read_answer(&mut stream).await.unwrap();
            assert!(
                answer.starts_with(&format!("http/1.1 {status}")),
                "{answer}"
            );
            if answer.contains("connection: close") {
                stream = TcpStream::connect(address).await.unwrap();
            }
            let followed = match stream.write_all(next.as_bytes()).await {
                Ok(()) => read_answer(&mut stream).await,
                Err(e) => Err(e.to_string()),
            };
            assert!(
                followed
                    .as_ref()
                    .is_ok_and(|a| a.starts_with("http/1.1 200")),
                "after {status} {delay:?}: {followed:?}"
            );
        }
    }
}
