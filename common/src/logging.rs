//! Logging set-up shared by the executables.

/// Log to stderr with `tracing`, at `RUST_LOG` if set, else at `default` (`info`, `warn`),
/// with the pose-graph solver's per-iteration table (factrs logs it at info) only at `debug`.
pub fn init(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| format!("{default},factrs=warn").into());
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}
