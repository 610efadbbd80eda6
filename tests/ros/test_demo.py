"""`./swarm demo`: a recorded table Q-learning run of real processes that ends with the
untrained start beside what was learnt, and writes its pictures (small scale; the full demo,
which must learn, is `-m slow`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from swarmlab.cli import build_parser
from swarmlab.demo import DEMO_EPISODES, demo_report, run_demo

pytestmark = pytest.mark.ros


def _result(out: Path) -> dict:
    return json.loads((out / "result.json").read_text())


def test_small_demo_reports_untrained_and_learnt_and_writes_its_pictures(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert run_demo(str(out), seed=3, episodes=3, robots=2, evaluation_steps=40) == 0
    text = capsys.readouterr().out
    result = _result(out)
    assert result["status"] == "completed" and result["algorithm"] == "qlearn-table"
    assert result["evaluations_received"] == [3, 3] and result["bag"]
    first = result["episodes"][0]["per_robot"]  # the untrained start, measured in this run
    assert (f"untrained: {np.mean(first):.3f} +- {np.std(first):.3f} (n = 2, episode 0: "
            f"Q = 0") in text
    final = result["final"]
    assert f"learnt:    {final['mean']:.3f} +- {final['std']:.3f} (n = {final['n']}, " in text
    assert f"change:    {final['mean'] - np.mean(first):+.3f}" in text
    for name in ("learning_curve.png", "trajectories.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert str(out / name) in text
    assert "(episode 2, the learnt behaviour" in text  # the last episode's paths
    assert str(out / "final_episode.mp4") in text and (out / "final_episode.mp4").stat().st_size


def test_demo_report_without_a_bag() -> None:
    result = {"out": "/nowhere", "episodes": [{"per_robot": [0.2, 0.4]}], "bag": None,
              "final": {"mean": 0.7, "std": 0.05, "n": 4, "what": "mean reward of episodes "
                        "8-9 of every robot"}}
    text = demo_report(result)
    assert text.splitlines() == [
        "untrained: 0.300 +- 0.100 (n = 2, episode 0: Q = 0, softmax at T = 20, nearly random "
        "actions)",
        "learnt:    0.700 +- 0.050 (n = 4, mean reward of episodes 8-9 of every robot)",
        "change:    +0.400 (2.3 x the untrained reward): learnt"]


def test_demo_flags_and_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = build_parser().parse_args(["demo", "--episodes", "12", "--seed", "5"])
    assert (args.episodes, args.seed, args.robots, args.out) == (12, 5, 4, None)
    assert build_parser().parse_args(["demo"]).episodes == DEMO_EPISODES
    assert run_demo(str(tmp_path / "bad"), robots=0) == 2  # refused before anything starts
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "robots" in err
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_full_demo_learns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The demo as `./swarm demo` runs it: the learnt reward is far above the untrained."""
    out = tmp_path / "demo"
    assert run_demo(str(out)) == 0
    result = _result(out)
    untrained = float(np.mean(result["episodes"][0]["per_robot"]))
    assert result["final"]["mean"] > untrained + 0.15
    assert "): learnt" in capsys.readouterr().out
