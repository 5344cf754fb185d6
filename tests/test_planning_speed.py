"""The planning copy (bfloat16, compiled) and the fit schedule whose cost does not grow with D."""

import io
import math
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from torch._dynamo.utils import counters

from sb3_mbrl import PCPMPC, PETS
from sb3_mbrl.common.planning import resolve_planning_dtype
from tests.conftest import TINY, short_swimmer

ENSEMBLE = dict(predictor="pe_pcp", policy_kwargs=dict(net_arch=[32, 32], predictor_kwargs=dict(n_particles=10)))


def trained(planning_dtype: str, **kwargs) -> PCPMPC:
    model = PCPMPC(short_swimmer(), seed=0, planning_dtype=planning_dtype, **{**TINY, **kwargs})
    model.learn(800)
    return model


def score(model, states, plans) -> th.Tensor:
    """The plans' scores, the ensemble's particle draws from a fixed seed."""
    with th.no_grad():
        return model.policy.score(states, plans, th.Generator().manual_seed(1))


def plans_and_states(model, n_states: int = 4, n_plans: int = 64):
    generator = th.Generator().manual_seed(0)
    states = th.as_tensor(np.stack([model.env.observation_space.sample() for _ in range(n_states)]) * 0.1)
    plans = model.planner.sampler.sample(n_states, n_plans, model.planner.horizon, "cpu", generator)
    return states.float(), plans


@pytest.mark.parametrize("kwargs", [{}, ENSEMBLE], ids=["pcp", "ensemble"])
def test_bfloat16_scores_agree_with_float32_and_weights_stay_float32(kwargs):
    model = trained("bfloat16", **kwargs)
    assert all(parameter.dtype == th.float32 for parameter in model.policy.parameters())
    states, plans = plans_and_states(model)
    low = score(model, states, plans).numpy()
    model.policy.predictor.configure_planning(th.float32)
    exact = score(model, states, plans).numpy()
    assert low.dtype == np.float32 and not np.array_equal(low, exact)  # the products did run in bfloat16
    # bfloat16 keeps 8 bits of mantissa: the scores agree to about 1% of their spread, and rank the plans alike
    assert np.abs(low - exact).max() < 0.05 * (exact.max() - exact.min())
    for row_low, row_exact in zip(low, exact):
        ranks_low, ranks_exact = np.argsort(np.argsort(row_low)), np.argsort(np.argsort(row_exact))
        assert np.corrcoef(ranks_low, ranks_exact)[0, 1] > 0.99
        assert np.argmax(row_exact) in np.argsort(row_low)[-3:]


def test_planning_copy_is_made_once_per_change_of_the_weights():
    model = trained("bfloat16")
    predictor = model.policy.predictor
    copy = predictor.planning_network()
    assert copy is predictor.planning_network()  # planning calls reuse it
    model.predict(np.zeros(8, np.float32))
    assert predictor.planning_network() is copy
    model.learn(200, reset_num_timesteps=False)  # a fit changes the weights: a new copy
    new_copy = predictor.planning_network()
    assert new_copy is not copy and new_copy.hidden[0][0].dtype == th.bfloat16
    weight = predictor.net[0].weight
    np.testing.assert_array_equal(new_copy.hidden[0][0].float().numpy(), weight.detach().T.bfloat16().float().numpy())
    parameters = model.get_parameters()
    parameters["policy"]["predictor.net.0.weight"] = weight.detach() * 2
    model.set_parameters(parameters, exact_match=False)  # so does loading parameters
    assert predictor.planning_network() is not new_copy


def test_saved_bfloat16_model_plans_the_same_after_load(tmp_path):
    model = trained("bfloat16", **ENSEMBLE)
    observations = np.stack([model.env.observation_space.sample() for _ in range(3)]) * 0.1
    actions, state = model.predict(observations, deterministic=True)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = PCPMPC.load(buffer)
    assert loaded.planning_dtype == "bfloat16" and loaded.policy.predictor.planning_dtype == th.bfloat16
    again, again_state = loaded.predict(observations, deterministic=True)
    np.testing.assert_array_equal(actions, again)
    np.testing.assert_array_equal(state, again_state)


def test_compiled_planning_matches_eager_planning():
    model = trained("bfloat16", compile_planning=True, planner="icem")
    assert len({model.planner.population(i) for i in range(model.planner.n_iterations)}) > 1
    states, plans = plans_and_states(model)
    compiled = score(model, states, plans)
    assert model.policy.predictor.planning_compile_seconds > 0
    model.policy.predictor.configure_planning(th.bfloat16, compile=False)
    eager = score(model, states, plans)
    # the same bfloat16 products; the fused kernel rounds its activations differently
    th.testing.assert_close(compiled, eager, rtol=0.02, atol=0.02 * float(eager.abs().max()))
    # populations that change size (iCEM's iterations), other n_envs and new weights after a fit reuse the graph
    graphs = counters["stats"]["unique_graphs"]
    assert score(model, states, plans[:, :17]).shape == (4, 17)
    model.policy.predictor.configure_planning(th.bfloat16, compile=True)
    model.learn(300, reset_num_timesteps=False)
    model.predict(np.zeros((3, 8), np.float32))
    assert counters["stats"]["unique_graphs"] == graphs


