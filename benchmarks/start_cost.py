"""What a process of the lab costs to start, in CPU seconds: the imports of a node and of a
`./swarm` command, each against its baseline in the same run.

    ./swarm bench start_cost [--repeats 5]

- bytecode: importing what an agent, a world and a run import, with the lab's environment
  (bytecode kept in `PYTHONPYCACHEPREFIX`, `swarmlab.toolchain.environment`) against the
  same with `PYTHONDONTWRITEBYTECODE=1` and no prefix (every module of the lab compiled
  from source again, as before the environment set one).
- parser: `./swarm run`'s command line built alone (`swarmlab.cli.build_parser("run")`)
  against every command's (`build_parser()`, which imports SciPy for `repro` and the rest).

Each figure is the median over `--repeats` fresh interpreters (user + system CPU of the
child, from `resource.getrusage`).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile

from swarmlab import toolchain

NODE = "import robot_agent.main, sim_server.node, swarmlab.run"
PARSER_ALL = "from swarmlab.cli import build_parser; build_parser()"
PARSER_RUN = "from swarmlab.cli import build_parser; build_parser('run')"


def _cpu(code: str, env: dict[str, str]) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-c", code], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _median(code: str, env: dict[str, str], repeats: int) -> float:
    _cpu(code, env)  # the first start writes the bytecode (and warms the page cache)
    return statistics.median(_cpu(code, env) for _ in range(repeats))


def main() -> int:
    parser = argparse.ArgumentParser(prog="./swarm bench start_cost")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="swarm-pycache-") as prefix:
        lab = toolchain.environment({**os.environ, "PYTHONPYCACHEPREFIX": prefix})
        old = {k: v for k, v in lab.items() if k != "PYTHONPYCACHEPREFIX"}
        old["PYTHONDONTWRITEBYTECODE"] = "1"
        rows = [("node imports, bytecode kept", _median(NODE, lab, args.repeats),
                 "node imports, compiled each start", _median(NODE, old, args.repeats)),
                ("./swarm run's parser alone", _median(PARSER_RUN, lab, args.repeats),
                 "every command's parser", _median(PARSER_ALL, lab, args.repeats))]
    print(f"{'CPU s':>7}  {'baseline':>8}  {'ratio':>5}  what (median of {args.repeats})")
    for what, value, base_what, base in rows:
        print(f"{value:7.3f}  {base:8.3f}  {value / base:5.2f}  {what} (baseline: {base_what})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
