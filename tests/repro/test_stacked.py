"""The compiled mirror of the batch engine: every block is its BatchWorld, bit for bit."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import pytest

from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarmlab.repro import stacked
from swarmlab.repro.stacked import StackedWorlds


@numba.njit  # not cached: it calls another file's kernels
def _episode(a: stacked.Arrays, k: stacked.Constants, commands: np.ndarray,
             scans: np.ndarray) -> None:
    for t in range(commands.shape[0]):
        stacked.step(a, k, t, commands[t])
        stacked.read(a, k, scans[t])


@pytest.mark.parametrize("config", [
    WorldConfig(robots=4),
    WorldConfig(robots=1),
    WorldConfig(robots=3, wheel_acceleration=7.57),
    WorldConfig(robots=2, sensor_noise=False, wheel_slip=0.0),
    WorldConfig(robots=2, randomise_poses=False),
    WorldConfig(robots=4, actuation_delay=2, contact_friction=1.0, wheel_acceleration=7.57),
], ids=["4 robots", "1 robot", "torque-limited", "no noise, no slip", "fixed poses",
        "delay, friction, torque"])
def test_blocks_are_their_batch_worlds(config: WorldConfig) -> None:
    runs, seeds, steps = [3, 1, 5], [11, 12, 13], 40
    odometry = config.actuation_delay > 0
    mirror = StackedWorlds(config, runs, seeds, odometry=odometry)
    engines = [BatchWorld(config, r, s) for r, s in zip(runs, seeds, strict=True)]
    rng = np.random.default_rng(0)
    n = config.robots
    scan = np.empty((mirror.worlds, n, 9))
    mirror.prepare(0, 1)
    stacked.read(mirror.arrays, mirror.constants, scan)
    expected = np.concatenate([e.proximity() for e in engines])
    np.testing.assert_array_equal(scan, expected)
    for _ in range(3):  # episodes: new poses, then steps with commands incl. full speed
        mirror.randomise()
        for e in engines:
            e.randomise_poses()
        commands = rng.choice([-1.0, -0.3, 0.0, 1.0, 1.7], (steps, mirror.worlds, n, 2))
        commands[0, 0, 0, 0] = np.nan  # non-finite: 0, as the engine
        scans = np.empty((steps, mirror.worlds, n, 9))
        mirror.prepare(steps, steps)
        _episode(mirror.arrays, mirror.constants, commands, scans)
        for t in range(steps):
            start = 0
            for b, e in enumerate(engines):
                e.step(commands[t, start:start + runs[b]])
                np.testing.assert_array_equal(scans[t, start:start + runs[b]], e.proximity())
                start += runs[b]
        if odometry:  # the last step's realised speeds, as the engine's
            np.testing.assert_array_equal(
                mirror.arrays.forward, np.concatenate([e.realised_speed() for e in engines]))
        poses = np.concatenate([e.poses() for e in engines])
        a = mirror.arrays
        np.testing.assert_array_equal(np.stack([a.x, a.y, a.th], axis=-1), poses)
    assert np.any(scans > 0.5)  # robots met walls (and, with several, each other)


def test_world_options_it_does_not_know_are_refused() -> None:
    @dataclass(frozen=True)
    class Newer(WorldConfig):
        wind: float = 0.0

    stacked.check_config(WorldConfig())
    with pytest.raises(NotImplementedError, match="wind"):
        StackedWorlds(Newer(), [1], [1])


def test_compiled_code_goes_stale_with_the_kernels_it_calls(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # numba keys its cache on a function's own file; jitcache adds the files it depends on.
    import types

    from swarm_common import jitcache
    from swarmlab.repro import q_batch

    for kernel_ in (stacked.step, q_batch._net_episode):
        locator_ = getattr(kernel_, "_cache")._impl.locator  # noqa: B009 (numba internal)
        assert isinstance(locator_, jitcache._WithDependencies)
    kernel = tmp_path / "kernel.py"
    kernel.write_text("x = 1\n")
    user = tmp_path / "user.py"
    user.write_text("def f():\n    pass\n")
    jitcache.depends_on(str(user), types.SimpleNamespace(__file__=str(kernel)))  # type: ignore[arg-type]
    namespace: dict[str, object] = {}
    exec(compile(user.read_text(), str(user), "exec"), namespace)
    locator = jitcache._WithDependencies.from_function(namespace["f"], str(user))
    assert locator is not None
    before = locator.get_source_stamp()
    assert locator.get_source_stamp() == before
    kernel.write_text("x = 2\n")
    assert locator.get_source_stamp() != before
