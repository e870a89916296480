"""Property tests of the env's action validation: any array is either refused with a clear
error naming the agent, the env untouched, or applied as a force with L1 norm <= 1."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from selfex_marl.envs import creature_v0

EXAMPLES = 200
L1_ROUNDING = 1e-15  # dividing by a rounded norm leaves the sum at most a few ulps above 1

dtypes = st.one_of(
    hnp.floating_dtypes(), hnp.integer_dtypes(), hnp.unsigned_integer_dtypes(), hnp.boolean_dtypes(),
    hnp.complex_number_dtypes(), hnp.byte_string_dtypes(max_len=4), hnp.unicode_string_dtypes(max_len=4),
    hnp.datetime64_dtypes(), st.just(np.dtype(object)),
)
shapes = st.one_of(st.just((3,)), hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=4))
numpy_actions = hnp.arrays(dtypes, shapes)
python_actions = st.lists(
    st.one_of(st.floats(), st.integers(), st.booleans(), st.complex_numbers(), st.text(max_size=3), st.none()),
    max_size=4,
)
real_actions = hnp.arrays(st.sampled_from([np.float16, np.float32, np.float64, np.int64]), (3,),
                          elements={"allow_nan": False, "allow_infinity": False})

ENV = creature_v0.parallel_env(n_units=2, max_intervals=10_000, t_eval=0.01)  # one physics step a phase


def snapshot(env):
    return (env.data.qpos.tobytes(), env.data.qvel.tobytes(), env.data.ctrl.tobytes(), env.data.time,
            env.clock, env.interval, str(env.np_random.bit_generator.state))


def check_action(action):
    if not ENV.agents:
        ENV.reset(seed=0)
    before = snapshot(ENV)
    try:
        _, _, _, _, infos = ENV.step({"unit_0": np.zeros(3), "unit_1": action})
    except ValueError as exc:
        assert "'unit_1'" in str(exc)
        assert snapshot(ENV) == before  # nothing half-applied
        return None
    force = infos["unit_1"]["applied_force"]
    assert force.dtype == np.float64 and force.shape == (3,) and np.all(np.isfinite(force))
    assert np.abs(force).sum() <= 1.0 + L1_ROUNDING
    assert infos["unit_1"]["energy"] <= 1.0 + L1_ROUNDING
    return force


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(numpy_actions, python_actions))
def test_any_action_is_refused_cleanly_or_applied_with_l1_at_most_one(action):
    check_action(action)


@settings(max_examples=EXAMPLES, deadline=None)
@given(real_actions)
def test_a_finite_real_action_is_applied_in_its_own_direction(action):
    force = check_action(action)
    vector = action.astype(np.float64)
    with np.errstate(over="ignore"):
        within = np.abs(vector).sum() <= 1.0
    if within:
        np.testing.assert_array_equal(force, vector)  # within the limit: applied as given
    else:
        unit = vector / np.abs(vector).max()  # scale-safe reference for the direction
        np.testing.assert_allclose(force, unit / np.abs(unit).sum(), rtol=1e-12, atol=1e-300)
