//! Why COPS-CG's realised entropy drop falls short of the one its dual plans.
//!
//! In every COPS-CG run on Pocman the entropy bound is active (omega > 0) in every early
//! iteration, so the dual's policy q loses exactly kappa of entropy; the network after the
//! update loses a quarter of that or less. This takes one COPS-CG step apart on real batches
//! along a run and measures each piece's effect on the batch: the entropy lost
//! (`H(pi_old) - H(.)`, mean over the batch's states) and `KL(. || pi_old)`:
//! * `q`: the dual's closed form `q ~ pi_old^(eta/(eta+omega)) exp(Ftilde / (eta+omega))`;
//! * `shrink`: theta scaled by `eta / (eta + omega)` alone;
//! * `theta`: theta's closed form `(eta theta + w_theta) / (eta + omega)`, beta kept;
//! * `beta`: beta's step alone (`w_beta / eta`, or `w_beta / eta_min` where the config's
//!   `eta_floor` floors or caps it), theta kept;
//! * `step`: both (the `beta` line search's candidate at s = 1);
//! * `linear`: the step's first-order logits `z_old + J (Theta_step - Theta_old)`.
//!
//! `cargo run --release -p launcher --example cops_step_anatomy -- [env] [iterations]
//! [every] [baseline]` (defaults: pocman, 300, 50, linear: Figure 3.7's; Table 3.1's is
//! `none`); the run itself is COPS-CG with that baseline, seed 1, with the env's config (its
//! eta floor too). The pieces are measured with centred returns as the advantages, the run's
//! own update is the learner's.

use launcher::config::{Overrides, compose};
use launcher::run::InProcessRun;
use learner::Algo;
use learner::batch::{IterationBatch, center};
use learner::config::EtaFloor;
use learner::dual::Dual;
use learner::natural::{
    dot, entropy, fisher_vector_product, kl, natural_direction, safe_ln, score_gradient,
};
use protocol::network::{Network, softmax};

/// Mean entropy lost and mean `KL(new || old)` of per-state distributions `new` (`N x A`).
fn against_old(old: &[f64], new: &[f64], a: usize) -> (f64, f64) {
    let n = (old.len() / a) as f64;
    let (mut dh, mut d) = (0.0, 0.0);
    for (p, q) in old.chunks_exact(a).zip(new.chunks_exact(a)) {
        dh += entropy(p) - entropy(q);
        d += kl(q, p);
    }
    (dh / n, d / n)
}

