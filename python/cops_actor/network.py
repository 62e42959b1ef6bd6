"""The policy network a weights message parameterises (docs/wire-protocol.md, "The policy"),
evaluated in float64 the way the Rust actors evaluate it, vectorised over the copies of a
slot.

The input is cut into windows (the whole input for an MLP; ``kernel_rows`` consecutive rows
of ``row_width`` values for the CNN, whose kernel spans a whole row, so its convolution is
one dense layer applied to every window); then dense tanh layers; then ``theta`` without a
bias, and a softmax, with ``tanh(v) = 1 - 2 / (exp(2 v) + 1)`` as the Rust network has it.
The products are numpy's (BLAS), which sum in another order than the Rust row kernel: the
probabilities agree to about 1e-16 relative (a test holds them to 1e-13 against the Rust
network), so an action differs from a Rust actor's only if a uniform draw falls within that
of a boundary of the cumulative distribution, about once in 10^16 steps; the learner checks
the probabilities to 1e-4. Summing in the Rust order instead (one numpy operation per input
value) made a Tiger slot five times slower (one copy: 2.0 k against 10.8 k steps/s).
"""

from dataclasses import dataclass
from typing import List

import numpy as np


@dataclass(frozen=True)
class Layer:
    weights: int  # offset of the fan_in x fan_out block (row-major)
    bias: int
    rows: int  # windows (the convolution) or 1
    fan_in: int
    fan_out: int


class Network:
    """A network from the description's ``[network]`` table and the spec's sizes."""

    def __init__(self, network: dict, input_dim: int, n_actions: int):
        kind = network.get("kind", "mlp")
        hidden = list(network.get("hidden", [30, 30]))
        if kind == "mlp":
            self.stride, window, count = 0, input_dim, 1
            shapes = []
        elif kind == "cnn":
            width, kernel_rows = int(network["row_width"]), int(network["kernel_rows"])
            filters = int(network["filters"])
            if width <= 0 or input_dim % width:
                raise ValueError(f"cnn row_width {width} does not divide input {input_dim}")
            rows = input_dim // width
            if not 1 <= kernel_rows <= rows:
                raise ValueError(f"cnn kernel_rows must be in 1..={rows}")
            count = rows - kernel_rows + 1
            self.stride, window = width, kernel_rows * width
            shapes = [(count, window, filters)]
        else:
            raise ValueError(f"network kind `{kind}` is not mlp or cnn")
        if kind == "mlp":
            fan_in = window
        else:
            fan_in = count * shapes[0][2]
        for units in hidden:
            shapes.append((1, fan_in, units))
            fan_in = units
        self.layers: List[Layer] = []
        self._blocks = []
        offset = 0
        for i, (rows, fin, fout) in enumerate(shapes):
            name = "conv" if kind == "cnn" and i == 0 else "dense"
            self._blocks.append((f"{name}{i}.weight", offset, [fin, fout]))
            self._blocks.append((f"{name}{i}.bias", offset + fin * fout, [fout]))
            self.layers.append(Layer(offset, offset + fin * fout, rows, fin, fout))
            offset += fin * fout + fout
        self._blocks.append(("theta", offset, [fan_in, n_actions]))
        self.theta = offset
        self.features = fan_in
        self.n_params = offset + fan_in * n_actions
        self.input_dim, self.n_actions, self.window = input_dim, n_actions, window

    def blocks(self):
        """The parameter blocks in order: (name, offset, shape), as the spec hash names them."""
        return list(self._blocks)

    def probabilities(self, params: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """``inputs`` ``[copies, input_dim]`` (float32) -> probabilities ``[copies,
        n_actions]`` (float64)."""
        return self.bind(params)(inputs)

    def bind(self, params: np.ndarray):
        """:meth:`probabilities` at ``params``, as a function of the inputs alone: the
        parameters are cut into layers once, not at every step."""
        params = np.asarray(params, dtype=np.float64)
        if params.shape != (self.n_params,):
            raise ValueError(f"{params.shape[0]} parameters, the network has {self.n_params}")
        layers = [
            (params[layer.weights : layer.weights + layer.fan_in * layer.fan_out].reshape(
                layer.fan_in, layer.fan_out), params[layer.bias : layer.bias + layer.fan_out],
             layer.rows, layer.fan_in)
            for layer in self.layers
        ]
        theta = params[self.theta :].reshape(self.features, self.n_actions)
        stride, features = self.stride, self.features

        def probabilities(inputs: np.ndarray) -> np.ndarray:
            x = np.asarray(inputs, dtype=np.float32).astype(np.float64)
            n = x.shape[0]
            h = None
            for l, (w, b, rows, fan_in) in enumerate(layers):
                if l == 0:
                    # [n, rows, fan_in]: the windows of each state.
                    starts = [r * stride for r in range(rows)]
                    inp = np.stack([x[:, s : s + fan_in] for s in starts], axis=1)
                else:
                    inp = h.reshape(n, rows, fan_in)
                y = inp @ w + b
                h = 1.0 - 2.0 / (np.exp(2.0 * y) + 1.0)
            z = h.reshape(n, features) @ theta
            z -= z.max(axis=1, keepdims=True)
            e = np.exp(z)
            return e / e.sum(axis=1, keepdims=True)

        return probabilities
