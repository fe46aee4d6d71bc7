//! The command line: `tactician reproduce`, and the service commands.

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

pub use crate::config::ServeArgs;
use crate::learn::hyperparams::Hyperparams;
use crate::learn::selection::SelectionSettings;
use crate::sim::reproduce::{Experiment, render_table, run};

/// Tactician: personalised lane-change initiation, learned from each user's yes/no feedback.
#[derive(Debug, Parser)]
#[command(name = "tactician", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the service (HTTP API and retraining worker) on an embedded SQLite file.
    Serve(Box<ServeArgs>),
    /// Apply the database migrations and exit.
    Migrate(MigrateArgs),
    /// Exit 0 when the service at --url answers /readyz (for container health checks).
    Healthcheck(HealthcheckArgs),
    /// Replay the paper's experiment on simulated subjects and print TABLE III.
    Reproduce(ReproduceArgs),
    /// Manage API tokens in the database (works beside a running server).
    #[command(subcommand)]
    Token(TokenCommand),
    /// Take a consistent online copy of the database (safe while the service runs).
    Backup(BackupArgs),
    /// Print the OpenAPI document.
    Openapi,
}

/// `tactician token …`.
#[derive(Debug, Subcommand)]
pub enum TokenCommand {
    /// Create a token and print its secret once.
    Create {
        /// The token's role.
        #[arg(long, value_enum)]
        role: crate::domain::role::Role,
        /// The user an hmi token is bound to.
        #[arg(long)]
        user: Option<String>,
        /// A label for people (at most 200 characters, no control characters).
        #[arg(long, default_value = "", value_parser = crate::domain::token_name::TokenName::parse)]
        name: crate::domain::token_name::TokenName,
        /// The database.
        #[command(flatten)]
        db: DatabaseArgs,
    },
    /// List tokens (never their secrets).
    List {
        /// The database.
        #[command(flatten)]
        db: DatabaseArgs,
    },
    /// Revoke a token; running servers refuse it within a second.
    Revoke {
        /// The token id.
        id: String,
        /// The database.
        #[command(flatten)]
        db: DatabaseArgs,
    },
}

/// Settings of `backup`.
#[derive(Debug, clap::Args)]
pub struct BackupArgs {
    /// Where to write the copy (must not exist).
    pub path: std::path::PathBuf,
    /// The database.
    #[command(flatten)]
    pub db: DatabaseArgs,
}

/// The database a command works on, beside or without a running server.
#[derive(Debug, clap::Args)]
pub struct DatabaseArgs {
    /// Database URL; the file is created and migrated when missing.
    #[arg(
        long,
        env = "TACTICIAN_DATABASE_URL",
        default_value = "sqlite://tactician.db"
    )]
    pub database_url: String,
}

/// Settings of `migrate`.
#[derive(Debug, clap::Args)]
pub struct MigrateArgs {
    /// The database.
    #[command(flatten)]
    pub db: DatabaseArgs,
}

/// Settings of `healthcheck`.
#[derive(Debug, clap::Args)]
pub struct HealthcheckArgs {
    /// Base URL of the service.
    #[arg(
        long,
        env = "TACTICIAN_HEALTHCHECK_URL",
        default_value = "http://127.0.0.1:8080"
    )]
    pub url: String,
}

/// Output format of `reproduce`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// A plain-text table beside the paper's figures.
    Table,
    /// JSON in the shape `docs/commands.md` gives.
    Json,
}

/// Settings of `reproduce`.
#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Number of seeds to average over.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed_base: u64,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Which protocol: the paper's (its method, then the default settings), a fleet beyond
    /// it, drivers whose tastes change, or learning on the road by each exploration strategy
    /// (the last three use `--seed-base` as their seed).
    #[arg(long, value_enum, default_value_t = Protocol::Paper)]
    pub protocol: Protocol,
    /// `--protocol online` only: the safety envelope's least rear gap for a lane change, m
    /// (0: off), as `serve` takes it.
    #[arg(long, default_value_t = 0.0)]
    pub min_rear_gap_m: f64,
    /// `--protocol online` only: the envelope's least rear time gap, s (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub min_rear_time_gap_s: f64,
}

