//! The multilayer perceptron of the thesis: dense tanh layers (2 x 30 by default) over the
//! whole input, then theta.

use serde::{Deserialize, Serialize};

use super::{LayerShape, NetworkError, Windows};

/// `[network] kind = "mlp"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Units of each hidden tanh layer, input side first.
    #[serde(default = "MlpConfig::default_hidden")]
    pub hidden: Vec<usize>,
}

impl MlpConfig {
    fn default_hidden() -> Vec<usize> {
        vec![30, 30]
    }

    pub(super) fn shapes(
        &self,
        input_dim: usize,
    ) -> Result<(Windows, Vec<LayerShape>), NetworkError> {
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(NetworkError::Shape(
                "mlp `hidden` needs at least one layer, each of at least 1 unit".into(),
            ));
        }
        let windows = Windows {
            stride: 0,
            len: input_dim,
            count: 1,
        };
        let mut fan_in = input_dim;
        let shapes = self
            .hidden
            .iter()
            .map(|&fan_out| {
                let shape = LayerShape {
                    name: "dense",
                    rows: 1,
                    fan_in,
                    fan_out,
                    glorot_limit: (6.0 / (fan_in + fan_out) as f64).sqrt(),
                };
                fan_in = fan_out;
                shape
            })
            .collect();
        Ok((windows, shapes))
    }
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            hidden: Self::default_hidden(),
        }
    }
}
