"""Speed of the exact Eq. QP solver against the SCIP reference, on the same random instances.

Instances are drawn like an environment reset (``lgtc.assign.instances.random_instances``):
K = 4 kinds, 2 kinds per consumer, 1 kind per agent. For each (N, M) both methods solve the
same instances one by one through ``lgtc.assign.solve_assignment`` (SCIP only the first
``--scip-instances`` of them, it is slow); the exact solver also solves the whole batch in one
call. Printed per size: median ms per instance, throughput, speedup on the common instances,
how many were proven optimal, and how many objectives disagree (rtol 1e-7, atol 1e-9).
Then the time-bounded solver (``method="bounded"``, issue 22): on the same (40, 10)
instances against the exact optimum (how often it finds it, its excess, and whether its lower
bound stays below the optimum), and alone at the sizes beyond the exact solver
(``--bounded-sizes``), with its proven relative gap. The last line is one JSON object.

    python benchmarks/assign_speed.py [--instances 200] [--scip-instances 100 30 10] [--seed 0]
        [--bounded-sizes 100 300 1000] [--time-limit 0.5] [--skip-scip]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from lgtc.assign import solve_assignment
from lgtc.assign.instances import random_instances
from lgtc.threads import set_threads

SIZES = ((10, 4), (20, 6), (40, 10))


def _time_each(so, de, dist, method: str, count: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Solve instances ``0 .. count-1`` one by one: (seconds [count], objective, proven)."""
    secs, objs, proven = np.zeros(count), np.zeros(count), 0
    for b in range(count):
        args = (so[b : b + 1], de[b : b + 1], dist[b : b + 1])
        t = time.perf_counter()
        res = solve_assignment(*args, method=method)
        secs[b] = time.perf_counter() - t
        objs[b] = float(res.objective[0])
        proven += int(res.optimal[0])
    return secs, objs, proven


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--instances", type=int, default=200, help="exact-solver instances per size")
    ap.add_argument(
        "--scip-instances", type=int, nargs=3, default=[100, 30, 10],
        help="SCIP instances for (10,4), (20,6), (40,10) (a prefix of the exact ones)",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bounded-sizes", type=int, nargs="*", default=[100, 300, 1000])
    ap.add_argument("--time-limit", type=float, default=0.5, help="bounded: seconds/instance")
    ap.add_argument("--skip-scip", action="store_true", help="only the bounded solver part")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    set_threads(1)
    print(f"# {platform.processor() or platform.machine()}, torch {torch.__version__}")
    # warm-up: loads (or compiles, once) the numba kernels, outside the timings
    w = [torch.from_numpy(x) for x in random_instances(rng, 2, 6, 3)]
    solve_assignment(*w)
    if not args.skip_scip:
        solve_assignment(*w, method="scip")
    solve_assignment(*w, method="bounded")

    summary: dict[str, float | int] = {}
    if not args.skip_scip:
        summary |= exact_vs_scip(rng, args)
    summary |= bounded_part(rng, args)
    print(json.dumps(summary))


def bounded_part(rng: np.random.Generator, args) -> dict:
    """The bounded solver against the exact optimum at (40, 10), then alone at larger sizes."""
    out: dict = {}
    count = min(args.instances, 50)
    so, de, dist = (torch.from_numpy(x) for x in random_instances(rng, count, 40, 10))
    ex = solve_assignment(so, de, dist, method="exact")
    secs = np.zeros(count)
    obj, low = np.zeros(count), np.zeros(count)
    for b in range(count):
        t = time.perf_counter()
        r = solve_assignment(so[b : b + 1], de[b : b + 1], dist[b : b + 1], method="bounded",
                             time_limit=args.time_limit)  # fmt: skip
        secs[b] = time.perf_counter() - t
        obj[b], low[b] = float(r.objective[0]), float(r.objective[0] - r.gap[0])
    opt = ex.objective.numpy()
    hit = int(np.isclose(obj, opt, rtol=1e-9).sum())
    excess = (obj - opt) / opt
    valid = bool((low <= opt * (1 + 1e-9)).all())
    print(f"\nbounded vs exact, (40, 10), {count} instances: optimum found {hit}/{count}, "
          f"excess median {np.median(excess):.2%} max {excess.max():.2%}, lower bound valid: "
          f"{valid}, gap median {np.median((obj - low) / obj):.2%}, "
          f"median {np.median(secs) * 1e3:.1f} ms")  # fmt: skip
    out |= {"bounded_hits_n40_m10": hit, "bounded_excess_max_n40_m10": float(excess.max()),
            "bounded_lower_valid_n40_m10": valid}  # fmt: skip
    for n in args.bounded_sizes:
        so, de, dist = (torch.from_numpy(x) for x in random_instances(rng, 3, n, n // 4))
        gaps, secs = [], []
        for b in range(3):
            t = time.perf_counter()
            r = solve_assignment(so[b : b + 1], de[b : b + 1], dist[b : b + 1], method="bounded",
                                 time_limit=args.time_limit)  # fmt: skip
            secs.append(time.perf_counter() - t)
            gaps.append(float(r.gap[0] / r.objective[0]))
        print(f"bounded, (N, M) = ({n}, {n // 4}), 3 instances: median {np.median(secs):.2f} s, "
              f"relative gap median {np.median(gaps):.2%} max {max(gaps):.2%}")  # fmt: skip
        out[f"bounded_s_n{n}"] = float(np.median(secs))
        out[f"bounded_rel_gap_n{n}"] = float(np.median(gaps))
    return out


def exact_vs_scip(rng: np.random.Generator, args) -> dict:
    """The exact solver against SCIP on ``SIZES`` (see the module doc)."""
    summary: dict[str, float | int] = {}
    total_disagree = 0
    for (n, m), n_scip in zip(SIZES, args.scip_instances, strict=True):
        count = max(args.instances, n_scip)
        so, de, dist = (torch.from_numpy(x) for x in random_instances(rng, count, n, m, 4, 2, 1))
        ex_s, ex_o, ex_p = _time_each(so, de, dist, "exact", count)
        t = time.perf_counter()
        batch = solve_assignment(so, de, dist)
        batch_s = time.perf_counter() - t
        assert np.allclose(batch.objective.numpy(), ex_o, rtol=1e-9, atol=1e-12)
        sc_s, sc_o, sc_p = _time_each(so, de, dist, "scip", n_scip)
        close = np.isclose(ex_o[:n_scip], sc_o, rtol=1e-7, atol=1e-9)
        disagree = int((~close).sum())
        total_disagree += disagree
        speedup = sc_s.sum() / ex_s[:n_scip].sum()
        tag = f"n{n}_m{m}"
        print(f"\n(N, M) = ({n}, {m}), K = 4, 2 kinds per consumer, 1 per agent")
        print(
            f"  exact: {count} instances, median {np.median(ex_s) * 1e3:.3f} ms, "
            f"p90 {np.quantile(ex_s, 0.9) * 1e3:.3f} ms, max {ex_s.max() * 1e3:.1f} ms, "
            f"{count / ex_s.sum():.0f} solves/s one by one, {count / batch_s:.0f} solves/s "
            f"as one batch; proven optimal {ex_p}/{count}"
        )
        print(
            f"  scip:  {n_scip} instances, median {np.median(sc_s) * 1e3:.1f} ms, "
            f"max {sc_s.max() * 1e3:.0f} ms, {n_scip / sc_s.sum():.2f} solves/s; "
            f"proven optimal {sc_p}/{n_scip}"
        )
        print(
            f"  speedup (SCIP time / exact time, same {n_scip} instances): {speedup:.0f}x; "
            f"objectives disagreeing: {disagree}/{n_scip}"
        )
        summary[f"speedup_vs_scip_{tag}"] = round(float(speedup), 1)
        summary[f"median_ms_{tag}"] = round(float(np.median(ex_s) * 1e3), 4)
        summary[f"scip_median_ms_{tag}"] = round(float(np.median(sc_s) * 1e3), 2)
        summary[f"exact_solves_per_s_{tag}"] = round(float(count / ex_s.sum()), 1)
        summary[f"exact_batch_solves_per_s_{tag}"] = round(float(count / batch_s), 1)
        summary[f"scip_instances_{tag}"] = n_scip
        summary[f"exact_proven_{tag}"] = ex_p
    summary["instances_disagreeing_with_scip"] = total_disagree
    return summary


if __name__ == "__main__":
    main()
