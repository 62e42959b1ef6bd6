//! The convolutional network of the thesis (Table B.2, Figure 3.5): the policy input read as
//! an image of history rows (newest first), one convolution whose kernel spans
//! `kernel_rows` rows and the full row width (stride 1, tanh), then dense tanh layers, then
//! theta. Because the kernel is as wide as a row, the convolution is one dense layer applied
//! to each window of `kernel_rows` consecutive rows.

use serde::{Deserialize, Serialize};

use super::{LayerShape, NetworkError, Windows};

/// `[network] kind = "cnn"`; the defaults are the thesis' Pocman network (18820 parameters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CnnConfig {
    /// Values per history row (Pocman: 10 observation bits + 4 action values).
    pub row_width: usize,
    /// History rows a kernel spans.
    pub kernel_rows: usize,
    /// Convolution filters.
    pub filters: usize,
    /// Units of the dense tanh layers after the convolution.
    pub hidden: Vec<usize>,
}

impl Default for CnnConfig {
    fn default() -> Self {
        Self {
            row_width: 14,
            kernel_rows: 2,
            filters: 20,
            hidden: vec![64],
        }
    }
}

impl CnnConfig {
    pub(super) fn shapes(
        &self,
        input_dim: usize,
    ) -> Result<(Windows, Vec<LayerShape>), NetworkError> {
        let bad = |what: String| Err(NetworkError::Shape(what));
        if self.row_width == 0 || !input_dim.is_multiple_of(self.row_width) {
            return bad(format!(
                "cnn `row_width` {} does not divide the input dimension {input_dim}",
                self.row_width
            ));
        }
        let rows = input_dim / self.row_width;
        if self.kernel_rows == 0 || self.kernel_rows > rows {
            return bad(format!(
                "cnn `kernel_rows` must be in 1..={rows} for {rows} history rows"
            ));
        }
        if self.filters == 0 || self.hidden.contains(&0) {
            return bad("cnn `filters` and `hidden` units must be at least 1".into());
        }
        let positions = rows - self.kernel_rows + 1;
        let kernel = self.kernel_rows * self.row_width;
        let windows = Windows {
            stride: self.row_width,
            len: kernel,
            count: positions,
        };
        // Lasagne's Glorot for a convolution: fans (filters + input channels) x receptive field.
        let mut shapes = vec![LayerShape {
            name: "conv",
            rows: positions,
            fan_in: kernel,
            fan_out: self.filters,
            glorot_limit: (6.0 / ((self.filters + 1) * kernel) as f64).sqrt(),
        }];
        let mut fan_in = positions * self.filters;
        for &fan_out in &self.hidden {
            shapes.push(LayerShape {
                name: "dense",
                rows: 1,
                fan_in,
                fan_out,
                glorot_limit: (6.0 / (fan_in + fan_out) as f64).sqrt(),
            });
            fan_in = fan_out;
        }
        Ok((windows, shapes))
    }
}
