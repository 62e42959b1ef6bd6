"""The forward pass against the Rust network on the same weights and inputs: the fixture
`fixtures/networks.json` is what `Network::probabilities` gives (a Rust test,
`the_forward_pass_fixture_for_other_languages_is_current`, keeps it current)."""

import json
from pathlib import Path

import numpy as np
import pytest

from cops_actor.network import Network

CASES = json.loads((Path(__file__).parent / "fixtures" / "networks.json").read_text())


@pytest.mark.parametrize("case", CASES, ids=[c["network"]["kind"] for c in CASES])
def test_the_probabilities_are_the_rust_networks(case):
    net = Network(case["network"], case["input_dim"], case["n_actions"])
    assert net.n_params == len(case["params"])
    got = net.probabilities(np.array(case["params"]), np.array(case["inputs"], dtype=np.float32))
    want = np.array(case["probs"])
    # Another order of sums (BLAS) and numpy's exp: rounding apart, the same.
    assert np.max(np.abs(got - want) / want) < 1e-13


def test_a_wrong_parameter_count_is_refused():
    net = Network({"kind": "mlp", "hidden": [4]}, 3, 2)
    with pytest.raises(ValueError, match="parameters"):
        net.probabilities(np.zeros(net.n_params + 1), np.zeros((1, 3), dtype=np.float32))