/// The protocols of `reproduce`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Protocol {
    /// The paper's subjects and protocol.
    Paper,
    /// Fleet-like logging over many drivers and rule families, and the gate study.
    Fleet,
    /// Drivers whose rule changes after 180 events.
    Drift,
    /// Learning on the road: decisions by each exploration strategy, answered and learned
    /// from as they come.
    Online,
}

/// Runs `reproduce`, printing the report to stdout and a progress bar to stderr.
pub fn reproduce(args: &ReproduceArgs) -> Result<(), Box<dyn std::error::Error>> {
    let hyperparams = Hyperparams::default().validate()?;
    let limits = crate::sim::online::Limits {
        min_rear_gap_m: args.min_rear_gap_m,
        min_rear_time_gap_s: args.min_rear_time_gap_s,
    };
    if args.protocol != Protocol::Online && limits != crate::sim::online::Limits::default() {
        return Err(
            "--min-rear-gap-m and --min-rear-time-gap-s apply to --protocol online only".into(),
        );
    }
    let print = |table: String, json: String| match args.format {
        Format::Table => print!("{table}"),
        Format::Json => println!("{json}"),
    };
    match args.protocol {
        Protocol::Paper => {
            let experiment = Experiment::paper(args.seeds, args.seed_base, hyperparams);
            let defaults = Experiment {
                selection: SelectionSettings {
                    population_prior: false,
                    ensemble_members: 0,
                    ..crate::sim::fleet::defaults(hyperparams)
                },
                ..experiment.clone()
            };
            let total = 2 * args.seeds * experiment.subjects.len() as u64;
            let bar = ProgressBar::new(total).with_style(
                ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} subject runs")?
                    .progress_chars("=> "),
            );
            bar.set_message("reproducing");
            let mut report = run(&experiment, &|| bar.inc(1));
            report.default_settings = Some(Box::new(run(&defaults, &|| bar.inc(1))));
            bar.finish_and_clear();
            print(
                render_table(&report),
                serde_json::to_string_pretty(&report)?,
            );
        }
        Protocol::Fleet => {
            let report = crate::sim::fleet::run(args.seed_base, hyperparams);
            print(
                crate::sim::fleet::render(&report),
                serde_json::to_string_pretty(&report)?,
            );
        }
        Protocol::Drift => {
            let settings = crate::sim::fleet::defaults(hyperparams);
            let report = crate::sim::drift::run(args.seed_base, &settings, 200);
            print(
                crate::sim::drift::render(&report),
                serde_json::to_string_pretty(&report)?,
            );
        }
        Protocol::Online => {
            let settings = crate::sim::fleet::defaults(hyperparams);
            let strategies = [
                ("thompson", 0.1),
                ("uniform", 1.0),
                ("epsilon", 0.1),
                ("greedy", 0.0),
            ];
            let report = crate::sim::online::run(
                args.seed_base,
                crate::sim::online::ROUNDS,
                &settings,
                &strategies,
                limits,
            )?;
            print(
                crate::sim::online::render(&report),
                serde_json::to_string_pretty(&report)?,
            );
        }
    }
    Ok(())
}

/// `GET {url}/readyz` over plain HTTP/1.1; `Ok` on a 200 within five seconds.
///
/// Hand-written so the runtime image needs neither curl nor an HTTP client crate.
pub async fn healthcheck(args: &HealthcheckArgs) -> Result<(), Box<dyn std::error::Error>> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let rest = args
        .url
        .strip_prefix("http://")
        .ok_or("healthcheck --url must start with http://")?;
    let host = rest.split('/').next().unwrap_or(rest);
    let check = async {
        let mut stream = tokio::net::TcpStream::connect(host).await?;
        let request = format!("GET /readyz HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        let mut head = [0u8; 12];
        stream.read_exact(&mut head).await?;
        Ok::<_, std::io::Error>(head)
    };
    let head = tokio::time::timeout(std::time::Duration::from_secs(5), check).await??;
    if &head[..9] == b"HTTP/1.1 " && &head[9..12] == b"200" {
        Ok(())
    } else {
        Err(format!(
            "{}/readyz answered {}",
            args.url,
            String::from_utf8_lossy(&head)
        )
        .into())
    }
}

