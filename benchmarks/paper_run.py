"""One paper-scale run over ROS 2 lockstep: wall time, real-time factor, final performance.

    ./swarm bench paper_run [--algorithm pso] [--robots 4] [--control cc] [--seeds 1 2]

PSO: 20 particles, 30 iterations, 20 s evaluations, 40 final tests (Table I): 6000 s of
simulated evaluation + 800 s of final tests with 4 robots. Q-learning: the paper's episodes.
Recorded with --record learning (as a user would, with a small bag) unless --no-record.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from swarmlab.run import RunSpec, execute

PAPER = {"pso-cc-1": 0.82, "pso-cd-1": 0.81, "pso-dd-1": 0.72, "pso-cc-4": 0.73,
         "pso-cd-4": 0.72, "pso-dd-4": 0.65, "qlearn-table-1": 0.72, "qlearn-table-4": 0.55,
         "qlearn-nn-1": 0.73, "qlearn-nn-4": 0.72}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench paper_run")
    p.add_argument("--algorithm", default="pso")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--control", default="cc")
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--out", default=None)
    p.add_argument("--no-record", action="store_true")
    args = p.parse_args(argv)
    key = (f"pso-{args.control}-{args.robots}" if args.algorithm == "pso"
           else f"{args.algorithm}-{args.robots}")
    out = Path(args.out or tempfile.mkdtemp(prefix="paper-run-"))
    agent_args = ["--control", args.control] if args.algorithm == "pso" else []
    print(f"{key}: paper mean {PAPER.get(key, float('nan')):.2f}; runs in {out}")
    print(f"{'seed':>5} {'final':>7} {'std':>6} {'wall s':>7} {'sim s':>7} {'RTF':>5} "
          f"{'misses':>6}")
    finals = []
    for seed in args.seeds:
        spec = RunSpec(args.algorithm, args.robots, seed, agent_args=agent_args,
                       record=None if args.no_record else "learning")
        r = execute(spec, out / f"s{seed}", progress=False)
        finals.append(r["final"]["mean"])
        print(f"{seed:>5} {r['final']['mean']:7.3f} {r['final']['std']:6.3f} "
              f"{r['wall_time_s']:7.0f} {r['sim_time_s']:7.0f} {r['real_time_factor']:5.1f} "
              f"{r['missed_commands']:6d}", flush=True)
    if len(finals) > 1:
        import numpy as np

        print(f"mean over {len(finals)} seeds: {np.mean(finals):.3f} +- {np.std(finals):.3f}")
    print(json.dumps({"key": key, "finals": finals}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
