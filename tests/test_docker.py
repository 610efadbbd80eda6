"""The container files, and the image and the compose project for real.

Always: the Dockerfile lints clean (hadolint); .dockerignore leaves out all that .gitignore
keeps out of git (a host's .venv, ros2_ws builds, runs/, caches) and .git; the compose
project is the parts of one run, read with the run's own parser and checks.

Where a Docker daemon answers (on CI always: .ci/run starts one and sets
SWARM_REQUIRE_DOCKER=1, which turns the skip into a failure): the image is built from a copy of
this checkout's working tree (git's files, committed or not, less what .gitignore ignores),
then from that copy with a host's leftovers planted in it (a .venv whose python3 does not exist
here, ros2_ws builds, runs/, .learners/, caches), the case of issue #24, where `COPY . .` put
the host's venv over the image's: the same image, in which `./swarm setup` is a no-op, with no
compiler, run by a user other than root. Then the compose project runs to completion, and the
world part's result.json has the numbers of the same run with `--part all` in one container
of the image. Base: python:3.11-slim-bookworm where it can be pulled, else the one
docker/base-from-debian.sh makes from Debian's packages (kept between test runs; remade when
the script changes). `SWARM_DOCKER_BASE=IMAGE` names another.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from swarmlab.spec import add_run_arguments, check, part_from_args, run_key, spec_from_args
from tests.docker_build import DOCKER, IMAGE, build, choose_base, copy_working_tree, docker, tail

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILE = ROOT / "docker" / "Dockerfile"
COMPOSE = ROOT / "docker" / "compose.yaml"
HADOLINT = Path(sys.executable).parent / "hadolint"

REQUIRED = os.environ.get("SWARM_REQUIRE_DOCKER") == "1"
# The compose run: its parts end by themselves within the lab's own deadlines (startup_timeout
# 120 s, lost_timeout 30 s, ...); 40-70 s on 2 loaded cores.
RUN_DEADLINE = 480.0  # s
MAX_IMAGE_BYTES = 3.0e9  # 2.0 GB now; issue #24's image with the host's .venv in it: 4.3 GB
# What a run learnt: every iteration's best, the final tests, the swarm's best, the counts.
NUMBERS = ("iterations", "final", "best_position", "evaluations_received",
           "evaluations_expected")
# A checkout that has run `./swarm demo` etc. has these beside its sources.
PLANTED_LINK = "/nonexistent/host/bin/python3.11"  # where the host venv's python3 points
LEFTOVERS: dict[str, str | None] = {
    ".venv/bin/python3": None,  # a symlink to the host's interpreter, not in the image
    ".venv/pyvenv.cfg": "home = /nonexistent/host/bin\n",
    ".venv/.swarm-stamp": "the host's venv\n",
    ".venv/lib/python3.11/site-packages/swarm_lab.pth": "/home/someone/lab\n",
    ".venv-plugin/pyvenv.cfg": "home = /nonexistent/host/bin\n",  # a second venv
    "ros2_ws/install/.swarm-stamp": "the host's build\n",
    "ros2_ws/build/CMakeCache.txt": "CMAKE_HOME_DIRECTORY=/home/someone/lab/msgs\n",
    "ros2_ws/log/latest_build": "\n",
    "runs/demo-host/result.json": "{}\n",
    ".learners/host_plugin.py": "\n",
    ".git/HEAD": "ref: refs/heads/host\n",
    "swarmlab/__pycache__/host.cpython-311.pyc": "not byte code\n",
    "examples/cma_es/build/lib/host.py": "\n",
    "examples/cma_es/swarmlab_cma_es.egg-info/PKG-INFO": "Name: host\n",
}


def test_dockerfile_lints_clean() -> None:
    out = subprocess.run([str(HADOLINT), str(DOCKERFILE)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def _patterns(path: Path) -> set[str]:
    lines = (line.strip() for line in path.read_text().splitlines())
    return {line for line in lines if line and not line.startswith("#")}


def _left_out(patterns: set[str], path: str) -> bool:
    """Whether .dockerignore `patterns` leave `path` out, as Docker reads them: a pattern
    matches the path or a folder above it; `*` and `?` within a name, `**` any folders."""
    regexes = [re.compile(re.escape(p).replace(r"\*\*/", "(.*/)?").replace(r"\*\*", ".*")
                          .replace(r"\*", "[^/]*").replace(r"\?", "[^/]")) for p in patterns]
    parts = path.split("/")
    prefixes = ["/".join(parts[:k]) for k in range(1, len(parts) + 1)]
    return any(r.fullmatch(prefix) for r in regexes for prefix in prefixes)


def test_dockerignore_leaves_out_what_git_ignores() -> None:
    """A path of every .gitignore pattern (at the root and, for a bare name, which git
    matches at any depth, in a sub-folder too) is out of the context, and so are .git and
    venvs of other names; the sources are in."""
    docker = _patterns(ROOT / ".dockerignore")
    assert not any(p.startswith("!") for p in docker), "re-included paths: check by hand"
    wanted = [".git/HEAD", ".venv-sb3/bin/python3", "venv/pyvenv.cfg"]
    for pattern in sorted(_patterns(ROOT / ".gitignore")):
        sample = pattern.rstrip("/").replace("*", "x")
        wanted += [f"{sample}/f"] + ([] if "/" in pattern.rstrip("/") else
                                     [f"examples/x/{sample}/f"])
    missing = [path for path in wanted if not _left_out(docker, path)]
    assert not missing, f".dockerignore does not leave out {missing}"
    sources = ["swarm", "swarmlab/toolchain.py", "msgs/swarm_msgs/msg/ProximityScan.msg",
               "tests/ros/runs.py", "requirements/py3.11.lock", "ros2_ws/.gitkeep"]
    assert [s for s in sources if _left_out(docker, s)] == []


def _run_args(command: list[str]) -> argparse.Namespace:
    assert command[0] == "run", command
    parser = argparse.ArgumentParser(prog="./swarm run")
    add_run_arguments(parser)
    return parser.parse_args(command[1:])


def _compose() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    return doc


def test_compose_is_the_parts_of_one_run() -> None:
    """One world part, agents parts that start every robot's agent once, one domain, one
    run (the fingerprint the world part publishes and the agents parts check), a lockstep
    PSO run with a seed, a run folder per part on the volume, every service a static peer."""
    doc = _compose()
    services = doc["services"]
    args = {name: _run_args(s["command"]) for name, s in services.items()}
    parts = {name: part_from_args(a) for name, a in args.items()}
    assert [n for n, p in parts.items() if p.name == "world"] == ["world"]
    robots = args["world"].robots
    started = sorted(i for n, p in parts.items() if p.name == "agents" for i in p.agents(robots))
    assert started == list(range(robots)), f"agents started: {started}"
    assert len({p.domain for p in parts.values()}) == 1 and parts["world"].domain is not None
    specs = {n: spec_from_args(a) for n, a in args.items()}
    keys = {run_key(spec, check(spec)) for spec in specs.values()}
    assert len(keys) == 1, f"the parts describe different runs: {keys}"
    config = check(specs["world"])
    assert config["server"]["clock"] == "lockstep" and specs["world"].algorithm == "pso"
    assert "--seed" in services["world"]["command"] and specs["world"].record is not None
    outs = {n: Path("/lab") / a.out for n, a in args.items()}
    assert len(set(outs.values())) == len(outs), outs
    for name, service in services.items():
        mounts = [Path(v.split(":")[1]) for v in service["volumes"]]
        assert any(m in outs[name].parents for m in mounts), f"{name}: {outs[name]} not kept"
        peers = service["environment"]["ROS_STATIC_PEERS"].split(";")
        assert sorted(peers) == sorted(services), f"{name}: ROS_STATIC_PEERS {peers}"
        assert service["networks"] == services["world"]["networks"]
    assert set(doc["networks"]) == set(services["world"]["networks"])


# --- the image and the compose project, with a Docker daemon ---------------------------------

def _compose_command() -> list[str] | None:
    """`docker compose` (the plugin), else Compose v1's `docker-compose` (Debian bookworm)."""
    if docker(["compose", "version"], "", check=False).returncode == 0:
        return [str(DOCKER), "compose"]
    v1 = shutil.which("docker-compose")
    return [v1] if v1 else None


