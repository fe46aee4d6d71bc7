//! The dashboard's settings (`/ui`, see the README's Dashboard section).

use clap::Args;

/// How dashboard sessions are kept.
#[derive(Debug, Clone, Args)]
pub struct DashboardArgs {
    /// Set the dashboard's session cookie without `Secure`, so that browsers send it over
    /// plain HTTP: only for a deployment that is not behind HTTPS.
    #[arg(long, env = "TACTICIAN_UI_INSECURE_COOKIE")]
    pub ui_insecure_cookie: bool,
    /// How long a dashboard session lasts after signing in, s.
    #[arg(long, env = "TACTICIAN_UI_SESSION_SECS", default_value_t = 28_800,
        value_parser = clap::value_parser!(u64).range(60..=2_592_000))]
    pub ui_session_secs: u64,
}
