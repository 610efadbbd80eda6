"""Every parser of settings, with any text, any bytes, any depth: a config, or one line.

The parsers: YAML from outside (`swarm_common.params_file.load_yaml`, the `--set` values and
`-p` values), ROS parameters files (`read_params_file`, any bytes), `KEY=VALUE` overrides
(`swarm_common.params.parse_overrides`), the configuration dataclasses (`from_mapping` of
`WorldConfig`, `ServerConfig`, `AgentConfig` and every installed learner's settings, any
YAML values), the nodes' command lines (`sim_server.configure.parse_settings`,
`robot_agent.configure.parse_settings`, with `--params-file` files of any bytes) and `./swarm
run`'s inputs (`swarmlab.spec`: `--world-set` / `--agent-set` and the flags, as
`run_from_args` checks them). The property, for each: the result is a valid configuration,
or a `ConfigError` (argparse: exit 2) whose message is one line and names what it refuses;
never any other exception.

Text comes as any unicode (lone surrogates included: argv bytes that are not UTF-8), YAML
dumped from any values (and then damaged), YAML-ish token soup, and nesting of any depth
(flow and block, up to 150 levels against the limit of 100).

Examples per property in the ci profile: 300 (load_yaml), 150 (nesting depth),
250 (parameters files), 150 (overrides), 300 (dataclasses), 150 (node command lines),
60 (./swarm run inputs).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import tempfile
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import event, example, given, settings
from hypothesis import strategies as st
from hypothesis.errors import InvalidArgument

from robot_agent.core.learner import learners
from robot_agent.settings import AgentConfig
from sim_server.settings import ServerConfig
from sim_server.world.config import WorldConfig
from swarm_common.config import ConfigError, from_mapping, one_line
from swarm_common.params import FieldSpec, field_specs, parse_overrides
from swarm_common.params_file import MAX_DEPTH, load_yaml, read_params_file
from tests.fuzz.profiles import examples

LEARNERS = tuple(spec.settings for _, spec in sorted(learners().items()))  # each one's settings
CLASSES = (WorldConfig, ServerConfig, AgentConfig, *LEARNERS)
FIELDS = sorted({f.name for c in CLASSES for f in dataclasses.fields(c)})

# --- what comes in ---------------------------------------------------------------------------
any_text = st.text(st.characters(exclude_categories=()), max_size=40)  # surrogates too
# integers beyond every double (and int64), of up to 401 digits
huge = st.tuples(st.integers(19, 400), st.sampled_from([1, -1])).map(lambda t: t[1] * 10**t[0])
scalars = (st.none() | st.booleans() | st.integers(-3, 30) | huge
           | st.floats() | st.floats(-2, 30) | st.text(max_size=12)
           | st.sampled_from(["pso", "qlearn-table", "qlearn-nn", "cc", "dd", "lockstep",
                              "realtime", "park", "remove", "state"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                      | st.dictionaries(st.sampled_from(FIELDS) | st.text(max_size=8), inner,
                                        max_size=4), max_leaves=12)


def _plausible(spec: FieldSpec) -> st.SearchStrategy[Any]:
    """Values a user would give the field: its default, values in and just around its
    range, its choices; so that a good share of the examples is a valid configuration."""
    options: list[st.SearchStrategy[Any]] = [st.just(spec.default)]
    lo = -10.0 if spec.low is None else spec.low
    hi = lo + 100.0 if spec.high is None else min(spec.high, lo + 10**6)
    if spec.hint is int:
        options.append(st.integers(int(lo) - 1, int(hi) + 1))
    elif spec.hint is float:
        options.append(st.floats(lo, hi) | st.integers(int(lo), int(hi)) | st.just(lo))
    elif spec.hint is bool:
        options.append(st.booleans())
    elif spec.name == "algorithm":
        options.append(st.sampled_from(sorted(learners())))
    elif typing.get_origin(spec.hint) is typing.Literal:
        options.append(st.sampled_from(typing.get_args(spec.hint)))
    elif typing.get_origin(spec.hint) is tuple:
        options.append(st.lists(st.floats(-1, 1) | st.integers(-1, 1), max_size=6))
    return st.one_of(options)


PLAUSIBLE = {s.name: _plausible(s) for c in CLASSES for s in field_specs(c)}


@st.composite
def settings_of(draw: st.DrawFn, *classes: type) -> dict[str, Any]:
    """A mapping of settings (of `classes`, or of any class): mostly known keys with
    plausible values, sometimes any value, an unknown key."""
    names = sorted({f.name for c in classes or CLASSES for f in dataclasses.fields(c)})
    out: dict[str, Any] = {}
    for _ in range(draw(st.integers(0, 4))):
        key = draw(st.sampled_from(names) | st.text(max_size=8)) if draw(
            st.integers(0, 9)) == 0 else draw(st.sampled_from(names))
        out[key] = draw(values) if draw(st.integers(0, 3)) == 0 or key not in PLAUSIBLE \
            else draw(PLAUSIBLE[key])
    return out


TOKENS = ["[", "]", "{", "}", ":", ": ", ",", "- ", "\n", "  ", "&a ", "*a", "!!int ",
          "!!python/object:os.system ", "!!binary ", "---\n", "...\n", "%YAML 1.1\n", "'", '"',
          "\\", "#", "? ", "|\n", ">\n", "a", "1", "-1", "1e400", "1" * 5000, ".nan", ".inf",
          "~", "0x1F", "0o17", "1_000", "2001-12-14", "=", "\t", "\x85", "\u2028", "\ufeff",
          "\x00", "\ud800", "<<: ", "ros__parameters", "world_server", "/**"]
token_soup = st.lists(st.sampled_from(TOKENS) | any_text, max_size=25).map("".join)


@st.composite
def dumped(draw: st.DrawFn, of: st.SearchStrategy[Any] = values) -> str:
    """YAML of any value, in flow or block style, maybe damaged (a slice replaced)."""
    try:
        text = yaml.safe_dump(draw(of), default_flow_style=draw(st.booleans()),
                              allow_unicode=draw(st.booleans()))
    except (yaml.YAMLError, ValueError):  # e.g. an integer of more than 4300 digits
        text = ""
    if text and draw(st.booleans()):
        a = draw(st.integers(0, len(text) - 1))
        b = draw(st.integers(a, min(len(text), a + 6)))
        text = text[:a] + draw(token_soup | any_text) + text[b:]
    return text


@st.composite
def nested(draw: st.DrawFn) -> tuple[str, int]:
    """(YAML text, its depth): flow lists or mappings, or block sequences, 0-150 deep."""
    depth = draw(st.integers(0, 150) | st.integers(MAX_DEPTH - 1, MAX_DEPTH + 2))
    style = draw(st.sampled_from(["flow-list", "flow-map", "block"]))
    if style == "flow-list":
        return "[" * depth + "1" + "]" * depth, depth
    if style == "flow-map":
        return "{a: " * depth + "1" + "}" * depth, depth
    return "- " * depth + "1", depth


yaml_text = any_text | token_soup | dumped()


def _depth(value: Any) -> int:
    if isinstance(value, (list, dict)):
        inner = value.values() if isinstance(value, dict) else value
        return 1 + max(map(_depth, inner), default=0)
    return 0


def _refused(exc: BaseException, *named: str) -> None:
    """`exc` is a ConfigError in one line that names (one of) `named`."""
    assert isinstance(exc, ConfigError), repr(exc)
    text = str(exc)
    assert len(text.splitlines()) == 1 and text.strip() == text, repr(text)
    assert any(one_line(n) in text for n in named), (named, text)


def _names_given(line: str, argv: list[str]) -> bool:
    """Whether the one line names (the start of) an argument, a flag's setting, or the key
    or value of a KEY=VALUE (vacuously true when every argument is blank)."""
    parts = [p for a in argv for p in (a, a.partition("=")[0].strip(), a.partition("=")[2],
                                        a.lstrip("-").replace("-", "_")) if p.strip()]
    return not parts or any(one_line(p[:20]) in line for p in parts)


def _event(text: str) -> None:
    """A Hypothesis event (statistics), also callable from the plain cases at the end."""
    try:
        event(text)
    except InvalidArgument:  # not inside a Hypothesis test
        pass


def _outcome(call: Callable[[], Any], label: str = "") -> tuple[Any, BaseException | None]:
    """(result, None) or (None, the ConfigError); the kind of outcome is a Hypothesis event
    (`--hypothesis-show-statistics` shows how often each came up)."""
    try:
        result = call()
    except ConfigError as exc:
        _event(f"{label}refused")
        return None, exc
    _event(f"{label}accepted")
    return result, None


# --- YAML --------------------------------------------------------------------------------------
@settings(max_examples=examples(300))
@given(yaml_text)
@example("!!int")  # found: IndexError from PyYAML's int constructor
@example("!!bool x")  # KeyError
@example("1" * 5000)  # ValueError: more digits than Python converts
@example("9\udf32")  # UnicodeEncodeError in libyaml (argv bytes that are not UTF-8)
def test_load_yaml_of_any_text(text: str) -> None:
    what = "--set key=value"
    value, exc = _outcome(lambda: load_yaml(text, what))
    if exc is not None:
        _refused(exc, what)
    else:  # what was accepted is within the limits
        assert _depth(value) <= MAX_DEPTH


@settings(max_examples=examples(150))
@given(nested())
def test_load_yaml_refuses_exactly_what_is_too_deep(case: tuple[str, int]) -> None:
    text, depth = case
    value, exc = _outcome(lambda: load_yaml(text, "the value"))
    if depth > MAX_DEPTH:
        assert exc is not None, f"depth {depth} accepted"
        _refused(exc, "the value")
        assert "nested" in str(exc)
    else:
        assert exc is None, exc
        assert _depth(value) == depth


# --- parameters files ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="fuzz-params-") as name:
        yield Path(name)


leaf = (st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=False) | st.text(max_size=6)
        | st.lists(st.integers(-5, 5), max_size=3) | st.lists(st.floats(-1, 1), max_size=3)
        | st.none() | st.lists(st.one_of(st.integers(0, 2), st.floats(0, 1)), max_size=3))
parameters = st.recursive(leaf, lambda inner: st.dictionaries(
    st.sampled_from(["poses_every", "seed", "gamma", "a", "b"]), inner, max_size=3),
    max_leaves=6)


@st.composite
def params_layout(draw: st.DrawFn) -> Any:
    """A ROS 2 parameters document: node or namespace sections (nested to any depth, up to
    120), each with ros__parameters, or something else where a section belongs."""
    inner = draw(settings_of() | parameters) if draw(st.integers(0, 3)) else draw(values)
    body: Any = {"ros__parameters": inner}
    for _ in range(draw(st.integers(1, 3) | st.integers(0, 120))):
        body = {draw(st.sampled_from(["world_server", "/**", "robot_0", "agent", "ns"])): body}
    return body if draw(st.integers(0, 5)) else draw(values)


file_bytes = st.one_of(
    st.binary(max_size=200), yaml_text.map(lambda t: t.encode("utf-8", "surrogatepass")),
    params_layout().map(lambda v: yaml.safe_dump(v).encode()), dumped(params_layout()).map(
        lambda t: t.encode("utf-8", "surrogatepass")))


def _check_layout(value: Any, keys: tuple[str, ...] = ()) -> None:
    """The layout `read_params_file` promises, checked independently."""
    assert isinstance(value, dict) and value, keys
    for key, sub in value.items():
        assert isinstance(key, str)
        if key == "ros__parameters":
            _check_parameters(sub)
        else:
            _check_layout(sub, (*keys, key))


def _check_parameters(value: Any) -> None:
    assert isinstance(value, dict)
    for key, v in value.items():
        assert isinstance(key, str)
        if isinstance(v, dict):
            _check_parameters(v)
            continue
        items = v if isinstance(v, list) else [v]
        assert len({type(x) for x in items}) <= 1 and all(
            type(x) in (bool, int, float, str) for x in items), v


@settings(max_examples=examples(250))
@given(file_bytes)
def test_params_file_of_any_bytes(folder: Path, data: bytes) -> None:
    path = folder / "params.yaml"
    path.write_bytes(data)
    value, exc = _outcome(lambda: read_params_file(str(path)))
    if exc is not None:
        _refused(exc, repr(str(path)))
    else:
        _check_layout(value)


# --- KEY=VALUE overrides and the dataclasses ------------------------------------------------
def _flow(value: Any) -> str:
    """`value` as one line of YAML (as a --set value is written)."""
    try:
        return yaml.safe_dump(value, default_flow_style=True, width=10**9).strip() \
            .removesuffix("...").strip()
    except (yaml.YAMLError, ValueError):
        return ""


def plausible_item(*classes: type) -> st.SearchStrategy[str]:
    """One KEY=VALUE, most often of a setting of `classes` (all if none)."""
    return settings_of(*classes).filter(bool).map(
        lambda m: next(f"{k}={_flow(v)}" for k, v in m.items()))


item = st.one_of(
    plausible_item(),
    st.tuples(st.sampled_from(FIELDS) | any_text, yaml_text).map("=".join),
    st.tuples(st.sampled_from(FIELDS), dumped()).map("=".join),
    st.tuples(st.sampled_from(["-", "--", "-1", " -"]), st.sampled_from(FIELDS),  # an option?
              yaml_text).map(lambda t: f"{t[0]}{t[1]}={t[2]}"),
    any_text)


@settings(max_examples=examples(150))
@given(st.lists(item, max_size=4), st.sampled_from(["--set", "--world-set", "--agent-set"]))
def test_overrides_of_any_items(items: list[str], flag: str) -> None:
    value, exc = _outcome(lambda: parse_overrides(items, flag))
    if exc is not None:
        _refused(exc, flag)
    else:
        assert set(value) == {i.partition("=")[0].strip() for i in items}


@settings(max_examples=examples(300))
@given(st.sampled_from(CLASSES), st.data())
def test_dataclasses_from_any_values(cls: type, data: st.DataObject) -> None:
    mapping = data.draw(settings_of(cls))
    config, exc = _outcome(lambda: from_mapping(cls, mapping))
    if exc is not None:
        _refused(exc, cls.__name__, *mapping)
        return
    assert isinstance(config, cls)
    for key, v in mapping.items():  # each value as given (ints as floats, lists as tuples)
        got = getattr(config, key)
        if isinstance(got, tuple):  # the tuples are of floats
            assert list(got) == [float(x) for x in v]
        elif isinstance(got, float):
            assert got == float(v)
        else:
            assert got == v and type(got) is type(v)


# --- the nodes' command lines ------------------------------------------------------------------
def _parse(parser: Callable[[list[str]], Any], argv: list[str]) -> tuple[Any, str]:
    """The parser's result, or "" and the one line it refused `argv` with."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            result = parser(argv)
        _event("accepted")
        return result, ""
    except SystemExit as exc:  # argparse
        _event("refused by argparse")
        assert exc.code == 2, (exc.code, err.getvalue())
        lines = err.getvalue().splitlines()
        assert len(lines) == 1, err.getvalue()
        return None, lines[0]
    except ConfigError as exc:
        _event("refused")
        assert not err.getvalue()
        assert len(str(exc).splitlines()) == 1, repr(str(exc))
        return None, str(exc)


