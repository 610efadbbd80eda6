"""The batch engine's stacked face: every block is its BatchWorld, bit for bit (the same
`batch_step` kernels, the random numbers drawn in advance)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import pytest

from sim_server.world import batch_step
from sim_server.world.batch import BatchWorld
from sim_server.world.config import WorldConfig
from swarm_batch import stacked
from swarm_batch.stacked import StackedWorlds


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
    stack = StackedWorlds(config, runs, seeds, odometry=odometry)
    engines = [BatchWorld(config, r, s) for r, s in zip(runs, seeds, strict=True)]
    rng = np.random.default_rng(0)
    n = config.robots
    scan = np.empty((stack.worlds, n, 9))
    stack.prepare(0, 1)
    stacked.read(stack.arrays, stack.constants, scan)
    expected = np.concatenate([e.proximity() for e in engines])
    np.testing.assert_array_equal(scan, expected)
    for _ in range(3):  # episodes: new poses, then steps with commands incl. full speed
        stack.randomise()
        for e in engines:
            e.randomise_poses()
        commands = rng.choice([-1.0, -0.3, 0.0, 1.0, 1.7], (steps, stack.worlds, n, 2))
        commands[0, 0, 0, 0] = np.nan  # non-finite: 0, as the engine
        scans = np.empty((steps, stack.worlds, n, 9))
        stack.prepare(steps, steps)
        _episode(stack.arrays, stack.constants, commands, scans)
        for t in range(steps):
            start = 0
            for b, e in enumerate(engines):
                e.step(commands[t, start:start + runs[b]])
                np.testing.assert_array_equal(scans[t, start:start + runs[b]], e.proximity())
                start += runs[b]
        if odometry:  # the last step's realised speeds, as the engine's
            np.testing.assert_array_equal(
                stack.arrays.forward, np.concatenate([e.realised_speed() for e in engines]))
        poses = np.concatenate([e.poses() for e in engines])
        a = stack.arrays
        np.testing.assert_array_equal(np.stack([a.x, a.y, a.th], axis=-1), poses)
    assert np.any(scans > 0.5)  # robots met walls (and, with several, each other)


def test_world_options_it_does_not_know_are_refused() -> None:
    @dataclass(frozen=True)
    class Newer(WorldConfig):
        wind: float = 0.0

    batch_step.constants(WorldConfig())
    for face in (lambda: StackedWorlds(Newer(), [1], [1]), lambda: BatchWorld(Newer(), 1, 1)):
        with pytest.raises(NotImplementedError, match="wind"):
            face()


def test_compiled_code_goes_stale_with_the_kernels_it_calls(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # numba keys its cache on a function's own file; jitcache adds every project file that
    # file imports, directly or not, read from its import statements: none can be forgotten.
    from swarm_batch import pso_batch, q_batch
    from swarm_common import jitcache

    for kernel_ in (stacked.step, q_batch._net_episode, pso_batch._evaluate_steps):
        locator_ = getattr(kernel_, "_cache")._impl.locator  # noqa: B009 (numba internal)
        assert isinstance(locator_, jitcache._WithDependencies)
    hand_listed = {  # what the modules once listed by hand: all found from their imports
        pso_batch.__file__: ("swarm_batch/stacked.py", "sim_server/world/batch_kernels.py",
                             "robot_agent/core/controller.py"),
        q_batch.__file__: ("robot_agent/core/qnet_kernel.py", "robot_agent/core/vexp.py",
                           "swarm_batch/stacked.py", "sim_server/world/batch_kernels.py")}
    for module, files in hand_listed.items():
        found = jitcache.project_imports(module)
        assert {str(jitcache.ROOT / f) for f in files} <= set(found), module
    # A package of its own: `user` imports `lib.kernel` through `lib`; `other` is not imported.
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "__init__.py").write_text("from .kernel import x\n")
    kernel = tmp_path / "lib" / "kernel.py"
    kernel.write_text("x = 1\n")
    (tmp_path / "lib" / "other.py").write_text("y = 1\n")
    user = tmp_path / "user.py"
    user.write_text("import numpy\n\n\ndef f():\n    from lib import x\n    return x\n")
    found = jitcache.project_imports(str(user), tmp_path, ("lib",))
    assert found == tuple(sorted(os.path.realpath(p) for p in (
        tmp_path / "lib" / "__init__.py", kernel)))
    jitcache.depends_on(str(user), *[types.SimpleNamespace(__file__=p) for p in found])  # type: ignore[misc]
    namespace: dict[str, object] = {}
    exec(compile(user.read_text(), str(user), "exec"), namespace)
    locator = jitcache._WithDependencies.from_function(namespace["f"], str(user))
    assert locator is not None
    before = locator.get_source_stamp()
    assert locator.get_source_stamp() == before
    kernel.write_text("x = 2\n")
    assert locator.get_source_stamp() != before


def test_imports_are_found_at_any_depth_of_statements(tmp_path: Path) -> None:
    """The dependency scan walks statements only: an import in any block is found, one in a
    string is not."""
    from swarm_common import jitcache

    lib = tmp_path / "lib"
    lib.mkdir()
    names = [f"m{k}" for k in range(12)]
    for name in [*names, "never"]:
        (lib / f"{name}.py").write_text("")
    (lib / "__init__.py").write_text("")
    user = tmp_path / "user.py"
    user.write_text(
        "import lib.m0\n"
        "if x:\n    import lib.m1\nelse:\n    from lib import m2\n"
        "try:\n    from lib import m3\nexcept E:\n    from lib import m4\n"
        "else:\n    import lib.m5\nfinally:\n    import lib.m6\n"
        "class C:\n    def f(self):\n        with y:\n            from lib import m7\n"
        "for i in z:\n    pass\nelse:\n    import lib.m8\n"
        "while w:\n    import lib.m9\n"
        "match v:\n    case 1:\n        from lib import m10\n"
        "async def g():\n    async with u:\n        import lib.m11\n"
        "TEXT = 'import lib.never'\n")
    found = jitcache.imported_files(str(user), tmp_path, ("lib",))
    assert found == {os.path.realpath(lib / f"{n}.py") for n in [*names, "__init__"]}


def test_every_cached_kernel_of_the_project_follows_its_imports() -> None:
    """A file with `@njit(cache=True)` kernels installs jitcache's locator before them."""
    from swarm_common import jitcache

    files = [p for package in jitcache.PACKAGES for p in (jitcache.ROOT / package).rglob("*.py")
             if "cache=True" in p.read_text()]
    assert len(files) >= 9
    for path in files:
        text = path.read_text()
        assert "jitcache.install()" in text, path
        assert text.index("jitcache.install()") < text.index("cache=True"), path


