"""The ROS backend of the environments: the task's arena served by a real world node.

    env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", backend="ros")
    env = gymnasium.make("swarmlab/ObstacleAvoidance-v0", backend="ros", ros={"domain": 42})

`RosArena` is `task.Arenas` with one arena, but the arena is the world server
(`python -m sim_server`, PyBullet) in lockstep, and the environment talks to it over its
topics exactly as the agents do (`robot_agent/node.py`): it reads ``/robot_<i>/proximity``
and answers every robot's scan of step k on ``/robot_<i>/wheels`` with the step it answers
and an evaluation id. The learners' commands are the actions; the other robots get their
scripted controller's (`TaskConfig.others`), computed here from their own scans.

Two ways to get a world:

- started (the default): a free ROS domain is leased (`procs.DomainLease`), the world is
  started on it with localhost discovery, in lockstep, with the task's world settings, and
  stopped by pid at `close()` (SIGINT, then SIGTERM, then SIGKILL); the domain stays leased
  until the world is gone. The world's seed is the environment's, so ``reset(seed=s)``
  repeats its episodes: a seeded reset (and any reset that needs other start-up settings,
  below) starts a fresh world, which takes ~3 s (2.5-4.5 s measured on a busy 2-core
  machine; 2 s of it are the world's own check for another world on its domain).
- attached (``ros={"domain": N}``): the lockstep world already serving domain N (started by
  hand, or by anything else) is used as it is; its own seed and settings decide, so
  ``reset(seed=s)`` seeds only the environment, and explicit poses are refused.

Episodes, as the agents run them: a reset is the settling step (zero speed, a new evaluation
id, so the world re-poses every robot at random; its scan was taken before, so the episode
starts with the scan after it). Explicit start poses (``reset(options={"poses": ...})``) are
given to a freshly started world as its ``initial_poses``, with ``randomise_poses`` off, and
the episode starts from its step 0; so does every episode when the task's world does not
randomise poses (the same first poses each time, as on the batch engine).

Failures: every wait is bounded (`RosOptions.timeout`, `startup_timeout`), and a world that
exits (or, attached, whose /world/alive writer is no longer alive) ends the wait within 0.1 s
with a one-line `WorldServerError` naming it; the next `reset` starts a new world (attached:
waits for one on the domain).
"""

from __future__ import annotations

import signal
import tempfile
import threading
import time
import weakref
from dataclasses import fields
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException

from robot_agent.core import qtable
from robot_agent.core.controller import PROXIMITY_SENSORS, warm_up
from sim_server.settings import NODE_NAME as WORLD_NODE
from sim_server.world.config import WorldConfig
from swarm_ros.ask import ask
from swarm_ros.liveliness import LivelinessWatch
from swarm_ros.lockstep import RobotLink
from swarm_ros.topics import WORLD_ALIVE
from swarm_ros.waiter import Waiter
from swarmlab.envs import kernels
from swarmlab.envs.ros_resources import (
    RefusalWarning,
    Resources,
    RosOptions,
    StartedWorld,
    WorldServerError,
    init_context,
    last_line,
    ros_options,
    yaml_value,
)
from swarmlab.envs.task import TaskConfig, check_poses, fill_commands
from swarmlab.procs import DomainLease, ProcessGroup, exit_cause, ros_environment

__all__ = ["RosArena", "RosOptions", "WorldServerError", "ros_options"]

_SLICE = 0.1  # s: the longest single wait, so a dead world is noticed within it
_MAX_SEED = 2**63 - 1  # the world's seed range
# The world waits this long (wall s) for a command before it steps without it; its maximum,
# so that a learner that thinks for a while between steps never costs a robot a step.
_COMMAND_TIMEOUT = 3600.0


