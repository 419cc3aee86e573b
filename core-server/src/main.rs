//! `xface-core`: parses flags and runs the daemon, with `init` provisions a mission, with
//! `map import` writes a real area's scenario file (see the library for everything else).

use anyhow::Context;
use clap::Parser;
use xface_core::Application;
use xface_core::settings::Cli;

fn main() -> std::process::ExitCode {
    // `init` is a separate command line of its own (`xface_core::security::provision`); the daemon's
    // flags take no positional argument, so a first argument `init` cannot mean anything else.
    let mut args = std::env::args_os().skip(1);
    let (first, second) = (args.next(), args.next());
    let result = if first.as_ref().is_some_and(|a| a == "init") {
        init()
    } else if first.as_ref().is_some_and(|a| a == "map") {
        if second.as_ref().is_some_and(|a| a == "import") {
            map_import()
        } else {
            Err(anyhow::anyhow!(
                "`xface-core map` takes one command: `import` (see `xface-core map import --help`)"
            ))
        }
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

/// `xface-core map import ...`: a scenario file from an OpenStreetMap extract.
fn map_import() -> anyhow::Result<()> {
    let cli = xface_core::fieldmap::ImportCli::parse_from(
        std::iter::once(std::ffi::OsString::from("xface-core map import"))
            .chain(std::env::args_os().skip(3)),
    );
    let imported = cli.run().context("map import")?;
    if cli.json {
        println!("{}", serde_json::to_string(&imported.summary)?);
    } else {
        print!("{}", imported.summary.text(&cli.out.display().to_string()));
    }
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
