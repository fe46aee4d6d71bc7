//! Only `serve` and `migrate` create or migrate a database: `backup` and `token` refuse a
//! missing file, or one whose migrations are not the binary's, and leave nothing behind.

use std::process::{Command, Output};

use crate::helpers::run_sql;

fn tactician(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tactician"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn backup_and_token_refuse_a_missing_database_and_create_none() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("typo.db");
    let url = format!("sqlite://{}", db.display());
    let copy = dir.path().join("copy.db");
    let runs = [
        tactician(&["backup", copy.to_str().unwrap(), "--database-url", &url]),
        tactician(&["token", "list", "--database-url", &url]),
        tactician(&["token", "create", "--role", "admin", "--database-url", &url]),
    ];
    for out in runs {
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("no database at"), "{stderr}");
    }
    assert!(!db.exists() && !copy.exists(), "nothing was created");
}

#[tokio::test]
async fn backup_and_token_refuse_a_database_of_other_migrations() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.db");
    let url = format!("sqlite://{}", db.display());
    assert!(
        tactician(&["migrate", "--database-url", &url])
            .status
            .success()
    );
    assert!(
        tactician(&["token", "list", "--database-url", &url])
            .status
            .success()
    );
    // A migration this binary does not have, as a newer binary would leave.
    run_sql(
        &db,
        "INSERT INTO _sqlx_migrations (version, description, success, checksum, execution_time)
         VALUES (9999, 'future', 1, x'00', 0)",
    )
    .await;
    for out in [
        tactician(&["token", "list", "--database-url", &url]),
        tactician(&[
            "backup",
            dir.path().join("c.db").to_str().unwrap(),
            "--database-url",
            &url,
        ]),
    ] {
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("9999") && stderr.contains("tactician migrate"),
            "{stderr}"
        );
    }
}
