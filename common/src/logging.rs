//! Logging set-up shared by the executables.

/// Log to stderr with `tracing`, at `RUST_LOG` if set, else at `default` (`info`, `warn`).
pub fn init(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}
