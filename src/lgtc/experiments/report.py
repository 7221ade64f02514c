"""The Markdown reproduction report, rendered from the experiments' JSON (no computation)."""

from __future__ import annotations

import os
from pathlib import Path

PAPER = {
    "fig4": "Paper Fig. 4 (learning curves, mean and std over seeds): LGTC-IPPO reaches the "
    "highest mean reward with a std of about 0.2 at the end of training; VDN and QMIX stop "
    "improving early; MOMAPPO and IPPO come closer, MOMAPPO with a high variance.",
    "fig5": "Paper Fig. 5 (10 trials per size, policy trained at N = 10, M = 4): the expert "
    "stays about flat around 4-4.5 as N grows; LGTC-IPPO is always below it and drops "
    "faster, below 3 for N > 30. As M varies the expert is about flat, LGTC-IPPO lower but "
    "with the same pattern, reaching the expert at M = 10 with a high variance.",
    "fig3": "Paper Fig. 3: the agents' rewards cluster into similar values for the groups "
    "that form to serve the consumers (consumer areas drawn scaled by demand).",
    "fig67": "Paper Figs. 6-7 (5 drones, 3 tasks, one persistent battery each): at 50 s "
    "(55 s in the text) one drone's battery is drained and it lands; a drone of another "
    "sub-team moves to the uncovered task, the new allocation being complete by about 90 s "
    "(35-40 s after the drain); the value network's states (normalized projection on the "
    "unit vector) settle on a new set of cluster equilibria.",
}
SCALE_NOTE = (
    "Absolute returns are not comparable with the paper's numbers: the reward terms and gains "
    "are this project's (docs/semantics.md §2) and the paper does not give its gains; compare "
    "the trends and the gap to the expert."
)


