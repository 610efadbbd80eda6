"""The `./swarm` command line: every subcommand, parsed fully before anything starts."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from swarmlab import toolchain

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


def test_workers() -> int:
    """Workers of the whole suite: one more than the cores, at most 4; `SWARM_TEST_WORKERS`
    if set (1: one process, no workers). The ROS tests spend about a third of their time
    waiting (discovery windows, the timeouts they test, processes that start and stop), so
    one worker per core left the cores idle a third of the time: on this project's 2-core
    machine, the same tree took 950 s with 2 workers and 764 s with 3
    (`./swarm bench suite_cpu -- -n 3 --dist loadfile`). More than that loads the machine
    past what the tests' start-up deadlines were sized for."""
    given = os.environ.get("SWARM_TEST_WORKERS")
    if given:
        return max(1, int(given))
    return min(4, (os.cpu_count() or 1) + 1)


def _cmd_test(args: argparse.Namespace) -> int:
    os.chdir(toolchain.ROOT)
    # The plug-ins a user installed are not the suite's: its tests install their own.
    mine = str(toolchain.learners_dir())
    os.environ["PYTHONPATH"] = os.pathsep.join(
        p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p and p != mine)
    extra = list(args.pytest_args)
    workers = test_workers()
    if not extra and workers > 1:
        # The whole suite: its files spread over workers, each file's tests on one worker
        # (a file's tests share fixtures and names, e.g. the multi-host test's namespaces).
        # The 15 slowest tests are listed at the end: where the suite's time goes.
        extra = ["-n", str(workers), "--dist", "loadfile", "--durations", "15"]
    if not args.pytest_args:
        # The whole suite: every kernel compiled once, before its processes start (with a
        # cold cache each of them would compile what it needs itself: `swarmlab.jitwarm`).
        from swarmlab.jitwarm import warm

        try:
            warm()
        except RuntimeError as exc:  # the tests that need the kernel will say what is wrong
            print(f"swarm test: {exc}; the tests compile as they go", file=sys.stderr)
    argv = [sys.executable, "-m", "pytest", *extra]
    os.execv(sys.executable, argv)
    return 0


def _cmd_lint(_args: argparse.Namespace) -> int:
    from swarmlab.lint import lint

    return lint()


def _cmd_run(args: argparse.Namespace) -> int:
    from swarmlab.run import run_from_args

    return run_from_args(args)


def _cmd_demo(args: argparse.Namespace) -> int:
    from swarmlab.demo import demo

    return demo(args)


def _cmd_topics(args: argparse.Namespace) -> int:
    from swarmlab.graph import list_topics

    return list_topics(args)


def _cmd_bag(args: argparse.Namespace) -> int:
    from swarmlab.bag.cli import bag_main

    return bag_main(args)


def _cmd_view(args: argparse.Namespace) -> int:
    from swarmlab.view.node import view_main

    return view_main(args)


def _cmd_teleop(args: argparse.Namespace) -> int:
    from swarmlab.teleop import teleop_main

    return teleop_main(args)


def _cmd_learners(args: argparse.Namespace) -> int:
    from swarmlab.learners import (
        check_learners,
        install_learners,
        list_learners,
        remove_learners,
    )

    if args.check:
        return check_learners([*args.check, *args.names])
    if args.install:
        return install_learners(args.install)
    if args.remove:
        return remove_learners(args.remove)
    return list_learners(args)


def _cmd_repro(args: argparse.Namespace) -> int:
    from swarmlab.repro import repro_main

    return repro_main(args)


