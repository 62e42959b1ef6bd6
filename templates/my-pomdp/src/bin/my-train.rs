//! Trains COPS on the T-maze in one process (actor threads and the learner, no shared
//! memory), writes a run directory like the launcher's, and evaluates the final policy on
//! fresh episodes, sampled and greedy:
//!
//! ```sh
//! cargo run --release --bin my-train -- --iterations 150 --run-dir runs/tmaze
//! ```

use std::path::PathBuf;

use actor::Env;
use actor::rollout::{ActionChoice, MeanStderr, run_network_episodes};
use clap::Parser;
use launcher::config::{Overrides, compose_for};
use launcher::run::{create_run_dir, train_env_in_process};

#[derive(Parser)]
#[command(about = "COPS on the T-maze, in one process.")]
struct Cli {
    #[arg(long, default_value_t = 150)]
    iterations: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value = "runs/tmaze")]
    run_dir: PathBuf,
    /// The config (the launcher's format) [default: my-pomdp.toml beside Cargo.toml].
    #[arg(long)]
    config: Option<PathBuf>,
    /// Overrides a config key, e.g. `--set exploration.model="none"` (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let env = my_pomdp::TMaze::new();
    let config_file = cli
        .config
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("my-pomdp.toml"));
    let overrides = Overrides {
        iterations: Some(cli.iterations),
        seed: Some(cli.seed),
        sets: cli.sets,
        ..Overrides::default()
    }
    .with_config_file(&config_file)?;
    let config = compose_for(&overrides, env.spec())?;
    create_run_dir(&cli.run_dir, &config)?;
    let threads = std::thread::available_parallelism().map_or(2, usize::from);
    let rows = train_env_in_process(env.clone(), &config, &cli.run_dir, threads, |row, _| {
        println!(
            "iteration {:3}  return {:7.3}  entropy {:.3}",
            row.iteration, row.return_mean, row.entropy
        );
    })?;
    let last = rows.last().expect("at least one iteration");
    println!("metrics and checkpoints in {}", cli.run_dir.display());

    // The final policy on fresh episodes (seeds no training slot used).
    let (network, policy) = launcher::eval::policy_for(&cli.run_dir, env.spec())?;
    for choice in [ActionChoice::Sample, ActionChoice::Greedy] {
        let episodes = run_network_episodes(&env, &network, &policy.params, 2000, 0xe7a1, choice);
        let r = MeanStderr::of(episodes.iter().map(|e| e.undiscounted_return));
        println!(
            "after {} iterations, {:?}: return {:.3} +- {:.3} over {} episodes",
            last.iteration + 1,
            choice,
            r.mean,
            r.stderr,
            episodes.len()
        );
    }
    Ok(())
}
