"""The one life of a node process (`python -m sim_server`, `python -m robot_agent`).

Every node process of the lab goes through the same stages, and each stage fails the same
way: one line on stderr that names the value or the other party, and an exit code.

1. settings: the flags, `--set` and `--params-file` parsed and checked before anything
   starts (`NodeProgram.configure`; a bad value is exit code 2);
2. start-up, under the watchdog (`swarm_common.watchdog`): ROS initialised with the ROS
   arguments, the node made (its ROS parameters applied: a bad one is exit 2), the
   program's own preparation (an agent's checkpoint resumed), and the check that no other
   live process already holds this one's liveliness topic (a second world on the domain, a
   second agent for a robot: exit 2);
3. serving (`NodeProgram.serve`), until done, stopped by a signal (exit 0) or failed: the
   failures a program names (`NodeProgram.failures`) end it with their exit code and one
   line; anything else raised while ROS is still up is a bug and shows its traceback;
4. shutdown, under the watchdog again (`NodeProgram.shut_down`: the last messages flushed,
   the publishers released), then the process ends with `os._exit`: what DDS still holds
   is never torn down (`swarm_ros.process.release_writers` says why).

A program says only what is its own; `run` is the rest.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from typing import Any

from swarm_common.config import ConfigError
from swarm_common.params import ros_arguments, split_ros_args

__all__ = ["NodeProgram", "one_line", "run"]


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name if it has none)."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


class NodeProgram:
    """What one kind of node process does in each stage of `run` (override what applies)."""

    prog = "node"  # the name its lines start with
    # What `configure` parsed (its --params-file goes to rcl), and the deadline of start-up
    # and of shutdown (s; 0: none).
    args: argparse.Namespace | None = None
    watchdog_timeout: float = 0.0

    @property
    def failures(self) -> Mapping[type[BaseException], int]:
        """Exceptions that end serving with an exit code and one line (`report`)."""
        return {}

    def configure(self, argv: list[str]) -> int | None:
        """Parse and check the settings (ConfigError for a bad one); an exit code to end
        here (e.g. after --describe-params), or None to go on."""
        raise NotImplementedError

    @property
    def params_file(self) -> str | None:
        """The --params-file the settings named (handed to rcl), if any."""
        return getattr(self.args, "params_file", None)

    def make_node(self) -> Any:
        """The node (ConfigError for a bad ROS parameter)."""
        raise NotImplementedError

    def discard(self, node: Any | None) -> None:
        """Release what start-up made when it fails (`node` None: it was never made)."""
        if node is not None:
            node.destroy_node()

    def prepare(self, node: Any) -> str | None:
        """Anything of the program's own before the rival check; a line to refuse with."""
        return None

    def alive_topic(self, node: Any) -> str:
        """The liveliness-only topic that only one live process may hold."""
        raise NotImplementedError

    def rival(self, node: Any, holders: list[str]) -> str:
        """The line that refuses to start while `holders` hold `alive_topic`."""
        raise NotImplementedError

    def started(self, node: Any) -> None:
        """Say that it serves (a log line)."""

    def serve(self, node: Any) -> int:
        """Serve until done or stopped; the exit code."""
        raise NotImplementedError

    def report(self, node: Any, exc: BaseException) -> None:
        """Say what ended serving with one of `failures` (default: one line on stderr)."""
        print(f"{self.prog}: {exc}", file=sys.stderr, flush=True)

    def shut_down(self, node: Any) -> None:
        """The last messages to their readers (bounded), then the node and ROS down."""
        raise NotImplementedError


def run(program: NodeProgram, argv: list[str] | None = None) -> int:
    """A node process's life (see the module's doc): its exit code."""
    argv, ros_args = split_ros_args(sys.argv[1:] if argv is None else argv)
    try:
        early = program.configure(argv)
        if early is not None:
            return early
        ros_args = ros_arguments(program.params_file, ros_args)
    except ConfigError as exc:
        print(f"{program.prog}: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from swarm_common.watchdog import Watchdog

    # Start-up and shutdown run under a deadline that holds even inside DDS's C code.
    dog = Watchdog(program.watchdog_timeout)
    started = dog.stage("startup", lambda: _start(program, ros_args))
    if isinstance(started, int):
        return started
    node = started
    failures = tuple(program.failures)
    code = 0
    try:
        code = program.serve(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except failures as exc:
        program.report(node, exc)
        code = next(c for kind, c in program.failures.items() if isinstance(exc, kind))
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut the context down while a call was under way: a clean stop.
    finally:
        dog.stage("shutdown", lambda: program.shut_down(node))
    from swarm_ros.process import leave

    leave(code)  # no teardown of what DDS still holds (`process.release_writers`)
    return code


def _start(program: NodeProgram, ros_args: list[str]) -> Any:
    """ROS, the node, the program's preparation, the rival check: the node, or an exit
    code (one line said)."""
    import rclpy

    from swarm_ros.process import init_node_process

    try:
        init_node_process(ros_args)
    except Exception as exc:  # rcl refused the ROS arguments (e.g. a bad parameters file)
        print(f"{program.prog}: ROS arguments {' '.join(ros_args)!r}: {one_line(exc)}",
              file=sys.stderr)
        return 2
    node = None
    try:
        node = program.make_node()
        problem = program.prepare(node)
        if problem is None:
            from swarm_ros import liveliness

            try:
                holders = liveliness.others_alive(node, program.alive_topic(node))
            except RuntimeError as exc:  # the watch could not look: start, and say so
                print(f"{program.prog}: no check for a rival: {exc}", file=sys.stderr)
                holders = []
            problem = program.rival(node, holders) if holders else None
    except ConfigError as exc:
        problem = str(exc)
    if problem is not None:
        print(f"{program.prog}: {problem}", file=sys.stderr)
        program.discard(node)
        rclpy.try_shutdown()
        return 2
    program.started(node)
    return node
