"""The learner cores' input checks, with arrays of any shape and any values, any settings.

What each core documents, asserted on arbitrary input (NaN, +-inf, huge, out of range,
wrong shapes, any leading dimensions):

- `braitenberg`: a bad control or a last dimension other than 20 weights / 9 proximities is
  a ValueError naming it; otherwise speeds of the broadcast shape, each NaN or in [-1, 1]
  (the levels of CD, DD), never NaN for finite inputs, the Eq. 4 sum clipped (CC), and one
  controller's fast path bit for bit the batch path's;
- `quantise`: an even number of levels, or fewer than 3, is a ValueError; speeds in [-1, 1]
  go to the nearest level, ties towards zero, the two-speed fast path bit for bit the
  batch path's;
- `qtable.encode_state`: a wrong shape is a ValueError; otherwise the bits of the sensors at
  or above the threshold (NaN: 0), one scan's fast path equal to the batch path;
- `step_fitness`, `FitnessAccumulator`: a wrong shape is a ValueError; in [0, 1] for speeds in
  [-1, 1] and proximities in [0, 1]; one agent's float sums bit for bit the batch sums; NaN
  before any step;
- `softmax`, `sample_softmax`: for finite values (some -inf allowed) at any temperature >= 0,
  probabilities in [0, 1] that sum to 1, the best action the likeliest, a sampled action
  one of probability > 0, exactly one uniform draw per row;
- `qnet`: a wrong proximity shape or an action out of range is a ValueError; Q in
  [0, 1 / (1 - gamma)] for any finite proximities, an action in range, a network that stays
  finite through updates with rewards in [0, 1];
- every installed learner (`robot_agent.core.learner.learners()`), built from any valid
  settings and fed any scans within the contract (nine proximities in [0, 1]), answers with
  finite speeds in [-1, 1], reports exactly `total_evaluations` evaluations with fitness,
  f_v, f_i in [0, 1], and then is done and stands still.

And the agent node's scan gate: a scan outside the contract (NaN, inf, outside [0, 1]) is
counted and not answered, so it never reaches the learner (found by this test: one NaN
proximity used to spoil a Q-learner for good).

Examples per property in the ci profile: 150 (braitenberg), 200 (quantise),
150 (encode_state), 150 (fitness), 150 (softmax), 100 (qnet), 40 (learners),
15 (the node's scans).
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from robot_agent.core import qnet, qtable
from robot_agent.core.controller import CONTROLS, braitenberg, quantise
from robot_agent.core.fitness import FitnessAccumulator, step_fitness
from robot_agent.core.learner import AgentContext, Sharing, learners
from robot_agent.core.softmax import sample_softmax, softmax
from swarm_common.config import ConfigError, from_mapping
from tests.fuzz.profiles import examples

LEVELS = {"cd": (-1.0, 0.0, 1.0), "dd": (-1.0, -0.5, 0.0, 0.5, 1.0)}
any_float = st.floats()  # NaN and +-inf included
finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(-1e150, 1e150)  # products and sums of these cannot overflow
unit = st.floats(0, 1)
leading = hnp.array_shapes(min_dims=0, max_dims=2, min_side=1, max_side=3)


def arrays(shape: Any, elements: st.SearchStrategy[float] = any_float) -> Any:
    return hnp.arrays(np.float64, shape, elements=elements)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal values, NaN where NaN, and the same sign of every zero."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True)) and bool(
        (np.signbit(a) == np.signbit(b))[~np.isnan(a)].all())


# --- the controller ----------------------------------------------------------------------------
@settings(max_examples=examples(150))
@given(st.data())
def test_braitenberg_on_any_arrays(data: st.DataObject) -> None:
    def mostly(good: st.SearchStrategy[Any], bad: st.SearchStrategy[Any]) -> Any:
        return data.draw(good if data.draw(st.integers(0, 5)) else bad)  # bad 1 in 6

    control = mostly(st.sampled_from(CONTROLS), st.text(max_size=3))
    lead_w = data.draw(leading, label="weights' leading")
    lead_p = mostly(st.sampled_from([(), lead_w, lead_w[-1:]]), leading)  # broadcasting, mostly
    n_w = mostly(st.just(20), st.integers(0, 22))
    n_p = mostly(st.just(9), st.integers(0, 11))
    values = data.draw(st.sampled_from(["any", "moderate", "in range"]))
    element = {"any": any_float, "moderate": moderate, "in range": st.floats(-30, 30)}[values]
    w = data.draw(arrays((*lead_w, n_w), element))
    p = data.draw(arrays((*lead_p, n_p), unit if values == "in range" else element))
    try:
        out = braitenberg(w, p, control)  # type: ignore[arg-type]
    except ValueError as exc:
        event("ValueError")
        text = str(exc)
        if control not in CONTROLS:
            assert "control" in text
        elif n_w != 20:
            assert "weights" in text and str(w.shape) in text
        elif n_p != 9:
            assert "proximity" in text and str(p.shape) in text
        else:  # leading dimensions that do not broadcast
            with pytest.raises(ValueError):
                np.broadcast_shapes(lead_w, lead_p)
        return
    event(f"speeds ({values})")
    assert control in CONTROLS and (n_w, n_p) == (20, 9)
    assert out.shape == (*np.broadcast_shapes(lead_w, lead_p), 2)
    ok = np.isnan(out) | (np.abs(out) <= 1)
    assert ok.all()
    if control in LEVELS:
        assert np.isin(out[~np.isnan(out)], LEVELS[control]).all()
    if values != "any":  # finite, moderate input: no NaN, and (CC) the clipped Eq. 4
        assert not np.isnan(out).any()
        if control == "cc" and values == "in range":
            pw = w.reshape(*lead_w, 2, 10)
            raw = pw[..., 0] + np.einsum("...wk,...k->...w", pw[..., 1:], p)
            assert np.allclose(out, np.clip(raw, -1, 1), rtol=1e-9, atol=1e-9 * (
                1 + np.abs(pw).sum()))
    if out.shape == (2,):  # one controller: the fast path is the batch path, bit for bit
        assert _same_bits(out, braitenberg(w[None], p[None], control)[0])  # type: ignore[arg-type]


@settings(max_examples=examples(200))
@given(st.integers(-2, 9), arrays(leading.map(lambda s: (*s, 2)), st.floats(-1, 1)),
       st.booleans())
@example(2, np.zeros((1, 2)), False)  # found: 2 levels gave 0, no level, for every speed
def test_quantise_is_the_nearest_level_ties_towards_zero(levels: int, speeds: np.ndarray,
                                                         pair: bool) -> None:
    v = speeds.reshape(-1)[:2] if pair else speeds
    if levels < 3 or levels % 2 == 0:  # 0 must be a level (2 levels gave 0 for every speed)
        with pytest.raises(ValueError, match="levels"):
            quantise(v, levels)
        return
    out = quantise(v, levels)
    step = 2.0 / (levels - 1)
    grid = np.linspace(-1, 1, levels)
    assert np.isclose(out[..., None], grid, rtol=0, atol=1e-12).any(axis=-1).all()
    gap = np.abs(out - v)
    nearest = np.abs(v[..., None] - grid).min(axis=-1)
    assert (gap <= nearest + 1e-12).all()
    ties = np.isclose(gap, step / 2, rtol=0, atol=1e-12) & (gap > nearest - 1e-12)
    assert (np.abs(out[ties]) <= np.abs(v[ties]) + 1e-12).all()  # the slower of the two
    if v.shape == (2,):
        assert _same_bits(out, quantise(v[None], levels)[0])


# --- the table's state -------------------------------------------------------------------------
@settings(max_examples=examples(150))
@given(leading | st.just(()), st.just(9) | st.integers(0, 11), st.floats(0.01, 1),
       st.sampled_from(["any", "in range", "float32"]), st.data())
def test_encode_state_of_any_scans(lead: tuple[int, ...], n: int, threshold: float,
                                   values: str, data: st.DataObject) -> None:
    element = unit if values == "in range" else any_float
    p = data.draw(arrays((*lead, n), element))
    if values == "float32":  # as a ProximityScan carries them (huge values become inf)
        with np.errstate(over="ignore"):
            p = p.astype(np.float32)
    if n != 9:
        with pytest.raises(ValueError, match="shape"):
            qtable.encode_state(p, threshold)
        return
    s = qtable.encode_state(p, threshold)
    assert np.shape(s) == lead and np.issubdtype(np.asarray(s).dtype, np.integer)
    assert ((0 <= np.asarray(s)) & (np.asarray(s) < qtable.STATES)).all()
    with np.errstate(invalid="ignore"):
        bits = (p >= threshold).astype(np.int64)  # NaN compares false: bit 0
    assert (np.asarray(s) == (bits * (1 << np.arange(9))).sum(axis=-1)).all()
    if p.ndim == 1:  # one scan: the fast path gives the batch path's state
        assert int(s) == int(qtable.encode_state(p[None], threshold)[0])


# --- the fitness -------------------------------------------------------------------------------
@settings(max_examples=examples(150))
@given(st.data())
def test_fitness_in_range_and_one_agent_as_the_batch(data: st.DataObject) -> None:
    steps = data.draw(st.integers(0, 12))
    scans = data.draw(arrays((steps, 9), unit))
    wheels = data.draw(arrays((steps, 2), st.floats(-1, 1)))
    f = step_fitness(scans, wheels)
    assert f.shape == (steps,) and ((0 <= f) & (f <= 1)).all()
    one, batch = FitnessAccumulator(), FitnessAccumulator((1,))
    for p, w in zip(scans, wheels, strict=True):
        one.add(p, w)
        batch.add(p[None], w[None])
    (fit, f_v, f_i), (bfit, bf_v, bf_i) = one.result(), batch.result()
    assert _same_bits(np.array([fit, f_v, f_i]), np.array([bfit[0], bf_v[0], bf_i[0]]))
    if steps == 0:
        assert math.isnan(fit)
    else:
        assert all(0 <= x <= 1 for x in (float(fit), float(f_v), float(f_i)))
    which = data.draw(st.sampled_from(["proximity", "wheels"]))
    right = (9,) if which == "proximity" else (2,)
    bad = np.zeros(data.draw(hnp.array_shapes(min_dims=0, max_dims=2, max_side=10).filter(
        lambda shape: shape != right)))
    with pytest.raises(ValueError, match="expected"):
        one.add(bad, np.zeros(2)) if which == "proximity" else one.add(np.zeros(9), bad)


# --- the softmax -------------------------------------------------------------------------------
@st.composite
def q_rows(draw: st.DrawFn) -> np.ndarray:
    """Action values (..., A): finite (any magnitude), some -inf, never a row of -inf only."""
    lead = draw(st.just(()) | leading)
    actions = draw(st.integers(1, 30))
    q = draw(arrays((*lead, actions), finite | st.floats(-5, 5) | st.just(-math.inf)))
    best = draw(arrays((*lead, 1), finite))  # one finite value per row, somewhere
    where = draw(st.integers(0, actions - 1))
    q[..., where] = best[..., 0]
    return q


@settings(max_examples=examples(150))
@given(q_rows(), st.floats(0, 1e300) | st.sampled_from([0.0, 5e-324, 1e-300, 0.05, 20.0]),
       st.integers(0, 2**32))
@example(np.array([2.2250738585072014e-308, 0.0, 0.0]), 0.0, 0)  # T = 0 is T = tiny here
def test_softmax_at_any_temperature(q: np.ndarray, temperature: float, seed: int) -> None:
    p = softmax(q, temperature)
    assert p.shape == q.shape and np.isfinite(p).all() and ((0 <= p) & (p <= 1)).all()
    assert np.allclose(p.sum(axis=-1), 1.0, rtol=0, atol=1e-9)
    assert (p[np.isneginf(q)] == 0).all()
    best = np.argmax(q, axis=-1)
    assert (np.take_along_axis(p, best[..., None], -1)[..., 0] >= p.max(axis=-1) - 1e-12).all()
    rng = np.random.default_rng(seed)
    twin = np.random.default_rng(seed)
    action = sample_softmax(rng, q, temperature)
    assert np.shape(action) == q.shape[:-1]
    assert ((0 <= action) & (action < q.shape[-1])).all()
    chosen = np.take_along_axis(q, np.asarray(action)[..., None], -1)[..., 0]
    tiny = float(np.finfo(np.float64).tiny)  # the temperature's floor (below it: greedy)
    with np.errstate(over="ignore", under="ignore"):  # its weight exp((Q - max Q) / T) > 0
        weight = np.exp((chosen - q.max(axis=-1)) / max(temperature, tiny))
    assert (weight > 0).all()
    twin.random(q.shape[:-1])  # exactly one uniform per row: the streams agree from here
    assert rng.random() == twin.random()


# --- the network -------------------------------------------------------------------------------
@settings(max_examples=examples(100))
@given(st.data())
def test_qnet_on_any_proximities(data: st.DataObject) -> None:
    params = qnet.QNetParams(hidden=data.draw(st.integers(1, 20)),
                             gamma=data.draw(st.floats(0, 0.99)),
                             init_scale=data.draw(st.floats(0, 5)),
                             learning_rate=data.draw(st.floats(0, 2)),
                             backprop_repeats=data.draw(st.integers(0, 6)))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32)))
    net = qnet.init(rng, params)
    n = data.draw(st.just(9) | st.integers(0, 11))
    x = data.draw(arrays((n,), st.floats(-1e300, 1e300) | unit))
    if n != 9:
        with pytest.raises(ValueError, match="shape"):
            qnet.q_values(net, params, x)
        with pytest.raises(ValueError, match="shape"):
            qnet.act(rng, net, params, x)
        return
    top = 1.0 / (1.0 - params.gamma)
    q = qnet.q_values(net, params, x)
    assert q.shape == (params.actions,) and ((0 <= q) & (q <= top * (1 + 1e-12))).all()
    assert 0 <= int(qnet.act(rng, net, params, x)) < params.actions
    bad = data.draw(st.integers(-3, -1) | st.integers(params.actions, params.actions + 3))
    with pytest.raises(ValueError, match="action"):
        qnet.update(net, params, x, bad, 0.5, x)
    for _ in range(data.draw(st.integers(1, 5))):  # learning from scans in [0, 1]
        s, s2 = data.draw(arrays((9,), unit)), data.draw(arrays((9,), unit))
        qnet.update(net, params, s, data.draw(st.integers(0, params.actions - 1)),
                    data.draw(unit), s2)
    for name in ("hidden_weights", "hidden_bias", "output_weights", "output_bias"):
        assert np.isfinite(getattr(net, name)).all(), name
    with pytest.raises(ValueError, match="action"):
        qtable.action_wheels(bad, params.levels)


# --- every installed learner, within the contract -----------------------------------------------
SMALL = {"particles": st.integers(1, 5), "iterations": st.integers(1, 2),
         "final_evaluations": st.integers(0, 2), "episodes": st.integers(1, 3),
         "reevaluations": st.integers(0, 2), "hidden": st.integers(1, 12)}


@st.composite
def learner_settings(draw: st.DrawFn, spec: Any) -> Any:
    """Valid settings of the learner `spec`: its defaults, small schedules, and (where its
    fields allow) other values within their ranges."""
    from swarm_common.params import field_specs

    values: dict[str, Any] = {}
    for f in field_specs(spec.settings):
        if f.name in SMALL:
            values[f.name] = draw(SMALL[f.name])
        elif draw(st.integers(0, 3)) == 0 and f.hint is float and f.low is not None \
                and f.high is not None:
            values[f.name] = draw(st.floats(f.low, f.high))
        elif f.name == "control":
            values[f.name] = draw(st.sampled_from(CONTROLS))
    try:
        return from_mapping(spec.settings, values)
    except ConfigError:  # e.g. alpha_min above alpha0: the defaults' own then
        return from_mapping(spec.settings, {k: v for k, v in values.items() if k in SMALL})


def scan_source(style: str, seed: int) -> Any:
    """Scans within the contract, as a ProximityScan carries them (float32): uniform in
    [0, 1], only 0 and 1, around the 0.5 threshold, or mostly far with a wall now and then."""
    rng = np.random.default_rng(seed)

    def scan() -> np.ndarray:
        if style == "binary":
            p = rng.integers(0, 2, 9).astype(np.float64)
        elif style == "threshold":
            p = np.clip(0.5 + rng.normal(0, 1e-7, 9), 0, 1)
        elif style == "walls":
            p = rng.random(9) ** 8
        else:
            p = rng.random(9)
        return p.astype(np.float32).astype(np.float64)
    return scan


styles = st.sampled_from(["uniform", "binary", "threshold", "walls"])


@settings(max_examples=examples(40))
@given(st.sampled_from(sorted(learners())), styles, st.integers(0, 2**32), st.data())
def test_every_learner_within_the_contract(name: str, style: str, seed: int,
                                           data: st.DataObject) -> None:
    spec = learners()[name]
    scan = scan_source(style, seed)
    robots = data.draw(st.integers(1, 3))
    context = AgentContext(data.draw(st.integers(0, robots - 1)), robots, 1,
                           data.draw(st.integers(1, 6)), np.random.default_rng(1))
    learner = spec.build(context, data.draw(learner_settings(spec)))
    results, evaluation = [], 0
    # every evaluation and its settling step, and the idle rounds of a PSO robot with fewer
    # particles than others (at most iterations x rounds x (1 + re-evaluations) = 30 here)
    limit = (learner.total_evaluations + 31) * (context.evaluation_steps + 1) + 1
    for step in range(limit):
        if isinstance(learner, Sharing) and learner.missing_bests():
            learner.proceed_without_missing()  # as the node does when neighbours are silent
        out = learner.on_scan(step, scan())
        assert all(math.isfinite(v) and -1 <= v <= 1 for v in (out.left, out.right)), out
        assert out.evaluation >= evaluation
        evaluation = out.evaluation
        for r in out.finished:
            assert all(0 <= x <= 1 for x in (r.fitness, r.f_v, r.f_i)), r
            assert 0 < r.steps <= context.evaluation_steps and r.start_step <= r.end_step
            results.append(r)
        if learner.done:
            break
    assert learner.done, f"not done after {limit} steps"
    assert len(results) == learner.total_evaluations
    after = learner.on_scan(limit, scan())
    assert (after.left, after.right, after.finished) == (0.0, 0.0, [])


# --- the agent node's scan gate --------------------------------
def _agent_stand_in(learner: Any) -> Any:
    """What `AgentNode.respond` touches, around a real learner, and no ROS node: scans pass
    the robot's real `ScanGate` first, as a `RobotLink` sorts them."""
    from robot_agent.node import AgentNode
    from swarm_ros.lockstep import ScanGate

    node = SimpleNamespace(learner=learner, last_step=-1, sharing=None, answered=0,
                           commands=[], results=[], _joined_late=None,
                           get_logger=lambda: SimpleNamespace(warning=lambda *a, **k: None))
    gate = ScanGate(0)

    def send(step: int, stamp: Any, left: float, right: float, evaluation: int) -> None:
        node.commands.append((left, right))
        gate.answered = step

    node.gate = gate
    node.link = SimpleNamespace(send=send)
    # What the output check and the interruption path read (a learner of one robot).
    interrupt = getattr(learner, "interrupt", None)
    owned = getattr(learner, "owned_channels", None)  # the bests it may publish (PSO's)
    node.owned = set(owned()) if callable(owned) else set()
    node.best_limits, node.learner_name = {}, type(learner).__name__
    node.config = SimpleNamespace(robot=0)
    node.MISSED_TOLERATED, node.STRICT_AFTER = AgentNode.MISSED_TOLERATED, AgentNode.STRICT_AFTER
    node._strict_until, node.interruptions = -1, 0
    node._interrupt = interrupt if callable(interrupt) else None
    node._interrupted = lambda *args: AgentNode._interrupted(node, *args)
    node._learner_raised = lambda *args: AgentNode._learner_raised(node, *args)
    node._remember_stamp = lambda step, stamp: None
    node._publish_results = lambda out, stamp: node.results.extend(out.finished)
    node.save_checkpoint = lambda: None
    return node


