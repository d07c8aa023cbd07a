"""Property-based tests (hypothesis) on the input boundaries of the cores: FBG reconstruction
(``fbg_shape.core.reconstruct.reconstruct_shape``), the observation (``nav_policy.core.observation``) and the
command conversions (``guidewire_common.ros.conversions`` and ``nav_policy.ros.conversions``).

The properties: malformed input (NaN/Inf where no NaN is allowed, wrong shapes, wrong lengths, readings beyond
any physical value) raises a ``ValueError`` with a message, never another exception; other finite input gives
finite output (within the observation space for the observation)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

pytestmark = pytest.mark.unit

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                           HealthCheck.function_scoped_fixture])
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)


# ------------------------------------------------------------------------------------------------ FBG
def _fbg_setup(n_gratings: int, spacing_mm: float, length_mm: float):
    from fbg_shape.core.fibre import FibreCalibration
    from fbg_shape.core.reconstruct import ReferencePose
    from guidewire_sim.core.sensors.fbg import FibreLayout
    layout = FibreLayout(tuple(spacing_mm * np.arange(n_gratings)), grating_length_mm=0.0)
    arc = length_mm - np.asarray(layout.grating_tip_distance_mm)[::-1]
    return FibreCalibration.from_layout(layout), arc, ReferencePose(0.0, np.zeros(3), np.eye(3))


@st.composite
def fbg_inputs(draw, finite=True):
    n = draw(st.integers(2, 12))
    spacing = draw(st.floats(0.5, 8.0))
    length = spacing * (n - 1) + draw(st.floats(1.0, 30.0))
    cal, arc, ref = _fbg_setup(n, spacing, length)
    elems = st.floats(-3000.0, 3000.0) if finite else st.one_of(st.floats(-1e6, 1e6), st.sampled_from(
        [math.nan, math.inf, -math.inf]))
    shift = draw(hnp.arrays(float, (n, cal.n_cores), elements=elems))
    return shift, arc, cal, ref, length


def _assert_finite_shape(est):
    assert np.all(np.isfinite(est.positions_mm)) and np.all(np.isfinite(est.frames))
    gram = np.einsum('nij,nik->njk', est.frames, est.frames)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-6)


@SETTINGS
@given(fbg_inputs())
def test_fbg_finite_readings_give_a_finite_shape(args):
    from fbg_shape.core.reconstruct import reconstruct_shape
    _assert_finite_shape(reconstruct_shape(*args))


@SETTINGS
@given(fbg_inputs(finite=False))
def test_fbg_any_readings_give_a_finite_shape_or_a_value_error(args):
    """NaN marks a lost peak (the grating is fitted without it, or dropped); +-inf is malformed."""
    from fbg_shape.core.reconstruct import reconstruct_shape
    shift = args[0]
    try:
        est = reconstruct_shape(*args)
    except ValueError as exc:
        assert str(exc)
        if np.any(np.isinf(shift)):
            assert 'inf' in str(exc)
        return
    assert not np.any(np.isinf(shift)), 'an infinite reading was accepted'
    _assert_finite_shape(est)


@pytest.mark.parametrize('value', [1e200, 5.6e175, -1e7])
def test_fbg_huge_finite_readings_raise_a_value_error(value):
    """A finite reading beyond ``MAX_ABS_SHIFT_PM`` is corrupt: a one-line ValueError, not NaN positions (1e200
    overflowed the fit; hypothesis found 5.6e175)."""
    from fbg_shape.core.reconstruct import reconstruct_shape
    cal, arc, ref = _fbg_setup(2, 1.0, 2.0)
    shift = np.zeros((2, cal.n_cores))
    shift[1, 0] = value
    with pytest.raises(ValueError, match='not a physical reading') as exc:
        reconstruct_shape(shift, arc, cal, ref, 2.0)
    assert '\n' not in str(exc.value)


def test_fbg_readings_at_the_bound_give_a_finite_shape():
    from fbg_shape.core.reconstruct import MAX_ABS_SHIFT_PM, reconstruct_shape
    cal, arc, ref = _fbg_setup(3, 1.0, 3.0)
    shift = MAX_ABS_SHIFT_PM * (-1.0) ** np.add.outer(np.arange(3), np.arange(cal.n_cores))
    _assert_finite_shape(reconstruct_shape(shift, arc, cal, ref, 3.0))


@SETTINGS
@given(st.integers(2, 6), st.sampled_from(['cores', 'gratings', 'arc_nan', 'arc_order', 'tip', 'ndim']))
def test_fbg_malformed_shapes_raise_a_value_error(n, what):
    from fbg_shape.core.reconstruct import reconstruct_shape
    cal, arc, ref = _fbg_setup(n, 2.0, 2.0 * n + 5.0)
    shift = np.zeros((n, cal.n_cores))
    tip = 2.0 * n + 5.0
    if what == 'cores':
        shift = shift[:, :-1]
    elif what == 'gratings':
        arc = arc[:-1]
    elif what == 'arc_nan':
        arc = arc.copy()
        arc[0] = math.nan
    elif what == 'arc_order':
        arc = arc[::-1].copy()
    elif what == 'tip':
        tip = math.nan
    else:
        shift = shift[None]
    with pytest.raises(ValueError):
        reconstruct_shape(shift, arc, cal, ref, tip)


# ------------------------------------------------------------------------------------------------ observation
@pytest.fixture(scope='module')
def ybif():
    from guidewire_sim.core.anatomy.procedural import ybif_tree
    return ybif_tree(35.0, 4.0)


def _builder(tree):
    from nav_policy.core.observation import ObservationBuilder
    return ObservationBuilder(tree, tree.targets[0].name, tip_length_mm=5.0, dt_s=0.01)


COORD = st.floats(-1e4, 1e4)


@st.composite
def wire_shapes(draw):
    """A polyline of 2-40 points with segments of 0.05-20 mm in random directions (>= the 5 mm tip long)."""
    n = draw(st.integers(2, 40))
    start = np.array(draw(st.tuples(COORD, COORD, COORD)))
    dirs = draw(hnp.arrays(float, (n - 1, 3), elements=st.floats(-1.0, 1.0)))
    dirs = np.where(np.linalg.norm(dirs, axis=1, keepdims=True) < 1e-3, [0.0, 0.0, 1.0], dirs)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    steps = draw(hnp.arrays(float, (n - 1, 1), elements=st.floats(0.05, 20.0)))
    steps *= max(1.0, 5.5 / float(steps.sum()))
    return np.vstack([start, start + np.cumsum(dirs * steps, axis=0)])


@SETTINGS
@given(st.lists(wire_shapes(), min_size=1, max_size=4), st.floats(-1e3, 1e3), st.floats(0.0, 30.0),
       st.floats(-1.0, 1.0))
def test_observation_of_finite_shapes_and_centerlines_is_finite_and_in_bounds(ybif, shapes, shift_mm, scale, action):
    """Any finite wire shapes (far from the vessels too) and moved centerlines: a finite vector in the bounds."""
    b = _builder(ybif)
    low, high = b.config.bounds()
    rest = ybif.all_points()
    for k, shape in enumerate(shapes):
        pts = rest + shift_mm * np.sin(k + np.arange(len(rest)))[:, None] * 1e-3 + scale * np.cos(rest / 7.0)
        obs = b.update(shape, pts, action)
        assert obs.vector.shape == (b.config.size,) and obs.vector.dtype == np.float32
        assert np.all(np.isfinite(obs.vector)), obs.vector
        assert np.all(obs.vector >= low) and np.all(obs.vector <= high), (obs.vector, low, high)
        assert math.isfinite(obs.omega) and math.isfinite(obs.lambda_t)


@SETTINGS
@given(hnp.arrays(float, st.tuples(st.integers(0, 4), st.integers(0, 5)), elements=ANY_FLOAT),
       st.booleans())
def test_observation_of_malformed_shapes_raises_a_value_error(ybif, shape, as_centerlines):
    b = _builder(ybif)
    good = np.column_stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 19.0, 20)])
    finite_ok = shape.ndim == 2 and shape.shape[1] == 3 and len(shape) >= 2 and np.all(np.isfinite(shape))
    try:
        if as_centerlines:
            if shape.ndim == 2 and shape.shape == ybif.all_points().shape and np.all(np.isfinite(shape)):
                return
            b.update(good, shape, 0.0)
        else:
            if finite_ok:
                return
            b.update(shape, None, 0.0)
    except ValueError as exc:
        assert str(exc)
        return
    pytest.fail(f'no ValueError for a malformed {"centerline" if as_centerlines else "wire"} array {shape.shape}')


@pytest.mark.parametrize('action', [math.nan, math.inf, -math.inf])
def test_observation_rejects_a_non_finite_action(ybif, action):
    b = _builder(ybif)
    good = np.column_stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 19.0, 20)])
    with pytest.raises(ValueError, match='action must be finite'):
        b.update(good, None, action)
    assert np.all(np.isfinite(b.update(good, None, 0.5).vector))


# ------------------------------------------------------------------------------------------------ commands
@SETTINGS
@given(st.lists(ANY_FLOAT, max_size=6))
@example([math.nan, 0.0])
@example([0.0, math.inf])
@example([0.01])
@example([0.01, 0.0, 0.0])
def test_parse_command_takes_two_finite_numbers_or_raises_command_error(data):
    """Any data: exactly two finite numbers give finite (mm/s, rad/s), anything else a CommandError. (Values
    whose conversion to mm/s overflows are refused too.)"""
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros.conversions import MM, CommandError, parse_command
    msg = Float64MultiArray(data=data)
    ok = len(data) == 2 and all(math.isfinite(v) for v in data)
    if ok and abs(data[0]) / MM == math.inf:
        return   # test_parse_command_rejects_overflow
    if ok:
        v, w = parse_command(msg)
        assert math.isfinite(v) and math.isfinite(w)
        assert v == pytest.approx(data[0] / MM) and w == data[1]
    else:
        with pytest.raises(CommandError):
            parse_command(msg)


def test_parse_command_rejects_overflow():
    from std_msgs.msg import Float64MultiArray

    from guidewire_common.ros.conversions import CommandError, parse_command
    with pytest.raises(CommandError):
        parse_command(Float64MultiArray(data=[1e308, 0.5]))


@SETTINGS
@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_command_round_trip(v_mm_s, w):
    """nav_policy's command() -> guidewire_sim's parse_command() gives the numbers back."""
    from guidewire_common.ros.conversions import parse_command
    from nav_policy.ros.conversions import command
    v2, w2 = parse_command(command(v_mm_s, w))
    assert v2 == pytest.approx(v_mm_s, rel=1e-12, abs=1e-9) and w2 == w


@pytest.mark.parametrize('v, w', [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0)])
def test_command_rejects_non_finite(v, w):
    from nav_policy.ros.conversions import command
    with pytest.raises(ValueError):
        command(v, w)


@SETTINGS
@given(st.one_of(st.floats(-1e9, 2.0 ** 31 - 2), st.just(math.nan)))
def test_stamp_round_trips_a_time_or_raises_a_value_error(t):
    """``stamp(t)``: t >= 0 (to the nanosecond) round-trips; a negative or NaN time is a ValueError."""
    from guidewire_common.ros.conversions import stamp, to_seconds
    if t >= -0.5e-9:
        assert to_seconds(stamp(t)) == pytest.approx(max(t, 0.0), abs=1e-9, rel=1e-15)
    else:
        with pytest.raises(ValueError):
            stamp(t)


@pytest.mark.parametrize('t', [math.inf, 1e300, 2.0 ** 31], ids=repr)
def test_stamp_rejects_a_time_beyond_int32_seconds(t):
    from guidewire_common.ros.conversions import stamp
    with pytest.raises(ValueError):
        stamp(t)
