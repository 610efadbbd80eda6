"""The lab's image, built as `tests/test_docker.py` builds it: from a copy of this checkout's
working tree, on the official Python base where it can be pulled, else on the one
docker/base-from-debian.sh makes from Debian's packages (kept between runs; remade when the
script changes).

    ./swarm exec python -m tests.docker_build     # the base and the image, into Docker's cache

The test builds the image itself; run first (as `.ci/run` does, in the background while the
static checks and the SB3 example run), this leaves the base and every layer in Docker's
build cache, so that the test's builds find them (a layer is reused only where its inputs,
the files' contents included, are the same). Exit 0 with the image's id, 1 naming the step
that failed, 2 where no Docker daemon answers.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASE_SCRIPT = ROOT / "docker" / "base-from-debian.sh"
DOCKER = shutil.which("docker")
OFFICIAL_BASE = "python:3.11-slim-bookworm"
DEBIAN_BASE = "swarm-lab-base:bookworm"
BASE_LABEL = "org.swarm-lab.base-script"  # the script's digest, set by the script
IMAGE = "swarm-lab-test"
BUILD_TIMEOUT = 3600.0  # s, a first build: ~1 GB of wheels, the colcon build (6-12 min here)
BASE_TIMEOUT = 1800.0  # s, debootstrap (3-4 min here)


def tail(out: subprocess.CompletedProcess[str], lines: int = 15) -> str:
    text = (out.stdout or "") + (out.stderr or "")
    return "\n".join(text.strip().splitlines()[-lines:])


def docker(args: list[str], what: str, timeout: float = 120.0, check: bool = True,
           env: dict[str, str] | None = None, cmd: list[str] | None = None,
           ) -> subprocess.CompletedProcess[str]:
    """`docker ARGS` (or `cmd ARGS`), waited for up to `timeout` s; with `check`, an
    AssertionError naming `what` if it fails or outlives the timeout (then it is killed)."""
    argv = [*([str(DOCKER)] if cmd is None else cmd), *args]
    try:
        out = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{what}: `{' '.join(argv[:3])} ...` did not end within "
                             f"{timeout:.0f} s") from None
    if check and out.returncode != 0:
        raise AssertionError(f"{what} failed (exit {out.returncode}):\n{tail(out)}")
    return out


def choose_base() -> str:
    """The BASE build argument: `SWARM_DOCKER_BASE`, else the official Python image, else
    the Debian-made one (made now if it is missing or older than the script)."""
    named = os.environ.get("SWARM_DOCKER_BASE")
    if named:
        return named
    if docker(["image", "inspect", OFFICIAL_BASE], "", check=False).returncode == 0:
        return OFFICIAL_BASE
    if docker(["pull", "-q", OFFICIAL_BASE], "", timeout=600, check=False).returncode == 0:
        return OFFICIAL_BASE
    digest = hashlib.sha256(BASE_SCRIPT.read_bytes()).hexdigest()[:16]
    have = docker(["image", "inspect", "-f", f'{{{{index .Config.Labels "{BASE_LABEL}"}}}}',
                   DEBIAN_BASE], "", check=False)
    if have.returncode != 0 or have.stdout.strip() != digest:
        docker([DEBIAN_BASE], f"{OFFICIAL_BASE} cannot be pulled; docker/base-from-debian.sh",
               timeout=BASE_TIMEOUT, cmd=[str(BASE_SCRIPT)])
    return DEBIAN_BASE


def copy_working_tree(dest: Path) -> None:
    """This checkout as a user's working tree has it, without what git ignores, nor venvs
    of other names (folders with a pyvenv.cfg: never sources, maybe GBs; .dockerignore's
    `.venv*` and `venv*`, tested with the leftovers)."""
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], capture_output=True)
    assert listed.returncode == 0, f"git ls-files in {ROOT} failed: {listed.stderr.decode()}"
    names = sorted(set(listed.stdout.decode().split("\0")) - {""})
    venvs = tuple(f"{Path(n).parent}/" for n in names if Path(n).name == "pyvenv.cfg")
    for name in names:
        if name.startswith(venvs):
            continue
        src, target = ROOT / name, dest / name
        if not src.is_symlink() and not src.is_file():
            continue  # deleted in the working tree (or a submodule)
        target.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            target.symlink_to(os.readlink(src))
        else:
            shutil.copy2(src, target)


def build(context: Path, tag: str, base: str) -> str:
    """`docker build` of `context` as `tag` on `base`; the image's id."""
    docker(["build", "-f", str(context / "docker" / "Dockerfile"), "--build-arg",
            f"BASE={base}", "-t", tag, str(context)], f"docker build of {tag}",
           timeout=BUILD_TIMEOUT)
    return docker(["image", "inspect", "-f", "{{.Id}}", tag], "").stdout.strip()


def main() -> int:
    if DOCKER is None or docker(["info"], "", check=False).returncode != 0:
        print("docker_build: no Docker daemon answers; nothing built", file=sys.stderr)
        return 2
    start = time.monotonic()
    try:
        base = choose_base()
        made = time.monotonic()
        with tempfile.TemporaryDirectory(prefix="swarm-lab-image.") as tree:
            copy_working_tree(Path(tree))
            image = build(Path(tree), f"{IMAGE}:clean", base)
    except AssertionError as exc:
        print(f"docker_build: {exc}", file=sys.stderr)
        return 1
    print(f"docker_build: {IMAGE}:clean {image[:19]} on {base} (base {made - start:.0f} s, "
          f"image {time.monotonic() - made:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
