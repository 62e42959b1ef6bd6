//! A user-defined environment served as an actor: the classic Tiger POMDP (Kaelbling,
//! Littman & Cassandra 1998), written against the `actor` library's public API only.
//!
//! ```sh
//! cargo build --release --example custom_actor
//! target/release/launcher --actors 2 --actor-cmd target/release/examples/custom_actor \
//!     --config tests/tiger.toml
//! ```
//!
//! The launcher calls it with `--run-id ID --actor-id N --config FILE`.

use cops::actor::env::{Env, EnvRng, EpisodeClock, Step, Symbol};
use cops::actor::serve::{ServeOptions, serve};
use cops::protocol::{Chance, Draw, EnvSpec, SymbolSpec};

const LISTEN: usize = 0;
const HISTORY: usize = 4;
/// One history row: heard left, heard right, then the one-hot of the action that led to it.
const ROW: usize = 2 + 3;

/// A tiger behind one of two doors; listening tells where, right 85 % of the time.
#[derive(Clone)]
struct Tiger {
    spec: EnvSpec,
    tiger_left: bool,
    /// Newest first: (heard_left, heard_right, action).
    rows: Vec<(f32, f32, Option<usize>)>,
    clock: EpisodeClock,
    accuracy: Chance,
}

impl Tiger {
    fn new() -> Self {
        let spec = EnvSpec {
            id: "custom:tiger".into(),
            input_dim: HISTORY * ROW,
            n_actions: 3,
            discount: 0.95,
            horizon: Some(20),
            reward_scale: 1.0,
            // Options that change the dynamics but not the shapes above (a tunable
            // accuracy, say) belong here as `key=value` text: they enter the spec hash.
            options: String::new(),
            // Three observations (heard left, heard right, a door opened), each shown with
            // the action that led to it, the last HISTORY of them: what the exploration
            // bonus counts (`[exploration]`).
            symbols: SymbolSpec {
                observations: 3,
                visible: 0,
                window: HISTORY as u32,
                actions_shown: true,
            },
        };
        Self {
            clock: EpisodeClock::new(spec.horizon),
            spec,
            tiger_left: false,
            rows: Vec::new(),
            accuracy: Chance::new(0.85),
        }
    }
}

impl Env for Tiger {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, rng: &mut EnvRng) {
        self.tiger_left = rng.below(2) == 0;
        self.rows.clear();
        self.clock.restart();
    }

    fn step(&mut self, action: usize, rng: &mut EnvRng) -> Step {
        let (reward, terminated, heard) = if action == LISTEN {
            let right = rng.chance(self.accuracy);
            let heard_left = self.tiger_left == right;
            (
                -1.0,
                false,
                if heard_left { (1.0, 0.0) } else { (0.0, 1.0) },
            )
        } else {
            let opened_left = action == 1;
            let reward = if opened_left == self.tiger_left {
                -100.0
            } else {
                10.0
            };
            (reward, true, (0.0, 0.0))
        };
        self.rows.insert(0, (heard.0, heard.1, Some(action)));
        self.rows.truncate(HISTORY);
        Step {
            reward,
            terminated,
            truncated: self.clock.tick(terminated),
        }
    }

    fn symbol(&self) -> Symbol {
        match self.rows.first() {
            // Nothing is heard before the first listen.
            None => Symbol::NONE,
            Some(&(left, right, _)) => Symbol::observation(match (left > 0.0, right > 0.0) {
                (true, _) => 0,
                (_, true) => 1,
                _ => 2,
            }),
        }
    }

    fn write_input(&self, input: &mut [f32]) {
        input.fill(0.0);
        for (row, &(left, right, action)) in input.chunks_exact_mut(ROW).zip(&self.rows) {
            row[0] = left;
            row[1] = right;
            if let Some(a) = action {
                row[2 + a] = 1.0;
            }
        }
    }
}

fn main() -> std::process::ExitCode {
    cops::protocol::transport::iceoryx::quiet_logs();
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let (Some(run_id), Some(actor_id)) = (value("--run-id"), value("--actor-id")) else {
        eprintln!("usage: custom_actor --run-id ID --actor-id N [--config FILE]");
        return std::process::ExitCode::from(2);
    };
    let Ok(actor_id) = actor_id.parse::<u32>() else {
        eprintln!("error: --actor-id `{actor_id}` is not a number");
        return std::process::ExitCode::from(2);
    };
    match serve(Tiger::new(), &run_id, actor_id, ServeOptions::default()) {
        Ok(report) => {
            eprintln!(
                "tiger actor {actor_id}: {} slots, {} steps",
                report.slots, report.steps
            );
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
