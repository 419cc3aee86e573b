//! `xface-core`: parses flags and runs the daemon, or with `init` provisions a mission (see
//! the library for everything else).

use anyhow::Context;
use clap::Parser;
use xface_core::Application;
use xface_core::settings::Cli;

fn main() -> std::process::ExitCode {
    // `init` is a separate command line of its own (`xface_core::security::provision`); the daemon's
    // flags take no positional argument, so a first argument `init` cannot mean anything else.
    let result = if std::env::args_os().nth(1).is_some_and(|a| a == "init") {
        init()
    } else {
        run()
    };
    match result {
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

fn init() -> anyhow::Result<()> {
    let cli = xface_core::security::provision::InitCli::parse_from(std::env::args_os().skip(1));
    let summary = cli.run().context("init")?;
    print!("{summary}");
    Ok(())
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