@pytest.fixture(scope="module")
def compose() -> list[str]:
    """The compose command, once the daemon answers; else skip (fail with
    SWARM_REQUIRE_DOCKER=1)."""
    reason = None
    command = None
    if DOCKER is None:
        reason = "no docker command"
    else:
        info = docker(["info", "--format", "{{.ServerVersion}}"], "", check=False)
        if info.returncode != 0:
            reason = f"no Docker daemon answers: {tail(info, 1)}"
        else:
            command = _compose_command()
            if command is None:
                reason = "neither `docker compose` nor `docker-compose` is installed"
    if command is None:
        reason = reason or "no compose command"
        if REQUIRED:
            pytest.fail(f"SWARM_REQUIRE_DOCKER=1, but {reason}")
        pytest.skip(reason)
    return command


@pytest.fixture(scope="module")
def base(compose: list[str]) -> str:
    """The BASE build argument (`docker_build.choose_base`)."""
    return choose_base()


def _plant_leftovers(tree: Path) -> None:
    for name, text in LEFTOVERS.items():
        path = tree / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if text is None:
            path.symlink_to(PLANTED_LINK)
        else:
            path.write_text(text)


@pytest.fixture(scope="module")
def image(base: str, tmp_path_factory: pytest.TempPathFactory) -> str:
    """The image built from a copy of the working tree, and again with a host's leftovers
    in that copy: the same image (the .dockerignore leaves them out). Its tag."""
    tree = tmp_path_factory.mktemp("checkout")
    copy_working_tree(tree)
    t0 = time.monotonic()
    clean = build(tree, f"{IMAGE}:clean", base)
    t1 = time.monotonic()
    _plant_leftovers(tree)
    dirty = build(tree, f"{IMAGE}:dirty", base)
    print(f"\nbuilds: {t1 - t0:.0f} s clean, {time.monotonic() - t1:.0f} s with leftovers")
    assert dirty == clean, ("a checkout with a .venv, builds and runs/ gave another image "
                            "than a clean one: something of them got into the context")
    return f"{IMAGE}:dirty"


