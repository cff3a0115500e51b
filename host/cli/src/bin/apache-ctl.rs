//! `apache-ctl`: the mission planner's client of the head daemon (see [`apache_host::ctl`]).

use std::process::ExitCode;

use apache_host::ctl::{self, Cli, ErrorJson};

fn main() -> ExitCode {
    let cli: Cli = apache_host::args::parse("apache-ctl");
    apache_host::init_tracing("warn");
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("apache-ctl: cannot start the runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let json = cli.json;
    match rt.block_on(ctl::run(cli)) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            let err = ErrorJson::new(&e);
            eprintln!("apache-ctl: {}", err.error);
            // Scripts get the failure on stdout too, as the one JSON object.
            if json && ctl::print_json(&err).is_err() {
                eprintln!("apache-ctl: cannot print the error as JSON");
            }
            ExitCode::from(err.exit_code)
        }
    }
}