BAD = [math.nan, math.inf, -math.inf, -0.5, 1.5, 1e30]


@settings(max_examples=examples(15))
@given(st.sampled_from(sorted(learners())), st.integers(0, 2**32),
       st.lists(st.tuples(st.integers(0, 39), st.integers(0, 8), st.sampled_from(BAD)),
                min_size=1, max_size=4))
def test_agent_node_keeps_a_learner_sane_on_any_scan(
        name: str, seed: int, bad: list[tuple[int, int, float]]) -> None:
    """40 scans within the contract but for a few values (NaN, inf, out of [0, 1])."""
    from rclpy.serialization import serialize_message
    from swarm_msgs.msg import ProximityScan

    from robot_agent.node import AgentNode

    spec = learners()[name]
    values = {"episodes": 3, "particles": 2, "iterations": 2, "final_evaluations": 1}
    settings_: Any = from_mapping(spec.settings, {k: v for k, v in values.items()
                                                  if k in spec.setting_names()})
    learner = spec.build(AgentContext(0, 1, 1, 4, np.random.default_rng(1)), settings_)
    node = _agent_stand_in(learner)
    scans = np.random.default_rng(seed).random((40, 9))
    for step, sensor, value in bad:
        scans[step, sensor] = value
    for step, p in enumerate(scans):
        scan = ProximityScan(robot=0, step=step)
        scan.proximity = p.astype(np.float32)
        kind, checked = node.gate.sort(serialize_message(scan))
        if kind == "new":
            AgentNode.respond(node, checked)
    assert all(math.isfinite(v) and -1 <= v <= 1 for c in node.commands for v in c), \
        "a command that is not a speed"
    assert all(math.isfinite(r.fitness) for r in node.results), "an evaluation without fitness"
    assert node.gate.rejected == len({step for step, _, _ in bad}), "a bad scan answered"
    assert len(node.commands) == 40 - node.gate.rejected, "a good scan not answered"
    state = getattr(learner, "net", None) or getattr(learner, "table", None)
    if state is not None:
        assert all(np.isfinite(v).all() for v in dataclasses.asdict(state).values()), \
            "the learner's state is not finite"