def test_the_image_is_set_up_small_and_not_root(image: str) -> None:
    size = int(docker(["image", "inspect", "-f", "{{.Size}}", image], "").stdout)
    print(f"\n{image}: {size / 1e9:.2f} GB")
    assert size < MAX_IMAGE_BYTES, f"{image} is {size / 1e9:.2f} GB"
    setup = docker(["run", "--rm", image, "setup"], "./swarm setup in the image")
    assert "everything is up to date" in setup.stdout + setup.stderr, tail(setup)
    out = docker(["run", "--rm", "--entrypoint", "/bin/sh", image, "-c",
                   "id -u; command -v gcc cc c++ make"], "a shell in the image", check=False)
    lines = out.stdout.split()
    assert lines[0] != "0", "the image runs as root"
    assert lines[1:] == [], f"a compiler in the image: {lines[1:]}"
    # None of the planted leftovers is in the image (it has a .venv and a stamp of its own).
    probe = ("import json, os, sys; left = json.loads(sys.argv[1]); print(' '.join(n for n, t in "
             "left.items() if (os.readlink(n) == t if os.path.islink(n) else os.path.isfile(n) "
             "and t is not None and open(n, errors='replace').read() == t)))")
    planted = {n: PLANTED_LINK if t is None else t for n, t in LEFTOVERS.items()}
    found = docker(["run", "--rm", "--entrypoint", "python3", image, "-c", probe,
                     json.dumps(planted)], "python3 in the image").stdout.split()
    assert found == [], f"the image has the host's {found}"


