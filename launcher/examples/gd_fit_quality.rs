//! How close COPS-GD's Adam fit (thesis Appendix B: batch 32, lr 1e-3, 4710 steps) comes to
//! the natural gradient that COPS-CG computes, on real batches along a COPS-CG run.
//!
//! `cargo run --release -p launcher --example gd_fit_quality -- [env] [iterations]`
//! (defaults: fvrs-5-5-full, 300). At iterations 0, 50, 100, ... it prints, for the Adam
//! fit's `w`, CG's `w` with 10 iterations (what COPS-CG uses) and with 200 (nearly the
//! exact `(F + lambda I)^{-1} g`):
//! * `|w|`, and the cosine of each with the 200-iteration solution, over all parameters
//!   and over the last layer (theta) alone;
//! * the correlation over the batch's (state, action) pairs of the centred compatible
//!   function `Ftilde_w = J w - p . J w`, which is what the dual sees (its scale does not
//!   matter to the dual's q, its shape does);
//! * the fraction of the advantages' variance that `Ftilde_w` at the taken actions
//!   explains, after the best scalar rescaling (R^2 of a one-feature regression);
//! * the RMS of `Ftilde_w` and the dual's (eta, omega) for it, with theta's shrink factor
//!   `eta / (eta + omega)` and the ratio of the dual's eta to TRPO's `eta_min`.

use launcher::config::{Overrides, compose};
use launcher::run::InProcessRun;
use learner::Algo;
use learner::batch::{IterationBatch, center};
use learner::cops_gd::{FitSettings, fit};
use learner::dual::Dual;
use learner::natural::{dot, natural_direction, score_gradient};
use learner::natural::{entropy, fisher_vector_product, safe_ln};
use protocol::network::Forward;
use protocol::stream_rng;

fn cosine(a: &[f64], b: &[f64]) -> f64 {
    dot(a, b) / (dot(a, a).sqrt() * dot(b, b).sqrt()).max(1e-300)
}

/// `Ftilde_w(x_i, a)` for every state and action, `N x A`.
fn compatible(fwd: &mut Forward<'_>, w: &[f64]) -> Vec<f64> {
    let a = fwd.network().n_actions();
    let mut u = vec![0.0; fwd.len() * a];
    fwd.jvp(w, &mut u);
    for (p, ui) in fwd.probs().chunks_exact(a).zip(u.chunks_exact_mut(a)) {
        let mean: f64 = p.iter().zip(ui.iter()).map(|(p, u)| p * u).sum();
        ui.iter_mut().for_each(|x| *x -= mean);
    }
    u
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let (ma, mb) = (
        a.iter().sum::<f64>() / a.len() as f64,
        b.iter().sum::<f64>() / b.len() as f64,
    );
    let da: Vec<f64> = a.iter().map(|x| x - ma).collect();
    let db: Vec<f64> = b.iter().map(|x| x - mb).collect();
    cosine(&da, &db)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let env = args.first().map_or("fvrs-5-5-full", String::as_str);
    let iterations: u64 = args.get(1).map_or(Ok(300), |s| s.parse())?;
    let config = compose(&Overrides {
        env: Some(env.into()),
        algo: Some(Algo::CopsCg),
        iterations: Some(iterations),
        seed: Some(1),
        ..Overrides::default()
    })?;
    let mut run = InProcessRun::start(&config, 1)?;
    println!(
        "{env}: it  |w| gd / cg10 / cg200   cos(.,cg200) gd cg10   theta-only gd cg10   \
         corr(Ftilde) gd cg10   R^2 gd cg10 cg200"
    );
    for it in 0..iterations {
        let batches = run.collect()?;
        let views: Vec<_> = batches.iter().map(|b| b.view()).collect();
        if it % 50 == 0 {
            let learner = run.learner();
            let (net, params) = (learner.network(), learner.params());
            let batch = IterationBatch::assemble(&views, None);
            let returns = batch.discounted_returns(&batch.rewards, learner.spec().discount);
            let mut adv = returns.clone();
            center(&mut adv);
            let mut fwd = net.forward(params, &batch.inputs);
            let g = score_gradient(&mut fwd, &batch.actions, &adv);
            let damping = learner.config().cg_damping;
            let cg10 = natural_direction(&mut fwd, &g, damping, 10).x;
            let cg200 = natural_direction(&mut fwd, &g, damping, 200).x;
            let (gd, _) = fit(
                net,
                params,
                &batch.inputs,
                &batch.actions,
                &adv,
                FitSettings::default(),
                &mut stream_rng(1, &[99, it]),
            );
            let theta = net.theta_range();
            let a = net.n_actions();
            let f: Vec<Vec<f64>> = [&gd, &cg10, &cg200]
                .iter()
                .map(|w| compatible(&mut fwd, w))
                .collect();
            let r2 = |fw: &[f64]| {
                let taken: Vec<f64> = (0..batch.actions.len())
                    .map(|i| fw[i * a + batch.actions[i] as usize])
                    .collect();
                correlation(&taken, &adv).powi(2)
            };
            println!(
                "{it:4}  |w| {:.3} / {:.3} / {:.3}  cos {:.3} {:.3}  theta {:.3} {:.3}  \
                 corr {:.3} {:.3}  R^2 {:.4} {:.4} {:.4}",
                dot(&gd, &gd).sqrt(),
                dot(&cg10, &cg10).sqrt(),
                dot(&cg200, &cg200).sqrt(),
                cosine(&gd, &cg200),
                cosine(&cg10, &cg200),
                cosine(&gd[theta.clone()], &cg200[theta.clone()]),
                cosine(&cg10[theta.clone()], &cg200[theta]),
                correlation(&f[0], &f[2]),
                correlation(&f[1], &f[2]),
                r2(&f[0]),
                r2(&f[1]),
                r2(&f[2]),
            );
            let probs = fwd.probs().to_vec();
            let log_old: Vec<f64> = probs.iter().map(|&p| safe_ln(p)).collect();
            let h_old =
                probs.chunks_exact(a).map(entropy).sum::<f64>() / batch.actions.len() as f64;
            let cfg = learner.config();
            for (name, w, fw) in [
                ("gd", &gd, &f[0]),
                ("cg10", &cg10, &f[1]),
                ("cg200", &cg200, &f[2]),
            ] {
                let dual = Dual::new(&log_old, fw, a, h_old, cfg.kl_bound, cfg.entropy_loss_bound);
                let sol = dual.solve((1.0, 0.0));
                let fw_w = dot(w, &fisher_vector_product(&mut fwd, w, damping));
                let eta_min = (fw_w / (2.0 * cfg.kl_bound)).sqrt();
                let rms = (fw.iter().map(|x| x * x).sum::<f64>() / fw.len() as f64).sqrt();
                println!(
                    "      {name:5} rms(Ftilde) {rms:.4}  eta {:.4} omega {:.4}  shrink {:.3}  eta/eta_min {:.3}",
                    sol.eta,
                    sol.omega,
                    sol.eta / (sol.eta + sol.omega),
                    sol.eta / eta_min
                );
            }
        }
        run.learner_mut().step(&views);
    }
    Ok(run.finish()?)
}
