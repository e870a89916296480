"""The model's numerical settings, measured: each variant changes one thing from the defaults.

For each variant: CPU µs per physics step at each length (pattern Type2, median of
``--repeats``); its cost per simulated second over the default's (a longer time step
makes fewer steps), the median over ``--repeats`` pairs run back to back, default then
variant, so the ratio holds on a loaded machine; the largest gap between the two anchors of any joint seen at any step
while each of the five patterns plays (10 cubes), and whether the physics blew up.
Writes the table to stdout and, with ``--json``, the numbers to a file
(``docs/physics.md`` quotes ``docs/results/physics/options.json``).

    .venv/bin/python benchmarks/bench_physics_options.py [--units 10 80] [--intervals 4]
        [--repeats 3] [--json docs/results/physics/options.json]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from selfex_marl.config import CreatureConfig
from selfex_marl.envs.creature_model import build_model
from selfex_marl.patterns import PATTERN_NAMES, pattern_actions
from selfex_marl.runtime.io import write_result

Tweak = Callable[[mujoco.MjModel], None]


def _set(**options) -> Tweak:
    def tweak(model: mujoco.MjModel) -> None:
        for name, value in options.items():
            setattr(model.opt, name, value)
    return tweak


def _soft_links(model: mujoco.MjModel) -> None:
    model.eq_solref[:] = [0.02, 1.0]  # MuJoCo's defaults
    model.eq_solimp[:] = [0.9, 0.95, 0.001, 0.5, 2.0]


VARIANTS: dict[str, tuple[Tweak | None, dict]] = {
    "defaults (implicitfast, Newton, stiff links)": (None, {}),
    "Euler integrator": (_set(integrator=mujoco.mjtIntegrator.mjINT_EULER), {}),
    "RK4 integrator": (_set(integrator=mujoco.mjtIntegrator.mjINT_RK4), {}),
    "CG solver": (_set(solver=mujoco.mjtSolver.mjSOL_CG), {}),
    "PGS solver": (_set(solver=mujoco.mjtSolver.mjSOL_PGS), {}),
    "elliptic friction cones": (_set(cone=mujoco.mjtCone.mjCONE_ELLIPTIC), {}),
    "MuJoCo's default solref/solimp on the links": (_soft_links, {}),
    "no viscosity": (None, {"viscosity": 0.0}),
    "no dampers (joint_damping 0)": (None, {"joint_damping": 0.0}),
    # the physics family (CreatureConfig fields; docs/physics.md)
    "joint twist": (None, {"joint": "twist"}),
    "joint universal, axis Z": (None, {"joint": "universal", "universal_axis": "Z"}),
    "joint universal, axis Y": (None, {"joint": "universal", "universal_axis": "Y"}),
    "bend_limit 15": (None, {"bend_limit": 15.0}),
    "joint_stiffness 5": (None, {"joint_stiffness": 5.0}),
    "condim 4": (None, {"condim": 4}),
    "condim 6": (None, {"condim": 6}),
    "noslip_iterations 4": (None, {"noslip_iterations": 4}),
    "cone elliptic, impratio 5": (None, {"cone": "elliptic", "impratio": 5.0}),
    "soft floor (floor_solref 0.1 s)": (None, {"floor_solref": (0.1, 1.0)}),
    "timestep 0.02 s (contacts 0.04 s)": (None, {"timestep": 0.02, "floor_solref": (0.04, 1.0),
                                                 "cube_solref": (0.04, 1.0)}),
}


def build(config: CreatureConfig, tweak: Tweak | None) -> mujoco.MjModel:
    model = build_model(config)
    if tweak is not None:
        tweak(model)
    return model


def step_times(config: CreatureConfig, tweak: Tweak | None, intervals: int) -> float:
    """CPU µs per physics step of one run of ``intervals`` intervals of pattern Type2."""
    model = build(config, tweak)
    data = mujoco.MjData(model)
    forces = pattern_actions("Type2", config.n_units)
    start = time.process_time()
    for step in range(2 * intervals):
        data.ctrl[:] = forces[:, step % 2].ravel()
        mujoco.mj_step(model, data, nstep=config.steps_per_phase)
    return (time.process_time() - start) / (2 * intervals * config.steps_per_phase) * 1e6


def paired_cost(config: CreatureConfig, tweak: Tweak | None, intervals: int, repeats: int) -> tuple[float, float]:
    """The variant's µs per step (median of ``repeats``) and the median, over pairs run one
    after the other (default, variant, default, variant ...), of its cost per simulated
    second over the default's, so that a change in the machine's load hits both alike."""
    default = CreatureConfig(n_units=config.n_units)
    times, ratios = [], []
    for _ in range(repeats):
        base = step_times(default, None, intervals) / default.timestep
        times.append(step_times(config, tweak, intervals))
        ratios.append(times[-1] / config.timestep / base)
    return statistics.median(times), statistics.median(ratios)


def anchor_gap(config: CreatureConfig, tweak: Tweak | None, intervals: int) -> tuple[float, bool]:
    """Largest anchor gap (cube edges) over the five patterns, and whether all stayed finite."""
    model = build(config, tweak)
    data = mujoco.MjData(model)
    connect = model.eq_type == mujoco.mjtEq.mjEQ_CONNECT  # the anchors; a universal joint's tendon is not one
    b1, b2 = model.eq_obj1id[connect], model.eq_obj2id[connect]
    local1, local2 = model.eq_data[connect, :3], model.eq_data[connect, 3:6]
    worst, finite = 0.0, True
    for name in PATTERN_NAMES:
        forces = pattern_actions(name, config.n_units)
        mujoco.mj_resetData(model, data)
        for step in range(2 * intervals):
            data.ctrl[:] = forces[:, step % 2].ravel()
            for _ in range(config.steps_per_phase // 5):
                mujoco.mj_step(model, data, nstep=5)
                mujoco.mj_kinematics(model, data)
                p1 = data.xpos[b1] + np.einsum("nij,nj->ni", data.xmat[b1].reshape(-1, 3, 3), local1)
                p2 = data.xpos[b2] + np.einsum("nij,nj->ni", data.xmat[b2].reshape(-1, 3, 3), local2)
                worst = max(worst, float(np.linalg.norm(p1 - p2, axis=1).max()))
        finite &= bool(np.all(np.isfinite(data.qpos)))
    return worst / config.cube_edge, finite


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--units", type=int, nargs="+", default=[10, 80])
    parser.add_argument("--intervals", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    header = " | ".join(f"µs/step at {n}" for n in args.units)
    ratios = " | ".join(f"× default at {n}" for n in args.units)
    print(f"| variant | {header} | {ratios} | max anchor gap (edges) | finite |")
    print("|---|" + "---:|" * (2 * len(args.units) + 1) + "---|")
    rows = {}
    for label, (tweak, fields) in VARIANTS.items():
        measured = {n: paired_cost(replace(CreatureConfig(n_units=n), **fields), tweak, args.intervals, args.repeats)
                    for n in args.units}
        gap, finite = anchor_gap(replace(CreatureConfig(), **fields), tweak, args.intervals)
        rows[label] = {"us_per_step": {n: m[0] for n, m in measured.items()},
                       "per_simulated_second_over_default": {n: m[1] for n, m in measured.items()},
                       "max_anchor_gap": gap, "finite": finite}
        cells = " | ".join(f"{measured[n][0]:.0f}" for n in args.units)
        over = " | ".join(f"{measured[n][1]:.2f}" for n in args.units)
        print(f"| {label} | {cells} | {over} | {gap:.5f} | {finite} |", flush=True)
    if args.json:
        write_result(args.json, {"units": args.units, "intervals": args.intervals, "variants": rows}, CreatureConfig())
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