def _without(argv: list[str], flags: set[str]) -> list[str]:
    """argv less each of `flags` with its value."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in flags:
            skip = True
        else:
            out.append(a)
    return out


def _wait(containers: list[str], what: str, logs: list[str]) -> list[int]:
    """Exit codes of `containers` once every one has ended (`docker wait`); AssertionError
    after RUN_DEADLINE s, with the last lines that `logs` (a command) prints."""
    try:
        out = docker(["wait", *containers], what, timeout=RUN_DEADLINE)
    except AssertionError as exc:
        shown = docker(logs, "", check=False, cmd=[])
        raise AssertionError(f"{exc}\n{tail(shown, 40)}") from None
    return [int(c) for c in out.stdout.split()]


@pytest.fixture
def project(compose: list[str], image: str) -> Iterator[tuple[str, list[str], dict[str, str]]]:
    """A compose project of this test: its name, command and environment; `down -v`
    (containers, network, volume) however the test ends."""
    name = f"swarmlabtest{os.getpid()}"
    command = [*compose, "-p", name, "-f", str(COMPOSE)]
    env = {**os.environ, "SWARM_IMAGE": image}
    try:
        yield name, command, env
    finally:
        docker(["down", "-v", "--remove-orphans", "--timeout", "20"], f"compose down {name}",
                timeout=180, env=env, cmd=command)


def test_compose_parts_give_the_numbers_of_one_host(
        project: tuple[str, list[str], dict[str, str]], image: str, tmp_path: Path) -> None:
    name, command, env = project
    services = _compose()["services"]
    t0 = time.monotonic()
    docker(["up", "-d", "--no-build"], "compose up", timeout=300, env=env, cmd=command)
    ids = docker(["ps", "-q"], "compose ps", env=env, cmd=command).stdout.split()
    label = '{{index .Config.Labels "com.docker.compose.service"}}'
    names = [docker(["inspect", "-f", label, c], "").stdout.strip() for c in ids]
    assert sorted(names) == sorted(services), f"containers of services {names}"
    codes = dict(zip(names, _wait(ids, "the compose run",
                                  [*command, "logs", "--no-color", "--tail", "10"]),
                     strict=True))
    t1 = time.monotonic()
    world_id = ids[names.index("world")]
    docker(["cp", f"{world_id}:/lab/runs/compose", str(tmp_path / "compose")], "docker cp")

    # The reference: the same command with --part all, in one container of the image.
    reference = f"{name}-all"
    argv = _without(services["world"]["command"], {"--part", "--out", "--domain"})
    try:
        docker(["run", "-d", "--name", reference, image, *argv, "--out", "runs/all"],
                "docker run of the --part all reference")
        (code,) = _wait([reference], "the --part all run", [str(DOCKER), "logs", reference])
        docker(["cp", f"{reference}:/lab/runs/all", str(tmp_path / "all")], "docker cp")
    finally:
        docker(["rm", "-f", reference], f"docker rm {reference}", check=False)
    print(f"\ncompose run {t1 - t0:.0f} s, --part all run {time.monotonic() - t1:.0f} s")

    out = tmp_path / "compose"
    results = {n: json.loads((out / n / "result.json").read_text()) for n in services}
    whole = json.loads((tmp_path / "all" / "result.json").read_text())
    for part, result in [*results.items(), ("all", whole)]:
        assert result["status"] == "completed", (f"{part}: {result['status']}: "
                                                 f"{result.get('report')}")
    assert codes == dict.fromkeys(services, 0) and code == 0, f"exit codes {codes}, all {code}"
    world = results["world"]
    assert world["part"] == "world" and world["discovery"] == "subnet"
    assert whole["part"] == "all" and whole["discovery"] == "localhost"
    assert {k: world[k] for k in NUMBERS} == {k: whole[k] for k in NUMBERS}  # to the bit
    assert world["missed_commands"] == 0
    assert world["final"]["n"] == world["final"]["expected_n"]
    assert any((out / "world" / "bag").glob("*.mcap")), "the world part recorded no bag"
    for part in ("agents01", "agents23"):
        robots = [int(i) for i in _run_args(services[part]["command"]).robot_ids.split(",")]
        assert results[part]["robot_ids"] == robots, part
        assert results[part]["exit_codes"] == {f"agent_{i}": 0 for i in robots}, part