def test_auto_is_bfloat16_only_where_the_device_multiplies_it_fast(monkeypatch):
    from sb3_mbrl.common import planning

    monkeypatch.setattr(planning, "cpu_has_fast_bfloat16", lambda: False)
    assert resolve_planning_dtype("auto", "cpu") == "float32"
    monkeypatch.setattr(planning, "cpu_has_fast_bfloat16", lambda: True)
    assert resolve_planning_dtype("auto", "cpu") == "bfloat16"
    assert resolve_planning_dtype("float32", "cpu") == "float32"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # where bfloat16 is fast, asking for it by name is quiet
        assert resolve_planning_dtype("bfloat16", "cpu") == "bfloat16"
    monkeypatch.setattr(planning, "cpu_has_fast_bfloat16", lambda: False)
    with pytest.warns(UserWarning, match="planning_dtype='bfloat16' on a CPU without AMX or AVX-512 BF16"):
        assert resolve_planning_dtype("bfloat16", "cpu") == "bfloat16"  # kept: the user asked for it
    with pytest.raises(ValueError, match="planning_dtype must be one of"):
        PCPMPC(short_swimmer(), planning_dtype="float16")
    with pytest.raises(ValueError, match="compile_planning must be True or False"):
        PCPMPC(short_swimmer(), compile_planning="yes")


def test_the_simulator_plans_in_float64_whatever_the_planning_dtype():
    model = PCPMPC("Swimmer-v5", predictor="mujoco", planning_dtype="bfloat16", horizon=5, n_candidates=8)
    assert model.policy.observation_dtype == th.float64
    action, _ = model.predict(model.env.reset()[0], deterministic=True)
    assert action.shape == (2,)


# ---------------------------------------------------------------- the fit schedule


def record_fits(model) -> list[tuple[int, int, int]]:
    """(gradient steps, transitions ever added to D, training windows of D) of each fit of ``model.learn``."""
    fits, fit_predictor = [], model.fit_predictor

    def recorded_fit():
        before, added = model._n_updates, model.replay_buffer.n_transitions_added
        windows = model.predictor.n_training_samples(model.replay_buffer)
        losses = fit_predictor()
        fits.append((model._n_updates - before, added, windows))
        return losses

    model.fit_predictor = recorded_fit
    return fits


def test_per_step_schedule_does_updates_per_new_transition():
    env = make_vec_env(short_swimmer, n_envs=2, seed=0)
    model = PCPMPC(env, seed=0, fit_schedule="per_step", fit_updates_per_step=0.3, **{**TINY, "n_random_episodes": 2})
    fits = record_fits(model)
    model.learn(600)
    assert len(fits) >= 2
    previous = 0
    for n_updates, added, _ in fits:
        # ceil(0.3 x the transitions added to D since the last fit), whatever D's size
        assert n_updates == math.ceil(0.3 * (added - previous))
        previous = added
    # the paper's schedule: n_epochs passes over D's training windows
    paper = PCPMPC(env, seed=0, fit_schedule="epochs", **{**TINY, "n_random_episodes": 2, "n_epochs": 3})
    fits = record_fits(paper)
    paper.learn(600)
    assert len(fits) >= 2
    for n_updates, _, windows in fits:
        assert n_updates == 3 * math.ceil(windows / TINY["batch_size"])


def test_per_step_schedule_early_stops_and_pets_takes_it():
    model = PETS(
        short_swimmer(50),
        fit_schedule="per_step",
        fit_updates_per_step=2.0,
        early_stopping_patience=1,
        horizon=4,
        ensemble_size=2,
        n_particles=2,
        n_candidates=8,
        n_elites=2,
        n_random_episodes=6,
        seed=0,
        policy_kwargs=dict(net_arch=[8]),
    )
    model.learn(400)
    assert model._n_updates < math.ceil(2.0 * model.replay_buffer.n_transitions_added)
    with pytest.raises(ValueError, match="fit_schedule must be one of"):
        PCPMPC(short_swimmer(), fit_schedule="linear")
    with pytest.raises(ValueError, match="fit_updates_per_step"):
        PCPMPC(short_swimmer(), fit_updates_per_step=-1.0)
