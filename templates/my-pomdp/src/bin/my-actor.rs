//! The T-maze served to a COPS learner as an actor process. The launcher starts it:
//!
//! ```sh
//! launcher --actors 2 --actor-cmd target/release/my-actor --config my-pomdp.toml
//! launcher eval RUN_DIR            # evaluates the run's policy with this same binary
//! ```
//!
//! It is called with `--run-id ID --actor-id N --config FILE` (the config is the run's; this
//! env needs nothing from it).

use std::process::ExitCode;

use actor::serve::{ServeOptions, serve};
use clap::Parser;

#[derive(Parser)]
#[command(about = "The T-maze served to a COPS learner.")]
struct Cli {
    #[arg(long)]
    run_id: String,
    #[arg(long)]
    actor_id: u32,
    /// The run's config (unused: the T-maze has no options).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
}

fn main() -> ExitCode {
    protocol::transport::iceoryx::quiet_logs();
    let cli = Cli::parse();
    match serve(
        my_pomdp::TMaze::new(),
        &cli.run_id,
        cli.actor_id,
        ServeOptions::default(),
    ) {
        Ok(report) => {
            eprintln!(
                "t-maze actor {}: {} slots, {} steps",
                cli.actor_id, report.slots, report.steps
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
