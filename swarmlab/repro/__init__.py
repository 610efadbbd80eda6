"""`./swarm repro`: the paper's Table IV and figures, reproduced on the batch engine.

    ./swarm repro table4 [--runs N] [--rows KEY ...] [--seed S] [--out DIR] [--scale F]
                         [--jobs J] [--resume] [--report-only]
    ./swarm repro leaderboard [--learners NAME ...] [--robots 1 4] [--runs N] [--scale F]
    ./swarm repro ablation [--readings NAME|A+B ...] [--runs N] [--scale F] [--jobs J]

Pure numpy (the batch world and the learning cores); nothing here imports ROS.
"""

from __future__ import annotations

import argparse

__all__ = ["add_repro_arguments", "repro_main"]


def add_repro_arguments(parser: argparse.ArgumentParser) -> None:
    """The `repro` subcommands (the lab's CLI calls this with its `repro` parser)."""
    from swarmlab.repro.table4 import add_table4_arguments

    sub = parser.add_subparsers(dest="repro_command", required=True, metavar="WHAT")
    p = sub.add_parser("table4", help="the ten rows of Table IV (+ the Fig. 6 control "
                       "experiment), their statistics and Figs. 3-10")
    add_table4_arguments(p)
    from swarmlab.repro.leaderboard import add_leaderboard_arguments

    p = sub.add_parser("leaderboard", help="every installed learner under the paper's "
                       "protocol: final performance, curves, time to 90 %%, Mann-Whitney")
    add_leaderboard_arguments(p)
    from swarmlab.repro.ablation import add_ablation_arguments

    p = sub.add_parser("ablation", help="Table IV's rows under the readings the paper leaves "
                       "open, alone and combined (issue #15)")
    add_ablation_arguments(p)


def repro_main(args: argparse.Namespace) -> int:
    from swarmlab.repro.table4 import table4_main

    if args.repro_command == "table4":
        return table4_main(args)
    if args.repro_command == "leaderboard":
        from swarmlab.repro.leaderboard import leaderboard_main

        return leaderboard_main(args)
    if args.repro_command == "ablation":
        from swarmlab.repro.ablation import ablation_main

        return ablation_main(args)
    raise SystemExit(f"unknown repro command {args.repro_command!r}")
