//! The `tactician` binary: parses the command line, sets up logging and dispatches.

use clap::Parser;
use tactician::cli::{Cli, Command, healthcheck, reproduce};
use tactician::config::{LogFormat, ServeArgs};
use tokio_util::sync::CancellationToken;
use tracing_subscriber::EnvFilter;

/// mimalloc instead of the system allocator: under load glibc's malloc/free is a visible share
/// of the decision path's CPU in a profile, mostly per-request buffers freed on another
/// thread.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

type Error = Box<dyn std::error::Error>;

fn init_logging(format: LogFormat) {
    let filter =
        EnvFilter::try_from_env("TACTICIAN_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn runtime() -> Result<tokio::runtime::Runtime, Error> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

/// Cancels `token` on Ctrl-C or SIGTERM.
async fn shutdown_on_signal(token: CancellationToken) {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "cannot listen for SIGTERM");
                    let _ = ctrl_c.await;
                    token.cancel();
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
    tracing::info!("shutting down");
    token.cancel();
}

/// A write over the file-size limit raises SIGXFSZ, which would kill the process; with a
/// handler installed the write fails with EFBIG instead, SQLite rolls back and the request
/// is answered 503.
fn survive_file_size_limit() {
    #[cfg(unix)]
    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::from_raw(25)) {
        Ok(mut signals) => {
            tokio::spawn(async move {
                while signals.recv().await.is_some() {
                    tracing::warn!("a write exceeded the file size limit (SIGXFSZ)");
                }
            });
        }
        Err(e) => tracing::warn!(error = %e, "cannot handle SIGXFSZ"),
    }
}

async fn serve(args: ServeArgs) -> Result<(), Error> {
    survive_file_size_limit();
    let listener = tokio::net::TcpListener::bind(args.listen).await?;
    let shutdown = CancellationToken::new();
    tokio::spawn(shutdown_on_signal(shutdown.clone()));
    tactician::app::run(args, listener, shutdown).await?;
    Ok(())
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result: Result<(), Error> = match cli.command {
        Command::Serve(args) => {
            init_logging(args.log_format);
            runtime().and_then(|rt| rt.block_on(serve(*args)))
        }
        Command::Migrate(args) => runtime().and_then(|rt| {
            rt.block_on(async {
                let engine = tactician::store::open::migrate(&args.db.database_url).await?;
                println!(
                    "migrated {} ({engine})",
                    tactician::store::open::redacted(&args.db.database_url)
                );
                Ok(())
            })
        }),
        Command::Healthcheck(args) => runtime().and_then(|rt| rt.block_on(healthcheck(&args))),
        Command::Reproduce(args) => reproduce(&args),
        Command::Token(command) => {
            runtime().and_then(|rt| rt.block_on(tactician::cli::token(&command)))
        }
        Command::Backup(args) => {
            runtime().and_then(|rt| rt.block_on(tactician::cli::backup(&args)))
        }
        Command::Openapi => {
            print!("{}", tactician::http::openapi_json());
            Ok(())
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The causes too: "database unavailable while connecting" alone does not say
            // that the server's certificate was refused.
            eprintln!("tactician: {}", tactician::store::error::chain_of(&*e));
            std::process::ExitCode::FAILURE
        }
    }
}