@st.composite
def node_argv(draw: st.DrawFn, folder: Path, flags: list[str]) -> list[str]:
    argv: list[str] = []
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["set", "set", "flag", "flag", "params-file", "junk"]))
        if kind == "set":
            argv += ["--set", draw(item)]
        elif kind == "flag":
            flag = draw(st.sampled_from(flags))
            plausible = {"--clock": st.sampled_from(["lockstep", "realtime"]),
                         "--algorithm": st.sampled_from(["pso", "qlearn-table", "qlearn-nn"]),
                         "--control": st.sampled_from(["cc", "cd", "dd"]),
                         "--robot": st.integers(0, 4).map(str)}.get(
                             flag, st.integers(1, 6).map(str))
            argv += [flag, draw(plausible if draw(st.integers(0, 4)) else
                                st.integers(-2, 30).map(str) | any_text)]
        elif kind == "params-file":
            path = folder / f"node-{len(argv)}.yaml"
            path.write_bytes(draw(file_bytes))
            argv += ["--params-file", draw(st.just(str(path)) | st.sampled_from(
                [str(folder), "/dev/null", "/nonexistent/p.yaml", "a\0b"]))]
        else:  # a stray argument (not blank: argparse's "unrecognized arguments: " names it)
            argv.append(draw(any_text.filter(str.strip)))
    return argv


