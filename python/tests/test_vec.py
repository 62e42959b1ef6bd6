"""Vectorised streams, envs and sampler against the per-object ones (which the Rust actors'
batches hold to, `test_end_to_end.py`): the same values, the same batches."""

from dataclasses import fields

import numpy as np
import pytest

from cops_actor import Tiger, stream
from cops_actor import sampler as per_object
from cops_actor import vec_sampler
from cops_actor.network import Network
from cops_actor.sampler import EnvFault
from cops_actor.vec_env import VecTiger
from cops_actor.vstreams import VecStream


def test_each_vectorised_stream_is_its_scalar_stream_value_for_value():
    paths = [[k, 3, 1] for k in range(40)] + [[2**63 + 5, 0]]
    vec = VecStream(42, paths)
    scalar = [stream(42, p) for p in paths]
    rng = np.random.default_rng(0)
    for _ in range(200):
        # A draw from some of the streams leaves the others where they are.
        copies = np.flatnonzero(rng.random(len(paths)) < 0.6)
        kind = rng.integers(4)
        if kind == 0:
            got, want = vec.next_u64(copies), [scalar[c].next_u64() for c in copies]
        elif kind == 1:
            got, want = vec.unit(copies), [scalar[c].unit() for c in copies]
        elif kind == 2:
            n = int(rng.choice([1, 2, 3, 7, 2**31 + 11]))
            got, want = vec.below(n, copies), [scalar[c].below(n) for c in copies]
        else:
            p = float(rng.choice([0.0, 0.15, 0.85, 1.0]))
            got, want = vec.chance(p, copies), [scalar[c].chance(p) for c in copies]
        assert list(got) == want
    # The pinned values of the Rust tests.
    pinned = VecStream(42, [[0, 1, 2]])
    assert [int(pinned.next_u64([0])[0]) for _ in range(2)] == [0xDCD2BF45F0BB1337,
                                                                0x210EB877DD60C306]


def test_vectorised_actions_invert_the_distribution_as_the_scalar_draw():
    probs = np.random.default_rng(3).dirichlet(np.ones(4), size=300)
    probs[:5] = [0.0, 0.0, 1.0, 0.0]
    vec = VecStream(9, [[i] for i in range(300)])
    scalar = [stream(9, [i]) for i in range(300)]
    got = vec.actions(probs, np.arange(300))
    assert list(got) == [scalar[i].action(probs[i]) for i in range(300)]


def network_and_params():
    spec = Tiger().spec()
    net = Network({"kind": "mlp", "hidden": [8]}, spec.input_dim, spec.n_actions)
    return net, np.random.default_rng(1).uniform(-1.5, 1.5, net.n_params)


def same(a, b):
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert x.dtype == y.dtype and np.array_equal(x, y), f.name


@pytest.mark.parametrize("copies,steps", [(1, 1), (3, 25), (32, 40), (7, 200)])
def test_a_vectorised_tiger_slot_is_the_per_object_tigers_batch(copies, steps):
    net, params = network_and_params()
    for slot in (0, 5):
        same(vec_sampler.sample_slot(VecTiger, net, params, 11, 4, slot, copies, steps),
             per_object.sample_slot(Tiger(), net, params, 11, 4, slot, copies, steps))


def test_vectorised_evaluation_and_candidates_are_the_per_object_ones():
    net, params = network_and_params()
    for greedy in (False, True):
        same(vec_sampler.sample_episodes(VecTiger, net, params, 3, 10, 75, greedy),
             per_object.sample_episodes(Tiger(), net, params, 3, 10, 75, greedy))
    population = np.random.default_rng(2).uniform(-1, 1, (6, net.n_params))
    same(vec_sampler.sample_candidates(VecTiger, net, population, 3, 2, 1, 5),
         per_object.sample_candidates(Tiger(), net, population, 3, 2, 1, 5))


class BrokenTiger(VecTiger):
    """Rewards NaN at copy 2's first third step of an episode."""

    def step(self, copies, actions, rng):
        rewards, terminated, truncated = super().step(copies, actions, rng)
        hit = (copies == 2) & (self.steps[copies] == 3)
        return np.where(hit, np.nan, rewards), terminated, truncated


def test_a_vectorised_env_fault_names_the_env_copy_episode_and_step():
    net, _ = network_and_params()
    uniform = np.zeros(net.n_params)
    with pytest.raises(EnvFault, match=r"^env `custom:tiger`, copy 2, episode \d+, step 2: "
                                       r"reward nan is not finite$"):
        vec_sampler.sample_slot(BrokenTiger, net, uniform, 0, 0, 0, 4, 300)


def frozen_lake():
    gym = pytest.importorskip("gymnasium")
    return gym.make("FrozenLake-v1", is_slippery=True)


@pytest.mark.parametrize("asynchronous", [False, True])
def test_a_gymnasium_vector_env_gives_the_gymnasium_adapters_batches(asynchronous):
    from cops_actor.gym import GymEnv, GymVecEnv

    single = GymEnv(frozen_lake, "frozenlake", history=2, horizon=40)
    spec = single.spec()
    assert spec.symbols.observations == 16
    net = Network({"kind": "mlp", "hidden": [8]}, spec.input_dim, spec.n_actions)
    params = np.random.default_rng(4).uniform(-1, 1, net.n_params)
    made = []

    def make(copies):
        made.append(GymVecEnv(frozen_lake, copies, "frozenlake", history=2, horizon=40,
                              asynchronous=asynchronous))
        return made[-1]

    try:
        same(vec_sampler.sample_slot(make, net, params, 8, 1, 2, 6, 50),
             per_object.sample_slot(single, net, params, 8, 1, 2, 6, 50))
        same(vec_sampler.sample_episodes(make, net, params, 8, 0, 20, True),
             per_object.sample_episodes(single, net, params, 8, 0, 20, True))
    finally:
        for env in made:
            env.close()


def test_a_vector_env_that_resets_itself_is_refused_naming_its_mode():
    gym = pytest.importorskip("gymnasium")
    from cops_actor.gym import GymVecEnv

    with pytest.raises(ValueError, match="autoreset_mode is .*NEXT_STEP.*not DISABLED"):
        GymVecEnv(frozen_lake, 2, "frozenlake",
                  make_vector=lambda n: gym.vector.SyncVectorEnv([frozen_lake] * n))
