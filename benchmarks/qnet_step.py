"""Cost of the network Q-learner's step: learner by learner against lanes, in the same run.

    ./swarm bench qnet_step [--learners 1 3 33 64 400] [--calls 2000] [--repeats 5]

For each batch size, CPU µs per call (this thread's: less disturbed by other processes than
wall time; median of ``--repeats`` rounds, the variants alternating within each round) of

- `qnet.act` and `qnet.update`, as an agent calls them;
- their compiled kernels alone, learner by learner on `qnet.QNetState`'s arrays
  (`qnet_kernel.q_values`, `qnet_kernel.learn`): the baseline;
- the same steps in the lanes layout with the state kept packed, as the batched Table IV
  runner keeps it (`qnet_kernel.q_values_lanes`, `qnet_kernel.learn_lanes`), and with the
  state packed and unpacked around every call (`qnet_kernel.pack` / `unpack`), which is
  what a lanes path behind `qnet.act` / `qnet.update` would pay.

The ratios are to the baseline (below 1: faster than learner by learner); see `qnet_kernel`'s
module doc for the choice they support.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from robot_agent.core import qnet, qnet_kernel

__all__ = ["main"]

def _per_call(fn: Callable[[], object], calls: int) -> float:
    """CPU µs per call of fn over `calls` calls."""
    start = time.thread_time()
    for _ in range(calls):
        fn()
    return 1e6 * (time.thread_time() - start) / calls


def _variants(n: int) -> list[tuple[Callable[[], object], Callable[[], object]]]:
    """(act-like, update-like) pairs: qnet, kernels one by one, lanes packed, lanes + packing."""
    params = qnet.QNetParams()
    rng = np.random.default_rng(n)
    shape = () if n == 1 else (n,)  # one robot's state has no batch dimension
    state = qnet.init(rng, params, shape)
    x, x_next = rng.random((2, n, 9))
    a = rng.integers(0, params.actions, n)
    r = rng.random(n)
    g, lr, k = params.gamma, params.learning_rate, params.backprop_repeats
    obs, obs_next, action, reward = (v.reshape((*shape, *v.shape[1:])) for v in (x, x_next, a, r))
    w1, b1, w2, b2 = (np.array(v) for v in qnet._flat(state))  # copies of the flat views
    alpha = state.alpha.reshape(-1).copy()
    q = np.empty((n, params.actions))
    pack, unpack = qnet_kernel.pack, qnet_kernel.unpack
    p1, p2, p3, p4 = (pack(v, n) for v in (w1, b1, w2, b2))
    px, px_next, pa, pr, palpha = (pack(v, n) for v in (x, x_next, a, r, alpha))
    pq = np.empty((qnet_kernel.chunks(n), params.actions, qnet_kernel.LANES))

    def act_packing() -> None:
        qnet_kernel.q_values_lanes(pack(w1, n), pack(b1, n), pack(w2, n), pack(b2, n),
                                   pack(x, n), 1.0 - g, pq)
        unpack(pq, n, out=q)

    def update_packing() -> None:
        l1, l2, l3, l4 = (pack(v, n) for v in (w1, b1, w2, b2))
        qnet_kernel.learn_lanes(l1, l2, l3, l4, pack(alpha, n), pack(x, n), pack(a, n),
                                pack(r, n), pack(x_next, n), g, lr, k)
        for view, values in zip((w1, b1, w2, b2), (l1, l2, l3, l4), strict=True):
            unpack(values, n, out=view)

    return [
        (lambda: qnet.act(rng, state, params, obs),
         lambda: qnet.update(state, params, obs, action, reward, obs_next)),
        (lambda: qnet_kernel.q_values(w1, b1, w2, b2, x, 1.0 - g, q),
         lambda: qnet_kernel.learn(w1, b1, w2, b2, alpha, x, a, r, x_next, g, lr, k)),
        (lambda: qnet_kernel.q_values_lanes(p1, p2, p3, p4, px, 1.0 - g, pq),
         lambda: qnet_kernel.learn_lanes(p1, p2, p3, p4, palpha, px, pa, pr, px_next, g, lr,
                                         k)),
        (act_packing, update_packing),
    ]


def _row(n: int, calls: int, repeats: int) -> list[float]:
    """Median µs per call: [act, update] of each variant of `_variants`, flattened."""
    fns = [fn for pair in _variants(n) for fn in pair]
    for fn in fns:  # compile (or load) and warm the caches
        for _ in range(20):
            fn()
    rounds: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for times, fn in zip(rounds, fns, strict=True):
            times.append(_per_call(fn, calls))
    return [statistics.median(t) for t in rounds]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="./swarm bench qnet_step")
    p.add_argument("--learners", type=int, nargs="+", default=[1, 3, 33, 64, 400])
    p.add_argument("--calls", type=int, default=2000,
                   help="calls per measurement (10x fewer per 10x more learners above 10)")
    p.add_argument("--repeats", type=int, default=5, help="rounds (median)")
    args = p.parse_args(argv)
    print("CPU µs per call; ratios to learner by learner (one)")
    print(f"{'':>8} {'qnet':>17} | {'kernels: one':>17} | {'lanes, packed':>27} | "
          f"{'lanes + pack per call':>27}")
    print(f"{'learners':>8} {'act':>8} {'update':>8} | {'q_values':>8} {'learn':>8} | "
          + " | ".join(f"{'q_values':>8} {'learn':>8} {'ratios':>9}" for _ in range(2)))
    for n in args.learners:
        calls = max(20, args.calls if n <= 10 else args.calls * 10 // n)
        act, update, q_one, l_one, q_lanes, l_lanes, q_pack, l_pack = _row(n, calls,
                                                                            args.repeats)
        print(f"{n:>8} {act:>8.1f} {update:>8.1f} | {q_one:>8.1f} {l_one:>8.1f} | "
              f"{q_lanes:>8.1f} {l_lanes:>8.1f} {q_lanes / q_one:>4.2f} {l_lanes / l_one:>4.2f}"
              f" | {q_pack:>8.1f} {l_pack:>8.1f} {q_pack / q_one:>4.2f} {l_pack / l_one:>4.2f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
