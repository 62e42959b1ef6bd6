//! `launcher trace RUN_DIR`: where a Pocman policy goes (thesis Figure 3.6). The newest
//! checkpoint's stochastic policy plays `episodes` episodes from fresh seeds; every move
//! between neighbouring cells is counted, and the maze is drawn with each move as a line
//! whose width and opacity grow with how often it was taken. `--set env.extra_ghost=true`
//! adds the ghost that blocks the lower-left power pill (Figure 3.6 (b)).

use std::collections::HashMap;
use std::path::Path;

use actor::env::Env;
use actor::pocman::{self, Pocman};
use actor::{AnyEnv, sampler::sample_action};
use plotters::prelude::*;
use protocol::stream_rng;

use crate::config::apply_sets;
use crate::eval::{policy_of, run_config};

const TRACE_STREAM: u64 = 0x7472_6163;

/// A maze cell, (x, y).
pub type Spot = (usize, usize);

/// What a trace found.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    /// Moves between neighbouring cells (unordered pairs) and how often each was made.
    pub moves: HashMap<(Spot, Spot), u32>,
    pub episodes: usize,
    pub return_mean: f64,
}

/// Plays `episodes` episodes of `run_dir`'s policy with `sets` applied to its config.
pub fn trace(run_dir: &Path, episodes: usize, seed: u64, sets: &[String]) -> crate::Result<Trace> {
    let config = apply_sets(&run_config(run_dir)?, sets)?;
    let (env, network, params, _, _) = policy_of(run_dir, &config)?;
    let AnyEnv::Pocman(mut env) = env else {
        crate::fail!(
            "trace draws Pocman mazes; this run's env is `{}`",
            config.env.id
        );
    };
    let (d, a) = (network.input_dim(), network.n_actions());
    let mut scratch = network.row_scratch();
    let (mut input, mut probs) = (vec![0.0f32; d], vec![0.0f64; a]);
    let mut moves = HashMap::new();
    let mut total = 0.0;
    for i in 0..episodes as u64 {
        let mut env_rng = stream_rng(seed, &[TRACE_STREAM, i, 0]);
        let mut policy_rng = stream_rng(seed, &[TRACE_STREAM, i, 1]);
        env.reset(&mut env_rng);
        let mut at = position(&env);
        loop {
            env.write_input(&mut input);
            network.probabilities(&params, &input, &mut scratch, &mut probs);
            let step = env.step(sample_action(&probs, &mut policy_rng), &mut env_rng);
            total += f64::from(step.reward);
            let next = position(&env);
            // Neighbours only: the tunnel's wrap-around is not a line across the maze.
            if at.0.abs_diff(next.0) + at.1.abs_diff(next.1) == 1 {
                *moves.entry((at.min(next), at.max(next))).or_insert(0) += 1;
            }
            at = next;
            if step.terminated || step.truncated {
                break;
            }
        }
    }
    Ok(Trace {
        moves,
        episodes,
        return_mean: total / episodes.max(1) as f64,
    })
}

fn position(env: &Pocman) -> Spot {
    pocman::coords(env.state().pocman)
}

/// Draws the maze and the moves into an SVG.
pub fn draw(trace: &Trace, title: &str, path: &Path) -> Result<(), String> {
    let cell = 30i32;
    let (w, h) = (
        pocman::WIDTH as i32 * cell,
        pocman::HEIGHT as i32 * cell + 30,
    );
    let root = SVGBackend::new(path, (w as u32, h as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let e = |r: Result<(), DrawingAreaErrorKind<std::io::Error>>| r.map_err(|e| e.to_string());
    // y grows upwards in the maze's coordinates: row 0 at the bottom.
    let centre = |x: usize, y: usize| {
        (
            x as i32 * cell + cell / 2,
            30 + (pocman::HEIGHT as i32 - 1 - y as i32) * cell + cell / 2,
        )
    };
    e(root.draw(&Text::new(title.to_string(), (8, 8), ("sans-serif", 16))))?;
    for y in 0..pocman::HEIGHT {
        for x in 0..pocman::WIDTH {
            let (cx, cy) = centre(x, y);
            let (x0, y0) = (cx - cell / 2, cy - cell / 2);
            if !Pocman::passable(x, y) {
                e(root.draw(&Rectangle::new(
                    [(x0, y0), (x0 + cell, y0 + cell)],
                    RGBColor(60, 60, 60).filled(),
                )))?;
                continue;
            }
            let (seed, power) = Pocman::seed_and_power(x, y);
            if power {
                e(root.draw(&Circle::new((cx, cy), 7, RGBColor(40, 90, 230).filled())))?;
            } else if seed {
                e(root.draw(&Circle::new((cx, cy), 2, RGBColor(200, 170, 0).filled())))?;
            }
        }
    }
    let most = trace.moves.values().copied().max().unwrap_or(1) as f64;
    let mut moves: Vec<_> = trace.moves.iter().collect();
    moves.sort();
    for (&(from, to), &count) in moves {
        let share = count as f64 / most;
        let style = RGBColor(20, 60, 200)
            .mix(0.15 + 0.85 * share)
            .stroke_width((1.0 + 9.0 * share).round() as u32);
        e(root.draw(&PathElement::new(
            vec![centre(from.0, from.1), centre(to.0, to.1)],
            style,
        )))?;
    }
    let home = centre(pocman::POCMAN_HOME.0, pocman::POCMAN_HOME.1);
    e(root.draw(&Circle::new(home, 6, RED.filled())))?;
    root.present().map_err(|e| e.to_string())
}
