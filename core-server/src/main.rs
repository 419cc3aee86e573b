//! `xface-core`: parses flags and runs the daemon (see the library for everything else).

use anyhow::Context;
use clap::Parser;
use xface_core::Application;
use xface_core::settings::Cli;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!(
                "xface-core: {}",
                xface_protocol::errors::one_line(e.as_ref())
            );
            std::process::ExitCode::FAILURE
        }
    }
}

#[tokio::main]
async fn run() -> anyhow::Result<()> {
    let settings = Cli::parse().settings().context("bad settings")?;
    xface_core::init_tracing(settings.log_json);
    let app = Application::build(settings)
        .await
        .context("cannot start the core")?;
    tracing::info!(addr = %app.addr(), https = app.tls(), "xface-core listening");
    app.run_until(xface_core::shutdown_signal())
        .await
        .context("core failed")?;
    Ok(())
}
