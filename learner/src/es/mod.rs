//! Evolution strategies as ask/tell optimisers over the flat parameter vector: CEM and
//! CMA-ES (docs/algorithms.md Section 5). Pure: the candidates of generation K come from a
//! stream the caller seeds, so a generation can be asked again after a resume, and the
//! whole state is plain data a checkpoint can hold.

pub mod cem;
pub mod cmaes;

#[cfg(test)]
pub(crate) mod tests {
    /// `sum x_i^2`, minimum 0 at the origin.
    pub fn sphere(x: &[f64]) -> f64 {
        x.iter().map(|v| v * v).sum()
    }

    /// `sum 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2`, minimum 0 at all ones.
    pub fn rosenbrock(x: &[f64]) -> f64 {
        x.windows(2)
            .map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2))
            .sum()
    }
}

use crate::config::{Algo, AlgorithmConfig};
use cem::{Cem, CemSettings};
use cmaes::CmaEs;

/// The evolution strategy a learner runs, with its state.
#[derive(Clone, Debug, PartialEq)]
pub enum Strategy {
    Cem(Cem),
    CmaEs(Box<CmaEs>),
}

impl Strategy {
    /// The strategy `config` names, started at `mean`; None for the gradient methods.
    pub fn for_config(config: &AlgorithmConfig, mean: &[f64]) -> Option<Self> {
        match config.algo {
            Algo::Cem => Some(Self::Cem(Cem::new(
                mean.to_vec(),
                CemSettings {
                    n_samples: config.cem_n_samples,
                    elite_frac: config.cem_elite_frac,
                    init_std: config.cem_init_std,
                    extra_std: config.cem_extra_std,
                    extra_decay: config.cem_extra_decay,
                },
            ))),
            Algo::CmaEs => Some(Self::CmaEs(Box::new(CmaEs::new(
                mean.to_vec(),
                config.cma_sigma0,
                (config.cma_lambda > 0).then_some(config.cma_lambda),
                config.cma_separable,
            )))),
            _ => None,
        }
    }

    pub fn population(&self) -> usize {
        match self {
            Self::Cem(s) => s.population(),
            Self::CmaEs(s) => s.population(),
        }
    }

    pub fn ask(&self, rng: &mut impl protocol::Draw) -> Vec<f64> {
        match self {
            Self::Cem(s) => s.ask(rng),
            Self::CmaEs(s) => s.ask(rng),
        }
    }

    pub fn tell(&mut self, candidates: &[f64], fitness: &[f64]) {
        match self {
            Self::Cem(s) => s.tell(candidates, fitness),
            Self::CmaEs(s) => s.tell(candidates, fitness),
        }
    }

    /// The distribution's mean: the policy the strategy stands for.
    pub fn mean(&self) -> &[f64] {
        match self {
            Self::Cem(s) => &s.mean,
            Self::CmaEs(s) => &s.mean,
        }
    }
}
