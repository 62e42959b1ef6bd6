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

use crate::checkpoint::{CheckpointError, TensorReader, TensorWriter};
use crate::config::{Algo, AlgorithmConfig};
use cem::{Cem, CemSettings};
use cmaes::{CmaEs, Constants, Covariance};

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

/// A strategy's settings and counters, which a checkpoint keeps in its sidecar (its vectors
/// and matrices are tensors).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "kebab-case")]
pub enum Counters {
    Cem {
        n_samples: usize,
        elite_frac: f64,
        init_std: f64,
        extra_std: f64,
        extra_decay: f64,
        generation: u64,
    },
    CmaEs {
        lambda: usize,
        separable: bool,
        evaluations: u64,
        eigen_evaluations: u64,
        generation: u64,
    },
}

impl Strategy {
    /// Whether `saved` (from a checkpoint) is a state of this strategy over `n` parameters.
    pub fn fits(&self, saved: &Strategy, n: usize) -> bool {
        match (self, saved) {
            (Self::Cem(a), Self::Cem(b)) => {
                a.settings == b.settings && b.mean.len() == n && b.std.len() == n
            }
            (Self::CmaEs(a), Self::CmaEs(b)) => a.constants == b.constants && b.mean.len() == n,
            _ => false,
        }
    }

    /// Writes its vectors and matrices into a checkpoint; returns its counters for the sidecar.
    pub fn save(&self, out: &mut TensorWriter) -> Counters {
        match self {
            Self::Cem(c) => {
                out.vector("es.cem.mean", &c.mean);
                out.vector("es.cem.std", &c.std);
                Counters::Cem {
                    n_samples: c.settings.n_samples,
                    elite_frac: c.settings.elite_frac,
                    init_std: c.settings.init_std,
                    extra_std: c.settings.extra_std,
                    extra_decay: c.settings.extra_decay,
                    generation: c.generation,
                }
            }
            Self::CmaEs(c) => {
                out.vector("es.cma.mean", &c.mean);
                out.vector("es.cma.sigma", &[c.sigma]);
                out.vector("es.cma.pc", &c.pc);
                out.vector("es.cma.ps", &c.ps);
                match &c.covariance {
                    Covariance::Separable { c } => out.vector("es.cma.c_diag", c),
                    Covariance::Full { c, b, d } => {
                        out.matrix("es.cma.c", c);
                        out.matrix("es.cma.b", b);
                        out.vector("es.cma.d", d);
                    }
                }
                Counters::CmaEs {
                    lambda: c.constants.lambda,
                    separable: matches!(c.covariance, Covariance::Separable { .. }),
                    evaluations: c.evaluations,
                    eigen_evaluations: c.eigen_evaluations,
                    generation: c.generation,
                }
            }
        }
    }

    /// The strategy over `n` parameters a checkpoint holds.
    pub fn load(
        counters: Counters,
        input: &TensorReader<'_>,
        n: usize,
    ) -> Result<Self, CheckpointError> {
        Ok(match counters {
            Counters::Cem {
                n_samples,
                elite_frac,
                init_std,
                extra_std,
                extra_decay,
                generation,
            } => Self::Cem(Cem {
                settings: CemSettings {
                    n_samples,
                    elite_frac,
                    init_std,
                    extra_std,
                    extra_decay,
                },
                mean: input.sized("es.cem.mean", n)?,
                std: input.sized("es.cem.std", n)?,
                generation,
            }),
            Counters::CmaEs {
                lambda,
                separable,
                evaluations,
                eigen_evaluations,
                generation,
            } => {
                let covariance = if separable {
                    Covariance::Separable {
                        c: input.sized("es.cma.c_diag", n)?,
                    }
                } else {
                    Covariance::Full {
                        c: input.matrix("es.cma.c", n)?,
                        b: input.matrix("es.cma.b", n)?,
                        d: input.sized("es.cma.d", n)?,
                    }
                };
                let sigma = input.required("es.cma.sigma")?;
                Self::CmaEs(Box::new(CmaEs {
                    constants: Constants::new(n, Some(lambda), separable),
                    mean: input.sized("es.cma.mean", n)?,
                    sigma: *sigma
                        .first()
                        .ok_or_else(|| input.error("`es.cma.sigma` is empty"))?,
                    pc: input.sized("es.cma.pc", n)?,
                    ps: input.sized("es.cma.ps", n)?,
                    covariance,
                    evaluations,
                    eigen_evaluations,
                    generation,
                }))
            }
        })
    }
}
