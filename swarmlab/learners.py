"""`./swarm learners`: what learners are installed (entry-point group `swarmlab.learners`),
each with its settings, their defaults and ranges, and the plug-ins that failed to load.

`--install PATH` installs plug-ins the one documented way: pip (`--no-deps --target`) into
`.learners/` (`toolchain.learners_dir`), which every `./swarm` command but the test suite has
on its PYTHONPATH, built from a copy of the source so that the source folder stays clean
(setuptools writes `build/` and `*.egg-info` beside the sources it builds). Not into the
venv: the suite's tests install plug-ins of their own and expect none there. Dependencies
are not installed (they would shadow the venv's pinned packages): the ones the venv lacks are
named. `--remove NAME` removes what `--install` put there. `--check NAME...` drives each
installed learner through a short run with random scans and reports every protocol violation
(`robot_agent.core.check`, as Gymnasium's `check_env`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path

from packaging.requirements import InvalidRequirement, Requirement

from robot_agent.core.learner import ENTRY_POINT_GROUP, broken_learners, learner, learners
from swarm_common.config import ConfigError
from swarm_common.params import field_specs
from swarmlab import toolchain

__all__ = ["check_learners", "install_learners", "list_learners", "remove_learners"]


def _module_of(spec_build: object) -> str:
    return getattr(spec_build, "__module__", "?")


def _batched(form: object) -> str:
    """How the leaderboard runs a learner on the batch engine (LearnerSpec.batched)."""
    if form is None:
        return "the generic driver"
    name = form if isinstance(form, str) else (
        f"{getattr(form, '__module__', '?')}:{getattr(form, '__qualname__', '?')}")
    return f"batched form {name}"


def list_learners(args: argparse.Namespace) -> int:
    try:
        return _list(args)
    except BrokenPipeError:  # e.g. | head: the reader left
        sys.stdout = open(os.devnull, "w")  # nothing more is written
        return 0


def _list(args: argparse.Namespace) -> int:
    try:
        chosen = {n: learner(n) for n in args.names} if args.names else learners()
    except ConfigError as exc:
        print(f"swarm learners: {exc}", file=sys.stderr)
        return 2
    if not chosen:
        print(f"no learners installed (entry-point group {ENTRY_POINT_GROUP}); run ./swarm setup")
        return 1
    for name, spec in chosen.items():
        print(f"{name}  ({_module_of(spec.build)})\n  {spec.summary}")
        if args.brief:
            continue
        channels = spec.channels(spec.settings())
        print(f"  curve: {spec.scoring.curve}; exchange channels: {channels or 'none'}; rescore: "
              f"{spec.scoring.rescore or 'no'}; on the batch engine: {_batched(spec.batched)}")
        print("  settings (--agent-set KEY=VALUE):")
        for f in field_specs(spec.settings):
            default = f.default if not isinstance(f.default, tuple) else list(f.default)
            bounds = f" {f.interval}" if f.interval else ""
            about = f.description.split(". ")[0]  # the first sentence
            print(f"    {f.name} = {default!r}{bounds}  {about}".rstrip())
        print()
    for name, why in broken_learners().items():
        if not args.names or name in args.names:
            print(f"{name}  (does not load: {why})")
    return 0


def _installed(target: Path) -> dict[str, metadata.Distribution]:
    """The distributions in `target` (by normalised name)."""
    found = metadata.distributions(path=[str(target)]) if target.is_dir() else []
    return {_norm(d.metadata["Name"]): d for d in found}


def _norm(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def _unmet(dist: metadata.Distribution) -> list[str]:
    """`dist`'s requirements (for this interpreter, no extras) that the venv does not meet."""
    unmet = []
    for text in dist.requires or []:
        try:
            req = Requirement(text)
        except InvalidRequirement:
            continue
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        try:
            have = metadata.version(req.name)
        except metadata.PackageNotFoundError:
            unmet.append(f"{req} (not installed)")
            continue
        if req.specifier and not req.specifier.contains(have, prereleases=True):
            unmet.append(f"{req} (the venv has {have})")
    return unmet