KERNEL = """
from numba import njit

from swarm_common import jitcache

jitcache.install()


@njit(cache=True)
def twice(x):
    return {body}


twice(1.0)
print(twice.stats.cache_hits[twice.signatures[0]], twice.stats.cache_misses[twice.signatures[0]])
"""


def _checkout(root: Path, body: str = "2.0 * x") -> Path:
    """A checkout of jitcache's package and one cached kernel, at `root`."""
    from swarm_common import jitcache

    shutil.copytree(jitcache.ROOT / "swarm_common", root / "swarm_common",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (root / "kernels.py").write_text(KERNEL.format(body=body))
    return root


def _hits_misses(checkout: Path, cache: Path) -> tuple[int, int]:
    env = {**os.environ, "SWARM_JIT_CACHE": str(cache), "PYTHONPATH": str(checkout)}
    out = subprocess.run([sys.executable, str(checkout / "kernels.py")], cwd=checkout, env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    hits, misses = (int(v) for v in out.stdout.split())
    return hits, misses


def test_a_fresh_checkout_of_the_same_sources_loads_the_shared_cache(tmp_path: Path) -> None:
    # What `./swarm` sets (SWARM_JIT_CACHE): another checkout at another path, its files with
    # other modification times, loads what the first compiled; changed sources compile anew.
    cache = tmp_path / "cache"
    assert _hits_misses(_checkout(tmp_path / "a"), cache) == (0, 1)
    assert _hits_misses(_checkout(tmp_path / "b"), cache) == (1, 0)
    assert any(cache.glob("kernels.twice-*.nbi"))  # in the shared folder, not __pycache__
    assert _hits_misses(_checkout(tmp_path / "c", body="3.0 * x"), cache) == (0, 1)
