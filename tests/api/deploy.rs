//! `deploy/compose.yaml` against the binary: no Docker engine runs here, so each Tactician
//! service's command and environment are checked against what `tactician serve` accepts, and
//! each is started with them (on a SQLite file and a loopback port instead of the compose
//! network's PostgreSQL and address).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

/// A service of the compose file that runs the Tactician image.
#[derive(Debug)]
struct Service {
    name: String,
    command: Vec<String>,
    environment: Vec<(String, String)>,
}

const COMPOSE: &str = include_str!("../../deploy/compose.yaml");
const NGINX: &str = include_str!("../../deploy/nginx.conf");

/// The services built from this repository (`build: ..`), read from the file's plain shape:
/// two-space service names, four-space keys, six-space environment entries.
fn tactician_services() -> Vec<Service> {
    // Each service as read so far, and whether it is built from here.
    let mut read: Vec<(Service, bool)> = Vec::new();
    let (mut in_services, mut in_environment) = (false, false);
    for line in COMPOSE.lines() {
        let text = line.trim();
        if text.starts_with('#') || text.is_empty() {
            continue;
        }
        match line.len() - line.trim_start().len() {
            0 => in_services = text == "services:",
            2 if in_services => {
                let service = Service {
                    name: text.trim_end_matches(':').to_string(),
                    command: Vec::new(),
                    environment: Vec::new(),
                };
                read.push((service, false));
                in_environment = false;
            }
            4 if in_services => {
                let (service, built) = read.last_mut().unwrap();
                in_environment = text == "environment:";
                *built |= text == "build: ..";
                if let Some(list) = text.strip_prefix("command: ") {
                    service.command = serde_json::from_str(list).unwrap();
                }
            }
            6 if in_services && in_environment => {
                let (key, value) = text.split_once(": ").unwrap();
                let entry = (key.to_string(), value.trim_matches('"').to_string());
                read.last_mut().unwrap().0.environment.push(entry);
            }
            _ => {}
        }
    }
    read.into_iter()
        .filter(|(_, built)| *built)
        .map(|(s, _)| s)
        .collect()
}

/// What `tactician serve --help` lists: its flags and their variables.
fn serve_help() -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args(["serve", "--help"])
        .output()
        .unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn every_flag_and_variable_of_the_compose_file_is_one_serve_accepts() {
    let services = tactician_services();
    let names: Vec<&str> = services.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["api1", "api2", "worker"]);
    let help = serve_help();
    for s in &services {
        assert_eq!(s.command[0], "serve", "{s:?}");
        for flag in s.command.iter().filter(|a| a.starts_with("--")) {
            assert!(
                help.contains(&format!("{flag} ")),
                "{}: unknown flag {flag}",
                s.name
            );
        }
        assert!(!s.environment.is_empty(), "{s:?}");
        for (key, _) in &s.environment {
            // A variable whose value the help hides is listed without `=`.
            assert!(
                help.contains(&format!("[env: {key}=")) || help.contains(&format!("[env: {key}]")),
                "{}: `tactician serve` reads no {key}",
                s.name
            );
        }
        let url = &s
            .environment
            .iter()
            .find(|(k, _)| k == "TACTICIAN_DATABASE_URL")
            .unwrap()
            .1;
        let options: sqlx::postgres::PgConnectOptions = url.parse().unwrap();
        assert_eq!((options.get_host(), options.get_port()), ("db", 5432));
    }
    // nginx spreads over every API replica, at the address each listens on.
    for s in services
        .iter()
        .filter(|s| s.command.contains(&"api".to_string()))
    {
        let listen = &s
            .environment
            .iter()
            .find(|(k, _)| k == "TACTICIAN_LISTEN")
            .unwrap()
            .1;
        let port = listen.rsplit(':').next().unwrap();
        assert!(
            NGINX.contains(&format!("server {}:{port}", s.name)),
            "{} not upstream",
            s.name
        );
    }
}

#[test]
fn each_service_starts_with_its_command_and_environment() {
    let dir = tempfile::tempdir().unwrap();
    for s in tactician_services() {
        let db = dir.path().join(format!("{}.db", s.name));
        let mut command = Command::new(env!("CARGO_BIN_EXE_tactician"));
        command
            .args(&s.command)
            // The compose network's address and database are not here; flags beat variables.
            .args(["--listen", "127.0.0.1:0", "--log-format", "json"])
            .args(["--database-url", &format!("sqlite://{}", db.display())])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for (key, value) in &s.environment {
            // `${VAR:?…}` is compose's: the operator's admin token.
            let value = if value.starts_with("${") {
                "compose-test-admin-token-0123456789"
            } else {
                value
            };
            command.env(key, value);
        }
        let mut child = command.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let mut log = Vec::new();
        let started = loop {
            match rx.recv_timeout(Duration::from_secs(20)) {
                Ok(line) if line.contains("\"listening\"") => break true,
                Ok(line) => log.push(line),
                Err(_) => break false,
            }
        };
        let _ = child.kill();
        let _ = child.wait();
        assert!(started, "{} did not start: {log:#?}", s.name);
    }
}
