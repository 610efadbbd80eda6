"""Set-up: idempotent, rebuilds what changed, clear errors for bad interpreters and registries."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from swarmlab import toolchain

ROOT = toolchain.ROOT


def _system_python() -> str:
    # ./swarm runs with the machine's interpreter, not the venv's.
    return shutil.which("python3", path=os.environ["PATH"].split(os.pathsep, 1)[-1]) or "python3"


def test_second_setup_is_a_no_op() -> None:
    stamps = [toolchain.venv_dir() / ".swarm-stamp", ROOT / "ros2_ws/install/.swarm-stamp"]
    before = [p.stat().st_mtime_ns for p in stamps]
    out = subprocess.run([str(ROOT / "swarm"), "setup"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert "everything is up to date" in out.stdout
    assert [p.stat().st_mtime_ns for p in stamps] == before


def test_a_changed_message_file_is_rebuilt(tmp_path, monkeypatch) -> None:
    copy = tmp_path / "repo"
    shutil.copytree(ROOT / "msgs", copy / "msgs")
    shutil.copytree(ROOT / "requirements", copy / "requirements")
    monkeypatch.setattr(toolchain, "ROOT", copy)
    before = toolchain._msgs_fingerprint()
    assert toolchain._msgs_fingerprint() == before  # stable
    msg = copy / "msgs/swarm_msgs/msg/WheelSpeeds.msg"
    msg.write_text(msg.read_text() + "\n# a comment\n")
    assert toolchain._msgs_fingerprint() != before


@pytest.mark.parametrize("version", [(3, 9), (3, 14), (2, 7)])
def test_unsupported_interpreters_are_refused(version) -> None:
    with pytest.raises(toolchain.SetupError) as err:
        toolchain.check_python(version)
    text = str(err.value)
    assert f"Python {version[0]}.{version[1]} is not supported" in text
    assert "3.10 to 3.13" in text and "SWARM_PYTHON" in text


def test_exactly_the_supported_interpreters_pass() -> None:
    passed = []
    for version in [(3, minor) for minor in range(6, 17)]:
        try:
            toolchain.check_python(version)
        except toolchain.SetupError:
            continue
        passed.append(version)
    assert passed == [(3, 10), (3, 11), (3, 12), (3, 13)]


def test_unreachable_registry_names_what_failed(tmp_path) -> None:
    env = {**os.environ, "SWARM_VENV": str(tmp_path / "venv"), "PIP_CONFIG_FILE": os.devnull,
           "PIP_INDEX_URL": "http://127.0.0.1:9/simple", "PIP_FIND_LINKS": "",
           "PIP_EXTRA_INDEX_URL": "", "PIP_RETRIES": "0", "PIP_TIMEOUT": "5"}
    env.pop("VIRTUAL_ENV", None)
    out = subprocess.run([_system_python(), str(ROOT / "swarm"), "setup"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert "package registry could not be reached" in out.stderr
    assert "PIP_INDEX_URL" in out.stderr  # what to do
    assert "pip install failed" in out.stderr  # what failed


def test_env_prints_a_sourceable_environment() -> None:
    out = subprocess.run([str(ROOT / "swarm"), "env"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    names = {line.split("=", 1)[0].removeprefix("export ") for line in out.stdout.splitlines()}
    assert {"PATH", "LD_LIBRARY_PATH", "PYTHONPATH", "AMENT_PREFIX_PATH"} <= names
    check = subprocess.run(["bash", "-c", f'eval "$({ROOT}/swarm env)"; cd /; python -c '
                            '"import rclpy, swarm_msgs.msg, sim_server, robot_agent"'],
                           capture_output=True, text=True, timeout=60,
                           env={"PATH": os.environ["PATH"], "HOME": os.environ.get("HOME", "/")})
    assert check.returncode == 0, check.stderr
    assert sys.version_info[:2] >= (3, 10)


def test_the_labs_processes_keep_bytecode_in_the_cache_not_the_tree(tmp_path) -> None:
    # Where PYTHONDONTWRITEBYTECODE is set (CI's machines), a process of the lab still keeps
    # the bytecode of what it imports, in the lab's cache: the next start does not compile.
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "some_module.py").write_text("VALUE = 3\n")
    base = {k: v for k, v in os.environ.items() if k != "PYTHONPYCACHEPREFIX"}
    base.update(PYTHONDONTWRITEBYTECODE="1", XDG_CACHE_HOME=str(tmp_path / "cache"))
    env = toolchain.environment(base)
    assert "PYTHONDONTWRITEBYTECODE" not in env
    done = subprocess.run([sys.executable, "-c", "import some_module"], cwd=tmp_path / "src",
                          env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    mirror = tmp_path / "cache" / "swarm-lab" / "pycache" / str(tmp_path / "src").lstrip("/")
    assert [p.name for p in mirror.glob("some_module.*.pyc")], list(tmp_path.rglob("*.pyc"))
    assert not (tmp_path / "src" / "__pycache__").exists()
    # Elsewhere (the Docker image, compiled at build) Python's own __pycache__ serves.
    base.pop("PYTHONDONTWRITEBYTECODE")
    assert "PYTHONPYCACHEPREFIX" not in toolchain.environment(base)
