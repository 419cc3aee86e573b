#!/usr/bin/env python3
"""Writes the generated evaluation fields of RESULTS.md ("Confirmations a commander can act
on"): 20 nominal fields (the world is the file's model) and 6 with false alarms the team is
not told about, drawn once from a fixed seed so the files never change. Nothing was tuned on
them. Run from the repository root: python3 scenarios/generated/generate.py"""
import pathlib
import random

OUT = pathlib.Path(__file__).resolve().parent
rng = random.Random(20261223)


def field(name, unknown_fa=None):
    w = rng.randint(12, 40)
    h = rng.randint(12, 40)
    cells = w * h
    urban = rng.random() < 0.35
    kinds = {"responder": rng.randint(1, 6)}
    if rng.random() < 0.5:
        kinds["drone"] = rng.randint(1, 3)
    if rng.random() < 0.4:
        kinds["robot"] = rng.randint(1, 3)
    known_fa = rng.choice([0.0, 0.0, 0.005, 0.01, 0.02])
    lines = [
        f'name = "{name}"',
        f"width = {w}",
        f"height = {h}",
        "cell_m = 20.0",
        "speed_mps = 1.0",
        f"hours = {rng.choice([4.0, 6.0, 8.0, 12.0])}",
        f"survivors = {rng.randint(max(5, cells // 80), max(8, cells // 30))}",
        f"detection_prob = {rng.uniform(0.55, 0.9):.2f}",
        f"false_alarm_prob = {known_fa}",
        f"scan_requirement = {rng.randint(1, 4)}",
        f"scan_range = {rng.randint(1, 3)}",
        "scan_s = 120.0",
        f"obstacle_ratio = {rng.uniform(0.1, 0.3):.2f}",
        "base = [0, 0]",
    ]
    if urban:
        lines.append('map = "urban"')
    lines.append("")
    lines.append("[agents]")
    lines += [f"{k} = {n}" for k, n in kinds.items()]
    if unknown_fa is not None:
        lines += ["", "[truth]", f"false_alarm_prob = {unknown_fa}"]
    return "\n".join(lines) + "\n"


for k in range(20):
    (OUT / f"N{k + 1:02d}.toml").write_text(field(f"N{k + 1:02d}"))
for k, fa in enumerate([0.01, 0.02, 0.03, 0.04, 0.05, 0.06]):
    (OUT / f"F{k + 1}-fa{round(fa * 100)}.toml").write_text(field(f"F{k + 1}-fa{round(fa * 100)}", fa))