def _cmd_bench(args: argparse.Namespace) -> int:
    import runpy

    sys.argv = [f"benchmarks.{args.name}", *args.bench_args]
    runpy.run_module(f"benchmarks.{args.name}", run_name="__main__")
    return 0


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command`, that subcommand's arguments only (the others
    are listed, without theirs): each subcommand's arguments import its modules (`repro`'s
    SciPy, `run`'s numba kernels, ...), seconds of CPU that every `./swarm` call, a run's
    parts and the suite's hundreds of them, would pay for commands it does not run."""

    def wanted(name: str) -> bool:
        return command is None or command == name

    parser = argparse.ArgumentParser(
        prog="./swarm",
        description="Swarm learning lab: distributed PSO and Q-learning of multi-robot "
        "obstacle avoidance on ROS 2 Jazzy and PyBullet.",
        epilog="setup, env and shell are handled before the venv exists: ./swarm setup | "
        "eval \"$(./swarm env)\" | ./swarm shell",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("test", help="run the test suite (pytest; extra arguments go to pytest; "
                       "without any, the whole suite on several workers)")
    p.add_argument("pytest_args", nargs=argparse.REMAINDER)
    p.set_defaults(handler=_cmd_test)

    p = sub.add_parser("lint", help="the static checks: ruff and mypy (a CI step of its own)")
    p.set_defaults(handler=_cmd_lint)

    p = sub.add_parser("run", help="a learning run: the world, one agent per robot, a recorder")
    if wanted("run"):
        from swarmlab.run import add_run_arguments

        add_run_arguments(p)
    p.set_defaults(handler=_cmd_run)

    p = sub.add_parser("demo", help="a short recorded 4-robot table Q-learning run that "
                       "learns, with its pictures (the README's main job)")
    if wanted("demo"):
        from swarmlab.demo import DEMO_EPISODES, DEMO_ROBOTS, DEMO_SEED

        p.add_argument("--out", default=None, help="run folder (default runs/demo-<time>)")
        p.add_argument("--seed", type=int, default=DEMO_SEED,
                       help=f"run seed (default {DEMO_SEED})")
        p.add_argument("--episodes", type=int, default=DEMO_EPISODES,
                       help=f"episodes of 20 s (default {DEMO_EPISODES}; it learns in about "
                       "12)")
        p.add_argument("--robots", type=int, default=DEMO_ROBOTS,
                       help=f"robots (default {DEMO_ROBOTS})")
    p.set_defaults(handler=_cmd_demo)

    p = sub.add_parser("topics", help="list the topics and types on a ROS domain")
    p.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: env)")
    p.add_argument("--wait", type=float, default=2.0, help="seconds of discovery (default 2)")
    p.set_defaults(handler=_cmd_topics)

    p = sub.add_parser("view", help="stream a running world to a browser (a page of ours, "
                       "and Foxglove over its WebSocket protocol)")
    if wanted("view"):
        from swarmlab.view.node import add_view_arguments

        add_view_arguments(p)
    p.set_defaults(handler=_cmd_view)

    p = sub.add_parser("teleop", help="drive a robot by hand from the keyboard (real-time "
                       "world; Twist on /robot_<i>/cmd_vel)")
    if wanted("teleop"):
        from swarmlab.teleop import add_teleop_arguments

        add_teleop_arguments(p)
    p.set_defaults(handler=_cmd_teleop)

    p = sub.add_parser("learners", help="the installed learners (plug-ins), with their "
                       "settings and defaults")
    p.add_argument("names", nargs="*", help="only these learners")
    p.add_argument("--brief", action="store_true", help="one line per learner")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--install", nargs="+", metavar="PATH", help="install plug-ins from "
                       "these source folders into .learners/ (the source stays clean; "
                       "their dependencies must be in the venv)")
    which.add_argument("--remove", nargs="+", metavar="NAME", help="remove these installed "
                       "plug-ins (distribution names, as --install printed them)")
    which.add_argument("--check", nargs="+", metavar="NAME", help="drive these installed "
                       "learners through a short run with random scans and report every "
                       "protocol violation (exit 1), as Gymnasium's check_env")
    p.set_defaults(handler=_cmd_learners)

    p = sub.add_parser("bag", help="inspect, plot, export, re-score or repair a run's bag")
    if wanted("bag"):
        from swarmlab.bag.cli import add_bag_arguments

        add_bag_arguments(p)
    p.set_defaults(handler=_cmd_bag)

    p = sub.add_parser("repro", help="reproduce the paper's Table IV on the batch engine")
    if wanted("repro"):
        from swarmlab.repro import add_repro_arguments

        add_repro_arguments(p)
    p.set_defaults(handler=_cmd_repro)

    p = sub.add_parser("bench", help="run a benchmark from benchmarks/ (e.g. lockstep)")
    p.add_argument("name", help="benchmark module under benchmarks/")
    p.add_argument("bench_args", nargs=argparse.REMAINDER)
    p.set_defaults(handler=_cmd_bench)
    return parser


def main(argv: list[str]) -> int:
    if argv[:1] == ["test"]:  # everything after `test` is pytest's, flags included
        return _cmd_test(argparse.Namespace(pytest_args=argv[1:]))
    if argv[:1] == ["bench"] and len(argv) > 1 and not argv[1].startswith("-"):
        return _cmd_bench(argparse.Namespace(name=argv[1], bench_args=argv[2:]))
    command = argv[0] if argv and not argv[0].startswith("-") else None
    args = build_parser(command).parse_args(argv)
    handler: Handler = args.handler
    return handler(args)