WORLD_FLAGS = ["--robots", "--clock", "--seed"]
AGENT_FLAGS = ["--robot", "--robots", "--algorithm", "--control", "--seed", "--iterations",
               "--particles", "--episodes"]


@settings(max_examples=examples(150))
@given(st.booleans(), st.data())
def test_node_command_lines(folder: Path, world: bool, data: st.DataObject) -> None:
    if world:
        from sim_server.configure import parse_settings
    else:
        from robot_agent.configure import parse_settings  # type: ignore[assignment]
    argv = data.draw(node_argv(folder, WORLD_FLAGS if world else AGENT_FLAGS))
    result, line = _parse(parse_settings, argv)
    assert result is not None or _names_given(line, argv), (argv, line)


# --- ./swarm run's inputs ----------------------------------------------------------------------
@st.composite
def run_argv(draw: st.DrawFn) -> list[str]:
    argv = ["--robots", str(draw(st.integers(1, 4) | st.integers(-1, 25)))]
    if draw(st.booleans()):
        argv += ["--algorithm", draw(st.sampled_from(["pso", "qlearn-table", "qlearn-nn"]))]
    for flag in ("--control", "--iterations", "--particles", "--episodes",
                 "--final-evaluations", "--evaluation-steps", "--seed"):
        if draw(st.integers(0, 4)) == 0:
            value = draw(st.sampled_from(["cc", "cd", "dd"])) if flag == "--control" else \
                str(draw(st.integers(1, 12) if draw(st.integers(0, 4)) else st.integers(-1, 0)))
            argv += [flag, value]
    for flag, classes in (("--world-set", (WorldConfig, ServerConfig)),
                          ("--agent-set", (AgentConfig, *LEARNERS))):
        for _ in range(draw(st.integers(0, 2))):  # the = form: the value may start with -
            plausible = draw(st.integers(0, 4)) > 0
            argv.append(f"{flag}={draw(plausible_item(*classes) if plausible else item)}")
    if draw(st.integers(0, 4)) == 0:
        argv += ["--record", draw(st.sampled_from(["all", "learning"]))]
    if draw(st.integers(0, 4)) == 0:
        argv += ["--part", "agents", "--domain", "7", "--robot-ids", draw(any_text | st.just(
            "0,1"))]
    return argv