fn probs_at(net: &Network, params: &[f64], inputs: &[f32]) -> Vec<f64> {
    net.forward(params, inputs).probs().to_vec()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let env = args.first().map_or("pocman", String::as_str);
    let iterations: u64 = args.get(1).map_or(Ok(300), |s| s.parse())?;
    let every: u64 = args.get(2).map_or(Ok(50), |s| s.parse())?;
    let baseline = args.get(3).map_or("linear", String::as_str);
    let config = compose(&Overrides {
        env: Some(env.into()),
        algo: Some(Algo::CopsCg),
        iterations: Some(iterations),
        seed: Some(1),
        sets: vec![format!("algorithm.baseline={baseline:?}")],
        ..Overrides::default()
    })?;
    let mut run = InProcessRun::start(&config, 1)?;
    println!("{env}: entropy lost and KL(. || pi_old) of each piece of one COPS-CG step");
    for it in 0..iterations {
        let batches = run.collect()?;
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        if it % every == 0 {
            let learner = run.learner();
            let (net, params, cfg) = (learner.network(), learner.params(), learner.config());
            let batch = IterationBatch::assemble(&views, None);
            let mut adv = batch.discounted_returns(&batch.rewards, learner.spec().discount);
            center(&mut adv);
            let a = net.n_actions();
            let mut fwd = net.forward(params, &batch.inputs);
            let g = score_gradient(&mut fwd, &batch.actions, &adv);
            let w = natural_direction(&mut fwd, &g, cfg.cg_damping, cfg.cg_iters).x;
            let mut ftilde = vec![0.0; fwd.len() * a];
            fwd.jvp(&w, &mut ftilde);
            let old = fwd.probs().to_vec();
            for (u, p) in ftilde.chunks_exact_mut(a).zip(old.chunks_exact(a)) {
                let mean: f64 = u.iter().zip(p).map(|(u, p)| u * p).sum();
                u.iter_mut().for_each(|v| *v -= mean);
            }
            let log_old: Vec<f64> = old.iter().map(|&p| safe_ln(p)).collect();
            let h_old = old.chunks_exact(a).map(entropy).sum::<f64>() / batch.actions.len() as f64;
            let dual = Dual::new(
                &log_old,
                &ftilde,
                a,
                h_old,
                cfg.kl_bound,
                cfg.entropy_loss_bound,
            );
            let mut sol = dual.solve((1.0, 0.0));
            let w_fisher_w = dot(&w, &fisher_vector_product(&mut fwd, &w, cfg.cg_damping));
            let eta_min = (w_fisher_w / (2.0 * cfg.kl_bound)).sqrt();
            let floored = sol.eta < eta_min && cfg.eta_floor != EtaFloor::None;
            // The beta step's scale as the learner's floors set it (`q` is not covered).
            let mut beta_scale = 1.0 / sol.eta;
            match cfg.eta_floor {
                EtaFloor::Trpo if floored => {
                    sol = dual.solve_omega(eta_min, sol.omega);
                    beta_scale = 1.0 / eta_min;
                }
                EtaFloor::Cap if floored => beta_scale = 1.0 / eta_min,
                _ => {}
            }
            let (eta, omega) = (sol.eta, sol.omega);
            let theta = net.theta_range();

            let mut q = vec![0.0; old.len()];
            let mut z = vec![0.0; a];
            for i in 0..batch.actions.len() {
                for k in 0..a {
                    z[k] = (eta * log_old[i * a + k] + ftilde[i * a + k]) / (eta + omega);
                }
                softmax(&z, &mut q[i * a..(i + 1) * a]);
            }
            let piece = |theta_rule: &dyn Fn(f64, f64) -> f64, beta: bool| {
                let mut p = params.to_vec();
                for j in theta.clone() {
                    p[j] = theta_rule(params[j], w[j]);
                }
                if beta {
                    for j in 0..theta.start {
                        p[j] += w[j] * beta_scale;
                    }
                }
                p
            };
            let shrink = piece(&|t, _| eta * t / (eta + omega), false);
            let closed = piece(&|t, wt| (eta * t + wt) / (eta + omega), false);
            let beta = piece(&|t, _| t, true);
            let step = piece(&|t, wt| (eta * t + wt) / (eta + omega), true);
            // First order: z_old + J (step - old), per state.
            let delta: Vec<f64> = step.iter().zip(params).map(|(s, p)| s - p).collect();
            let mut dz = vec![0.0; old.len()];
            fwd.jvp(&delta, &mut dz);
            let mut linear = vec![0.0; old.len()];
            for i in 0..batch.actions.len() {
                for k in 0..a {
                    z[k] = log_old[i * a + k] + dz[i * a + k];
                }
                softmax(&z, &mut linear[i * a..(i + 1) * a]);
            }
            println!(
                "it {it:4}  H {h_old:.3}  eta {eta:.3} omega {omega:.3} (shrink {:.3}, beta step \
                 w_beta x {beta_scale:.3}, floored {floored})",
                eta / (eta + omega)
            );
            for (name, new) in [
                ("q", q),
                ("shrink", probs_at(net, &shrink, &batch.inputs)),
                ("theta", probs_at(net, &closed, &batch.inputs)),
                ("beta", probs_at(net, &beta, &batch.inputs)),
                ("step", probs_at(net, &step, &batch.inputs)),
                ("linear", linear),
            ] {
                let (dh, d) = against_old(&old, &new, a);
                println!("    {name:7} entropy lost {dh:+.5}  KL {d:.5}");
            }
        }
        run.learner_mut().step(&views);
    }
    Ok(run.finish()?)
}