class RosArena:
    """The task's arena on a world server in lockstep; the interface of `task.Arenas` with
    one arena (arrays (1, learners, ...)), plus `close()`.

    `step` answers the world's current step for every robot (the learners' actions, the
    others' controller on their own scans) and waits for the next step's scans; `reset` runs
    the settling step, or starts a world at the start poses. There is no `poses()`: a
    started world does not publish its ground truth here.
    """

    arenas = 1

    def __init__(self, config: TaskConfig, options: RosOptions | None = None) -> None:
        self.config = config
        self.options = options or RosOptions()
        if config.learners < config.robots and config.others == "avoider":
            warm_up()  # the avoiders' compiled controller, before the world waits on it
        self.steps = 0  # actions taken in the current episode
        n = config.robots
        self._res = Resources()
        self._finalizer = weakref.finalize(self, self._res.close)
        self._links: list[RobotLink] = []  # every robot's lockstep client (made at _join)
        self._world: StartedWorld | None = None  # the started world (None: none yet, or attached)
        self._worlds: list[int] = []  # the pid of every world started
        self._seed: int | None = None  # the environment's seed (the last `seed`)
        self._generation = 0  # worlds started since that seed, for their seeds
        self._world_seed = 0  # the seed of the next world to start
        self._restart = True  # the next reset starts a world (seeded since the last one)
        self._attached = self.options.domain is not None
        self._connected = False  # attached: the world's scans have been seen
        self._broken: str | None = None  # why the world can no longer be stepped
        self._closed = False
        self._evaluation = 0  # the current episode's evaluation id (1, 2, ...)
        self._scan = np.zeros((1, n, PROXIMITY_SENSORS))
        self._wheels = np.zeros((1, n, 2))  # every robot's command of the last step
        self._rewards = np.zeros((1, config.learners))
        self._table = config.wheel_table
        if not isinstance(config.others, str):
            self._wheels[:, config.learners:] = config.others
        self._step = -1  # the world step whose scans `_scan` holds
        self._answered = False  # the commands for `_step` are out
        self._opened = False  # ROS is joined at the first reset: a spare copy costs nothing
        self.domain: int | None = self.options.domain

    def _open(self) -> None:
        """Lease the domain (unless attached) and join ROS: a context of our own, one node
        with every robot's command publisher and scan subscription."""
        try:
            self._join()
        except BaseException:
            self._res.close()  # as it was: a later reset tries again
            raise
        self._opened = True

    def _join(self) -> None:
        res, opts, n = self._res, self.options, self.config.robots
        if opts.domain is not None:
            domain, discovery = opts.domain, opts.discovery
        else:
            try:
                res.lease = DomainLease()
            except RuntimeError as exc:  # every domain id of this host is leased
                raise WorldServerError(str(exc)) from None
            domain, discovery = res.lease.domain, opts.discovery or "localhost"
            if opts.log_dir is None:
                res.temp_dir = tempfile.mkdtemp(prefix="swarmlab-env-")
            res.group = ProcessGroup(env=ros_environment(domain, discovery=discovery),
                                     log_dir=Path(opts.log_dir or res.temp_dir or "."),
                                     lease=res.lease)
        self.domain = domain
        res.context = init_context(domain, discovery)
        node = rclpy.create_node("swarmlab_env", context=res.context,
                                 start_parameter_services=False, enable_rosout=False)
        res.node = node
        # It drives every robot, as their agents would (the same client: the world watches
        # each robot's liveliness, a refused scan is never taken).
        self._links = [RobotLink(node, i, on_refused=RefusalWarning(i)) for i in range(n)]
        res.waiter = Waiter(node, [link.subscription for link in self._links], services=[])
        # After the waiter, so that its reader stays out of the lean wait set.
        self._watch = (LivelinessWatch(node, {"world": WORLD_ALIVE})
                       if self._attached else None)

    @property
    def pids(self) -> list[int]:
        """The process id of every world this arena started (the last one may be running)."""
        return list(self._worlds)

    @property
    def world_pid(self) -> int | None:
        """The process id of the world started last (None: none yet, or attached)."""
        return self._world.member.pid if self._world is not None else None

    # --- the Arenas interface --------------------------------------------------------------
    @property
    def seeded(self) -> bool:
        return self._seed is not None

    def seed(self, seeds: Any) -> None:
        """Start afresh from ``seeds[0]`` (a non-negative integer): the next `reset` starts a
        world of that seed. Attached, only the environment is seeded (the world's own seed
        decides its draws)."""
        if len(seeds) != 1:
            raise ValueError(f"{len(seeds)} seeds for 1 arena: expected one")
        s = seeds[0]
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ValueError(f"seed = {s!r}: expected a non-negative integer")
        self._seed = int(s)
        self._generation = 0
        self._world_seed = self._derived_seed()
        self._restart = True
        self.steps = 0

    def _derived_seed(self) -> int:
        """The world seed of start `_generation` after the last `seed`: the seed itself first
        (``reset(seed=s)`` runs ``python -m sim_server --seed s``), then one derived from
        (seed, generation) for each later start."""
        assert self._seed is not None
        if self._generation == 0 and self._seed <= _MAX_SEED:
            return self._seed
        state = np.random.SeedSequence([self._seed, self._generation]).generate_state(
            2, dtype=np.uint32)
        return (int(state[0]) << 31) ^ int(state[1])  # < 2^63

    def reset(self, poses: np.ndarray | None = None) -> None:
        """A new episode: the settling step of every robot (the world re-poses them at
        random), or a world started at ``poses`` (1, robots, 3) exactly, or (the task's
        world does not randomise poses) a world started anew at its seed's first poses."""
        self._need_open()
        if self._seed is None:
            raise RuntimeError("the arena is not seeded: call seed() (an environment's "
                               "reset()) first")
        if not self._opened:
            self._open()
        wanted = None
        if poses is not None:
            if self._attached:
                raise ValueError(f"explicit start poses need a world started by the "
                                 f"environment: the world attached on ROS domain "
                                 f"{self.domain} poses robots by its own seed")
            p = check_poses(self.config.world, poses)
            wanted = tuple(float(v) for v in p.reshape(-1))
        self._evaluation += 1
        self.steps = 0
        if self._attached:
            if self._broken is not None or not self._connected:
                self._attach()  # (again, after a failure: the world may be back)
            self._settle()
            return
        randomise = self.config.world.randomise_poses and wanted is None
        world = self._world
        healthy = world is not None and self._broken is None
        if not self._restart:
            if randomise and healthy and world is not None and world.randomise:
                self._settle()  # the running world re-poses every robot
                return
            if wanted is not None or randomise or not healthy:
                self._generation += 1  # a world anew, with fresh draws
                self._world_seed = self._derived_seed()
            # else: the same seed again, for the same first poses (the batch engine's rule)
        reuse = (healthy and world is not None and world.fresh
                 and world.seed == self._world_seed and world.poses == wanted
                 and world.randomise == randomise)
        if not reuse:
            self._start_world(self._world_seed, wanted, randomise)
        self._restart = False
        if randomise:
            self._settle()
        else:
            self._hold_scans()

    def observe(self) -> np.ndarray:
        scan = self._scan[:, : self.config.learners]
        if self.config.observation == "binary":
            return np.asarray(qtable.encode_state(scan), dtype=np.int64)
        return scan.astype(np.float32)

    def scan(self) -> np.ndarray:
        return self._scan[:, : self.config.learners].copy()

    def commanded(self) -> np.ndarray:
        return self._wheels[:, : self.config.learners].copy()

    def step(self, actions: Any) -> np.ndarray:
        """One control period: every robot's command for the world's current step (the
        learners' actions, the others' controller on their scans), then the next step's
        scans; returns the rewards (1, learners), as `Arenas.step`."""
        full = self._wheels
        fill_commands(self.config, self._table, actions, self._scan, full)
        self._exchange(full[0])
        self.steps += 1
        kernels.step_rewards(self._scan, full, self._rewards)
        return self._rewards.copy()

    @property
    def truncated(self) -> bool:
        return self.steps >= self.config.episode_steps

    def close(self) -> None:
        """Stop every world this arena started (by pid; SIGINT, then SIGTERM, then SIGKILL),
        leave ROS and free the domain. Idempotent."""
        self._closed = True
        self._finalizer()

    def _need_open(self) -> None:
        if self._closed:
            raise RuntimeError("the environment is closed")

    # --- the lockstep exchange --------------------------------------------------------------
    def _settle(self) -> None:
        """The settling step: zero speed and the new evaluation id for every robot."""
        self._exchange(np.zeros((self.config.robots, 2)))

    def _exchange(self, wheels: np.ndarray) -> None:
        """Answer the current step with `wheels` (robots, 2); wait for the next scans."""
        self._need_open()
        if self._broken is not None:
            raise WorldServerError(self._broken)
        if self._step < 0:
            raise RuntimeError("no world step to answer: call reset() first")
        if self._answered:  # the last exchange was interrupted (Ctrl-C): finish it first
            self._await(self._step + 1, self.options.timeout, f"step {self._step}")
            self._hold_scans()
        for i, link in enumerate(self._links):
            held = link.latest
            link.send(self._step, held.stamp if held is not None else (0, 0),
                      float(wheels[i, 0]), float(wheels[i, 1]), self._evaluation)
        self._answered = True
        if self._world is not None:
            self._world.fresh = False
        self._await(self._step + 1, self.options.timeout, f"step {self._step}")
        self._hold_scans()

    def _hold_scans(self) -> None:
        """Take the newest scans (every robot's, of one step) as the current ones."""
        step = self._links[0].gate.newest
        for i, link in enumerate(self._links):
            link.take()
            scan = link.latest
            assert scan is not None and scan.step == step
            self._scan[0, i] = scan.proximity
        self._step = step
        self._answered = False

    def _await(self, step: int | None, timeout: float, what: str) -> None:
        """Wait until every robot's scan of `step` is in (None: every robot's of any one
        step), at most `timeout` wall seconds; a command whose step the world repeats (it has
        not heard it: discovery is not delivery) goes again from its `RobotLink`. A world that
        is gone ends the wait at once."""
        waiter = self._res.waiter
        assert waiter is not None
        links = self._links
        deadline = time.monotonic() + timeout
        while True:
            got = [link.gate.newest for link in links]
            low, high = min(got), max(got)
            if step is None and low == high >= 0:
                return
            if step is not None and low >= step:
                if high > step:
                    self._fail(f"the world stepped on to step {high} without this "
                               f"environment's commands for step {step - 1} (its "
                               f"command_timeout ran out: start it with --set "
                               f"command_timeout=3600.0)")
                return
            if self._watch is not None:
                self._watch.poll()  # at most every 50 ms: it must see the world alive first
            left = deadline - time.monotonic()
            if left <= 0:
                self._fail(self._silence(timeout, what))
            try:
                taken = waiter.wait(min(left, _SLICE))
            except ExternalShutdownException:  # this environment's context is shut down
                self._fail(f"ROS was shut down in this process while waiting for the "
                           f"world's answer to {what}")
            if not taken:
                self._check_world(what)

    def _check_world(self, what: str) -> None:
        """Fail at once if the world is gone: its process exited, or (attached) the
        liveliness of its /clock publisher lapsed."""
        world = self._world
        if world is not None:
            code = world.member.popen.poll()
            if code is not None:
                text = (f"the world server (pid {world.member.pid}) {exit_cause(code)} "
                        f"while this environment waited for its answer to {what}")
                last = last_line(world.member.log_path) if code >= 0 else ""
                if last:
                    text += f" (its last line: {last})"
                self._fail(f"{text}; reset() starts a new world")
        if self._watch is not None:
            self._watch.poll(force=True)
            if self._watch.state["world"].gone:
                self._fail(f"the world server on ROS domain {self.domain} is gone (its /clock "
                           f"publisher is no longer alive) while this environment waited for "
                           f"its answer to {what}")

    def _silence(self, timeout: float, what: str) -> str:
        if self._world is not None:
            return (f"the world server (pid {self._world.member.pid}) sent no scans within "
                    f"{timeout:g} s of {what} (it runs: stopped, or hung?)")
        return (f"no scans from a world server on ROS domain {self.domain} within "
                f"{timeout:g} s of {what}")

    def _fail(self, text: str) -> NoReturn:
        self._broken = text
        raise WorldServerError(text)

    # --- worlds -----------------------------------------------------------------------------
    def _world_argv(self, seed: int, poses: tuple[float, ...] | None,
                    randomise: bool) -> list[str]:
        """`python -m sim_server` arguments: the task's world, in lockstep, at `poses`."""
        cfg = self.config.world
        values: dict[str, Any] = {f.name: getattr(cfg, f.name) for f in fields(WorldConfig)
                                  if f.name != "robots"}
        values["randomise_poses"] = randomise
        values.update(command_timeout=_COMMAND_TIMEOUT, poses_every=0, exit_when_done=True,
                      startup_timeout=self.options.startup_timeout)
        if poses is not None:
            values["initial_poses"] = list(poses)
        argv = ["sim_server", "--robots", str(cfg.robots), "--seed", str(seed),
                "--clock", "lockstep"]
        for key, value in values.items():
            argv += ["--set", f"{key}={yaml_value(value)}"]
        return argv

    def _start_world(self, seed: int, poses: tuple[float, ...] | None, randomise: bool) -> None:
        """Stop the running world (if any); start one and wait for its step 0."""
        res = self._res
        assert res.group is not None and res.waiter is not None
        res.stop_worlds()
        while res.waiter.wait(0):  # what the old world sent last is not the new one's
            pass
        for link in self._links:
            link.reset()
        self._step = -1
        self._broken = None
        # The kernel's parent-death signal follows the spawning *thread*: only the main
        # thread's lasts as long as the work. A world started elsewhere still ends with this
        # process: it runs with exit_when_done, so it exits once our writers are gone (when
        # DDS drops the dead participant's writers, or after its lost_timeout).
        res.group.death_signal = (signal.SIGTERM if threading.current_thread()
                                  is threading.main_thread() else None)
        member = res.group.spawn("world", self._world_argv(seed, poses, randomise),
                                 log_name=f"world.{len(self._worlds)}")
        self._worlds.append(member.pid)
        self._world = StartedWorld(member, seed, poses, randomise)
        self._answered = False
        self._await(0, self.options.startup_timeout, "its start (step 0)")
        self._hold_scans()

    def _attach(self) -> None:
        """Check the world on the domain (its robots, lockstep) and wait for its scans."""
        for link in self._links:
            link.reset()
        self._step = -1
        self._broken = None
        self._connected = False
        robots, clock = self._world_parameters(["robots", "clock"])
        if robots != self.config.robots:
            self._fail(f"the world on ROS domain {self.domain} has {robots} robots, this "
                       f"environment {self.config.robots}: make the environment with "
                       f"robots={robots}")
        if clock != "lockstep":
            self._fail(f"the world on ROS domain {self.domain} runs with clock = {clock}: "
                       "the environment needs a lockstep world")
        self._await(None, self.options.startup_timeout, "this environment's arrival")
        self._hold_scans()
        assert self._watch is not None
        self._watch.poll(force=True)  # the world is alive: its scans are in
        self._connected = True

    def _world_parameters(self, names: list[str]) -> list[Any]:
        """The attached world's values of the parameters `names` (a bounded wait)."""
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient

        context = self._res.context
        assert context is not None
        timeout = self.options.startup_timeout
        node = rclpy.create_node("swarmlab_env_parameters", context=context,
                                 start_parameter_services=False, enable_rosout=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            client = AsyncParameterClient(node, f"/{WORLD_NODE}")
            deadline = time.monotonic() + timeout
            while not client.services_are_ready():
                if time.monotonic() > deadline:
                    self._fail(f"no world server on ROS domain {self.domain} (no "
                               f"/{WORLD_NODE} parameter services within {timeout:g} s)")
                executor.spin_once(timeout_sec=0.05)
            result, _ = ask(lambda: client.get_parameters(names),
                            lambda s: executor.spin_once(timeout_sec=s),
                            max(0.0, deadline - time.monotonic()))
            if result is None or len(result.values) != len(names):
                self._fail(f"the world server on ROS domain {self.domain} did not tell its "
                           f"settings within {timeout:g} s")
            return [parameter_value_to_python(v) for v in result.values]
        finally:
            executor.shutdown()
            node.destroy_node()