@settings(max_examples=examples(60))
@given(run_argv())
def test_run_inputs(argv: list[str]) -> None:
    from swarmlab.spec import add_run_arguments, check, part_from_args, spec_from_args

    parser = argparse.ArgumentParser(prog="./swarm run")
    add_run_arguments(parser)
    args, line = _parse(parser.parse_args, argv)
    if args is None:
        assert line.startswith("./swarm run: ")
        return

    def checked() -> Any:  # as run_from_args does, before it starts anything
        spec = spec_from_args(args)
        config = check(spec)
        part_from_args(args)
        return config

    # (a SystemExit would be a node's own parser's: a line with the wrong prefix)
    config, exc = _outcome(checked, "checked: ")
    if exc is not None:
        _refused(exc, "")
        items = [a.partition("=")[2] for a in argv if a.startswith("--")] + argv
        assert _names_given(str(exc), items), (argv, str(exc))
    else:
        assert config["world"]["robots"] == args.robots
        assert len(config["expected_evaluations"]) == args.robots


# --- what the fuzzing found, kept as plain cases -----------------------------------------------
def test_found_by_fuzzing(folder: Path) -> None:
    from sim_server.configure import parse_settings
    from swarmlab.spec import add_run_arguments, check, spec_from_args

    # an integer beyond every double for a float: OverflowError
    _, exc = _outcome(lambda: from_mapping(WorldConfig, {"wheel_slip": 10**400}))
    assert exc is not None
    _refused(exc, "WorldConfig.wheel_slip")
    # a key or value with a newline: a message of two lines
    for argv in (["--set", "a\nb=1"], ["x\ny"]):  # an unknown key, a stray argument
        _, line = _parse(parse_settings, argv)
        assert line and "\\n" in line, line
    # --world-set=-x=1: the world's own parser refused "--set -x=1" (an option without its
    # value), in a line headed "sim_server:" that did not name it
    parser = argparse.ArgumentParser(prog="./swarm run")
    add_run_arguments(parser)
    args = parser.parse_args(["--robots", "1", "--world-set=-x=1"])
    _, exc = _outcome(lambda: check(spec_from_args(args)))
    assert exc is not None
    _refused(exc, "-x")
    # a parameters file of `!!int`: IndexError
    path = folder / "tagged.yaml"
    path.write_text("world_server: {ros__parameters: {seed: !!int }}")
    _, exc = _outcome(lambda: read_params_file(str(path)))
    assert exc is not None
    _refused(exc, repr(str(path)))