def install_learners(paths: list[str]) -> int:
    """Install the plug-ins whose source folders are `paths` into `learners_dir()`."""
    target = toolchain.learners_dir()
    sources = []
    for text in paths:
        src = Path(text).expanduser()
        if not (src / "pyproject.toml").is_file() and not (src / "setup.py").is_file():
            print(f"swarm learners --install {text}: expected a plug-in's source folder "
                  f"(with a pyproject.toml), e.g. examples/cma_es", file=sys.stderr)
            return 2
        sources.append(src.resolve())
    before = {n: d.version for n, d in _installed(target).items()}
    with tempfile.TemporaryDirectory(prefix="swarm-learners-") as tmp:
        copies = [str(shutil.copytree(src, Path(tmp) / src.name, ignore=shutil.ignore_patterns(
            "build", "*.egg-info", "__pycache__", ".pytest_cache"))) for src in sources]
        target.mkdir(parents=True, exist_ok=True)
        pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                              "--upgrade", "--disable-pip-version-check", "--target",
                              str(target), *copies], capture_output=True, text=True)
    if pip.returncode != 0:
        last = [line for line in pip.stderr.splitlines() if line.strip()][-1:] or ["?"]
        print(f"swarm learners --install: pip could not install {', '.join(paths)}: "
              f"{last[0].strip()}", file=sys.stderr)
        return 1
    code = 0
    for name, dist in sorted(_installed(target).items()):
        if before.get(name) == dist.version and name in before:
            continue
        names = sorted(ep.name for ep in dist.entry_points if ep.group == ENTRY_POINT_GROUP)
        print(f"installed {dist.metadata['Name']} {dist.version} into {target}: learner(s) "
              f"{', '.join(names) or 'none (no swarmlab.learners entry point)'}")
        for unmet in _unmet(dist):
            print(f"  needs {unmet}: add it to the venv (.venv/bin/pip install ...)",
                  file=sys.stderr)
            code = 1
    return code


def remove_learners(names: list[str]) -> int:
    """Remove the plug-ins `names` (distribution names) from `learners_dir()`."""
    target = toolchain.learners_dir()
    installed = _installed(target)
    unknown = [n for n in names if _norm(n) not in installed]
    if unknown:
        have = ", ".join(d.metadata["Name"] for d in installed.values()) or "none"
        print(f"swarm learners --remove {' '.join(unknown)}: not installed in {target} "
              f"(installed: {have})", file=sys.stderr)
        return 2
    for name in names:
        dist = installed[_norm(name)]
        label = f"{dist.metadata['Name']} {dist.version}"  # before its METADATA goes
        files = [(target / str(f)).resolve() for f in dist.files or []]
        for path in files:  # only what its RECORD lists, inside the folder
            if path.is_relative_to(target) and path.is_file():
                path.unlink()
        for folder in sorted({p.parent for p in files}, key=lambda p: -len(p.parts)):
            while folder != target and folder.is_relative_to(target) and folder.is_dir() \
                    and not any(folder.iterdir()):
                folder.rmdir()
                folder = folder.parent
        print(f"removed {label} from {target}")
    return 0


def check_learners(names: list[str]) -> int:
    """`--check`: check the installed learners `names` (`robot_agent.core.check`), each
    reported as "NAME: ok (...)" or one line per violation. 0: all pass; 1: a violation (or
    a plug-in that does not load); 2: a name that is not installed (nothing is checked)."""
    from robot_agent.core.check import check_learner

    names = list(dict.fromkeys(names))
    broken, installed = broken_learners(), learners()
    unknown = [n for n in names if n not in broken and n not in installed]
    if unknown:
        print(f"swarm learners --check {' '.join(unknown)}: not installed (installed: "
              f"{', '.join(installed) or 'none'})", file=sys.stderr)
        return 2
    code = 0
    for name in names:
        if name in broken:
            print(f"{name}: the plug-in: expected it to load as a LearnerSpec, found "
                  f"{broken[name]}", flush=True)
            code = 1
            continue
        try:
            report = check_learner(learner(name))
        except Exception as exc:  # the check itself must not end the others' checks
            why = " ".join(f"{type(exc).__name__}: {exc}".split())
            print(f"{name}: the check: expected it to run to the end, found {why}", flush=True)
            code = 1
            continue
        print("\n".join(report.lines()), flush=True)
        if not report.ok:
            code = 1
    return code