/// Runs `tactician backup`: a consistent online copy of the database at a new path.
pub async fn backup(args: &BackupArgs) -> Result<(), Box<dyn std::error::Error>> {
    if crate::store::open::Engine::of(&args.db.database_url)?
        == crate::store::open::Engine::Postgres
    {
        return Err("tactician backup copies a SQLite file; back up a PostgreSQL database with its own tools: pg_dump (a logical copy, safe while the service runs) or pg_basebackup".into());
    }
    let target = &args.path;
    if target.exists() {
        return Err(format!("backup target {} already exists", target.display()).into());
    }
    let path = target
        .to_str()
        .ok_or_else(|| format!("backup target {} is not UTF-8", target.display()))?;
    crate::store::sqlite::backup(&args.db.database_url, path).await?;
    let size = std::fs::metadata(target)
        .map_err(|e| format!("reading the backup {}: {e}", target.display()))?
        .len();
    println!(
        "backed up {} to {} ({size} bytes)",
        args.db.database_url,
        target.display()
    );
    Ok(())
}

/// Runs a `tactician token` command against the database directly (beside a running server
/// or without one): it opens the existing database, either engine, and changes its tokens
/// through the store, which moves the version every server polls.
pub async fn token(command: &TokenCommand) -> Result<(), Box<dyn std::error::Error>> {
    let db = match command {
        TokenCommand::Create { db, .. }
        | TokenCommand::List { db }
        | TokenCommand::Revoke { db, .. } => db,
    };
    // A binding is checked before the database is touched.
    if let TokenCommand::Create { role, user, .. } = command {
        let user = user
            .as_deref()
            .map(crate::domain::ids::UserId::parse)
            .transpose()?;
        crate::auth::registry::check_binding(*role, user.as_ref())?;
    }
    let (store, writer) = crate::store::open::open_existing(&db.database_url).await?;
    let result = token_on(command, store.as_ref()).await;
    store.close().await;
    drop(store);
    // The writer commits what is queued, then stops.
    let _ = writer.await;
    result
}

async fn token_on(
    command: &TokenCommand,
    store: &dyn crate::store::Store,
) -> Result<(), Box<dyn std::error::Error>> {
    match command {
        TokenCommand::Create {
            role, user, name, ..
        } => {
            let user = user
                .as_deref()
                .map(crate::domain::ids::UserId::parse)
                .transpose()?;
            let issued = crate::auth::token::generate()?;
            let record = store
                .create_token(crate::store::tokens::NewToken {
                    id: issued.id.clone(),
                    name: name.as_str().to_string(),
                    role: *role,
                    user_id: user,
                    secret_hash: issued.hash,
                    created_at: crate::domain::timestamp::Timestamp::now(),
                })
                .await?;
            println!(
                "id:    {}\nrole:  {}\ntoken: {}",
                record.id,
                record.role.as_str(),
                issued.secret
            );
            eprintln!("The token is shown only now; store it safely.");
        }
        TokenCommand::List { .. } => {
            println!(
                "{:<14} {:<10} {:<24} {:<26} {:<26} name",
                "id", "role", "user", "created_at", "revoked_at"
            );
            for t in store.list_tokens().await? {
                println!(
                    "{:<14} {:<10} {:<24} {:<26} {:<26} {}",
                    t.id,
                    t.role.as_str(),
                    t.user_id.as_ref().map_or("-", |u| u.as_str()),
                    t.created_at,
                    t.revoked_at
                        .map_or_else(|| "-".to_string(), |r| r.to_string()),
                    t.name
                );
            }
        }
        TokenCommand::Revoke { id, .. } => {
            if !store.revoke_token(id).await? {
                return Err(format!("no active token has id {id:?}").into());
            }
            println!("revoked {id}");
        }
    }
    Ok(())
}
