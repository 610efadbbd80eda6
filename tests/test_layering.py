"""The pure cores import and run with rclpy made unimportable; imports run one way (also the
"module:attr" strings that name code to load later), and no two modules import each other.

The packages, their layers and the pure cores are `swarm_common.layout`'s."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

from swarm_common.layout import LAYERS, PURE, PURE_MODULES, TOOLS, TOOLS_BASE

ROOT = Path(__file__).resolve().parent.parent
# A string that names code to import later: "package.module:attribute" (entry points, the
# learners' batched forms, Gymnasium's entry points).
LOAD_PATH = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*):[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*$")


def _modules(folder: str) -> list[str]:
    return [".".join(p.relative_to(ROOT).with_suffix("").parts)
            for p in sorted((ROOT / folder).rglob("*.py")) if p.name != "__main__.py"]


def test_pure_cores_work_without_rclpy() -> None:
    modules = [m for f in PURE for m in _modules(f)] + list(PURE_MODULES)
    code = (
        "import sys\n"
        "for name in ('rclpy', 'swarm_msgs', 'rosidl_runtime_py', 'std_msgs'):\n"
        "    sys.modules[name] = None  # any import of them now raises ImportError\n"
        "import importlib\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m.replace('.__init__', ''))\n"
        "import numpy as np\n"
        "from sim_server.world import WorldConfig\n"
        "from sim_server.world.pybullet_world import PyBulletWorld\n"
        "from robot_agent.core import braitenberg\n"
        "w = PyBulletWorld(WorldConfig(robots=2), seed=1)\n"
        "for _ in range(10):\n"
        "    w.step(braitenberg(np.full((2, 20), 0.5), w.proximity()))\n"
        "print('ok', len(sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found


def _load_paths(path: Path) -> set[str]:
    """The top-level packages that "module:attr" strings in `path` name."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            match = LOAD_PATH.match(node.value)
            if match:
                found.add(match.group(1).split(".")[0])
    return found


def test_imports_run_one_way() -> None:
    # msgs -> cores -> nodes -> orchestration: a lower layer never imports a higher one, nor
    # names one in a "module:attr" string (what it would import later).
    bad = []
    for package, level in LAYERS.items():
        for path in (ROOT / package).rglob("*.py"):
            for name in _imports(path):
                if LAYERS.get(name, -1) > level:
                    bad.append(f"{path.relative_to(ROOT)} imports {name}")
            for name in _load_paths(path):
                if LAYERS.get(name, -1) > level:
                    bad.append(f"{path.relative_to(ROOT)} names {name} in a 'module:attr' string")
    cores = [p for f in PURE for p in (ROOT / f).rglob("*.py")]
    ros = {"rclpy", "swarm_msgs", "swarm_ros", "std_msgs"}
    bad += [f"{p.relative_to(ROOT)} imports a ROS package" for p in cores
            if (_imports(p) | _load_paths(p)) & ros]
    assert not bad, bad


def test_the_string_check_sees_an_upward_path(tmp_path: Path) -> None:
    # What the check above relies on: it finds the strings a spec would hold.
    sample = tmp_path / "spec.py"
    sample.write_text('SPEC = dict(batched="swarmlab.repro.leaderboard:table4_pso")\n'
                      'NOT = "see swarmlab.repro: the experiments"\n')
    assert _load_paths(sample) == {"swarmlab"}


def _module_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (any import statement, anywhere in it), as
    the numba cache's dependency scan reads them (`jitcache.imported_files`)."""
    from swarm_common.jitcache import imported_files

    def name(path: Path) -> str:
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    graph: dict[str, set[str]] = {}
    for package in LAYERS:
        for path in (ROOT / package).rglob("*.py"):
            module = name(path)
            targets = {name(Path(f)) for f in imported_files(str(path), ROOT, tuple(LAYERS))}
            # A package's own __init__ is where its modules are found, not a dependency.
            graph[module] = {t for t in targets
                             if t != module and not module.startswith(t + ".")}
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_two_modules_import_each_other() -> None:
    # Also through TYPE_CHECKING or a function's own import: a circle is a definition in the
    # wrong file.
    assert _circles(_module_graph()) == []


def test_the_circle_check_finds_a_circle() -> None:
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _tool(module: str) -> str | None:
    return next((t for t in TOOLS if module == t or module.startswith(t + ".")), None)


def test_the_tools_are_packages_along_their_seams() -> None:
    # The bag tools, the environments, the experiments and the view import none of each other
    # and nothing of the orchestration: only the shared base below them.
    bad = []
    for module, targets in _module_graph().items():
        tool = _tool(module)
        if tool is None:
            continue
        for target in sorted(targets):
            if not target.startswith("swarmlab") or _tool(target) == tool:
                continue
            if target not in TOOLS_BASE:
                bad.append(f"{module} imports {target}")
    assert not bad, bad