def _f(v: object, nd: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def _pm(r: dict, key: str) -> str:
    return f"{_f(r.get(key))} ± {_f(r.get(key + '_std'))}"


def fixed_label(fixed: dict) -> str:
    """What a sweep holds fixed, in words: 'M = 4', 'N = 10', 'M = N / 4' (``consumers_per_agent``
    0.25) or 'M = 0.3 N'."""
    parts = []
    for k, v in fixed.items():
        if k == "consumers_per_agent":
            inv = 1 / v
            parts.append(
                f"M = N / {round(inv)}" if abs(inv - round(inv)) < 1e-9 else f"M = {v:g} N"
            )
        else:
            parts.append(f"{'M' if k == 'n_consumers' else 'N'} = {v}")
    return ", ".join(parts)


def _img(root: Path, path: Path, alt: str) -> str:
    if not path.is_file():
        return f"*(figure {path.name} missing)*"
    return f"![{alt}]({os.path.relpath(path, root).replace(os.sep, '/')})"


def _scaling(d: dict, root: Path) -> list[str]:
    out = [_img(root, root / "scaling" / "scaling_return.png", "return per agent vs N and M"), ""]
    out.append(f"*{PAPER['fig5']}* {SCALE_NOTE}")
    out.append("")
    out.append(_img(root, root / "scaling" / "scaling_demand.png", "demand satisfied vs N and M"))
    out.append("")
    out.append(
        "*Demand satisfied (the metric of docs/semantics.md §7; the paper reports only the reward).*"
    )
    method = d["method"]
    for s in d["sweeps"].values():
        x = "N" if s["x"] == "n_agents" else "M"
        fixed = fixed_label(s["fixed"])
        out += ["", f"**Sweep over {x} ({fixed}), {d['trials']} trials per size**", ""]
        # a method's row of each size it ran at (the expert skips sizes above
        # ``expert_max_agents``: '-')
        rows = {n: {r[s["x"]]: r for r in rs} for n, rs in s["methods"].items()}
        names = list(rows)
        head = f"| {x} | " + " | ".join(f"{n} return/agent | {n} demand sat." for n in names)
        out += [head + " | expert exact (fraction) |", "|" + "---|" * (2 * len(names) + 2)]
        for v in s["values"]:
            cells = []
            for n in names:
                r = rows[n].get(v)
                cells += (
                    [_pm(r, "return_per_agent"), _pm(r, "demand_satisfied")] if r else ["-"] * 2
                )
            ex = rows.get("expert", {}).get(v) or rows[method][v]
            out.append(
                f"| {v} | " + " | ".join(cells) + f" | {_f(ex['assign_optimal_fraction'])} |"
            )
    out += ["", f"Smallest fraction of proven-optimal Eq. QP assignments over all runs: "
            f"{_f(d.get('assign_optimal_fraction_min'))} (the env's '{d['assign_solver']}' solver)."]  # fmt: skip
    return out


def _clustering(d: dict, root: Path) -> list[str]:
    out = [_img(root, root / "clustering" / "clustering_rewards.png", "reward clustering"), ""]
    out += [f"*{PAPER['fig3']}*", ""]
    if (root / "clustering" / "clustering_states.png").is_file():
        out += [_img(root, root / "clustering" / "clustering_states.png", "state clustering"), ""]
        out += ["*Value-network LGTC state of each agent over the episode, normalized "
                "projection on a fixed unit vector, coloured by served consumer.*", ""]  # fmt: skip
    if d.get("state_note"):
        out += [f"Note: {d['state_note']}.", ""]
    out += [
        f"Episode: seed {d['seed']}, N = {d['n_agents']}, M = {d['n_consumers']}, "
        f"{d['steps']} steps; {d['n_groups']} groups by served consumer; demand satisfied "
        f"{_f(d['demand_satisfied'])}.",
        "",
        "| clustering (k = number of groups) | ARI vs served-consumer groups | ARI vs Eq. QP assignment | largest cosine distance between agents |",
        "|---|---|---|---|",
        f"| rewards, mean of the last {d['reward_window']} steps (1-D, widest gaps) | "
        f"{_f(d['ari_reward'])} | {_f(d['ari_reward_vs_assignment'])} | - |",
    ]
    for name in ("value", "policy"):
        if f"ari_{name}_state" in d:
            out.append(
                f"| final {name}-network states (average linkage, cosine) | "
                f"{_f(d[f'ari_{name}_state'])} | {_f(d[f'ari_{name}_state_vs_assignment'])} | "
                f"{d.get(f'{name}_state_spread', float('nan')):.2e} |"
            )
    out += ["", "ARI = 1: the same partition; about 0: no better than chance. A largest cosine "
            "distance near 0 means the states have not separated: their ARI is then noise."]  # fmt: skip
    return out


def _discharge(d: dict, root: Path) -> list[str]:
    out = [_img(root, root / "discharge" / "discharge_snapshots.png", "discharge snapshots"), ""]
    out += [f"*{PAPER['fig67']}* Shown: before the drain, just after, the end.", ""]
    out += [_img(root, root / "discharge" / "discharge_states.png", "cluster states over time"), ""]  # fmt: skip
    out += ["*Top: value-network states (Fig. 7), drain marked by the dotted line; bottom: "
            "consumers left uncovered over time.*", ""]  # fmt: skip
    if d.get("state_note"):
        out += [f"Note: {d['state_note']}.", ""]
    out += [
        f"Scenario: N = {d['n_agents']}, M = {d['n_consumers']}, battery = kind "
        f"{d['battery_kind']} of K = {d['n_kinds']} (modes {d['kind_modes']}), demand "
        f"{d['demand']} per consumer, supply {d['supply']} per agent; drain at "
        f"{d['drain_time_s']:g} s, episode {d['duration_s']:g} s; policy "
        f"{'with' if d['cbf'] else 'without'} the CBF filter; re-covered means covered for "
        f"{d['hold_s']:g} s.",
        "",
        "| method | drained agent (rule) | coverage lost | reallocation time | agents that changed consumer | demand satisfied | collisions |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in d["runs"].items():
        t = r["reallocation_time_s"]
        rt = "never (not re-covered)" if t is None else f"{t:.2f} s"
        out.append(
            f"| {name} | {r['drained_agent']} ({r['rule']}) | {r['coverage_lost']} | {rt} | "
            f"{r.get('switched_agents', 'n/a')} | {_f(r['demand_satisfied'])} | {r['collisions']} |"
        )
    return out


def _compare(meta: dict | None, root: Path) -> list[str]:
    c = (meta or {}).get("compare") or {}
    if c.get("status") != "ok":
        return [f"Not included: {c.get('note', 'the compare step did not run')}.", "",
                f"*{PAPER['fig4']}*"]  # fmt: skip
    out = [_img(root, Path(p), Path(p).stem) for p in c["figures"]] or ["*(no figure produced)*"]
    out += ["", f"*{PAPER['fig4']}* ({c['note']})"]
    if c.get("table"):
        out += ["", "Final evaluation per method (mean ± std over seeds):", "", c["table"].strip()]
    return out


def render_report(data: dict, root: Path) -> str:
    """The report's Markdown from ``{"reproduce", "scaling", "clustering", "discharge"}``
    results dicts (None where missing); links are relative to ``root``."""
    meta = data.get("reproduce")
    lines = ["# LGTC-IPPO: reproduction of the paper's evaluations", ""]
    if meta:
        b, w = meta["budget"], meta["wall_s"]
        lines += [
            f"- checkpoint: `{meta['checkpoint']}`",
            f"- budget: {'quick' if meta['quick'] else 'full (paper)'}: {b['trials']} trials "
            f"per size, N in {b['agents']}, M in {b['consumers']}, discharge episode "
            f"{b['duration_s']:g} s (drain at {b.get('drain_time_s', 50.0):g} s); seed {meta['seed']}",
            f"- machine: {meta['machine']}, {meta['threads']} torch thread(s); {meta['date']}",
            "- wall time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in w.items()),
        ]
    sections = (
        ("1. Learning comparison (paper Fig. 4)", lambda: _compare(meta, root)),
        ("2. Scaling against the expert (paper Fig. 5)", lambda: _scaling(data["scaling"], root)),
        ("3. Reward and state clustering (paper Fig. 3)", lambda: _clustering(data["clustering"], root)),
        ("4. Discharging scenario (paper Figs. 6-7)", lambda: _discharge(data["discharge"], root)),
    )  # fmt: skip
    keys = (None, "scaling", "clustering", "discharge")
    for (title, body), key in zip(sections, keys):
        lines += ["", f"## {title}", ""]
        if key is not None and not data.get(key):
            lines.append(f"*Not run: no {key}/results.json under {root}.*")
            continue
        lines += body()
    if data.get("scaling"):
        lines += ["", "---", f"Method: {data['scaling']['method']} (deterministic policy)."]
    return "\n".join(lines) + "\n"
