//! Integration tests: they run the real `findernet`, `findernet-sim`, `findernet-agent` and
//! `findernet-broker` executables.
//!
//! The executables must be built first (`cargo build --workspace --bins`, which `.ci/run`
//! does); the tests look for them beside the test binary's target folder, and refuse one
//! that is older than a source file it is built from (a stale build).

mod bev_cli;
mod cli_scan;
mod ledger;
mod model_cli;
mod service;
mod settings;
mod shards;
mod sim_cli;
mod soak;
mod util;
mod zenoh;
