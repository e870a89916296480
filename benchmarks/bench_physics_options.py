"""The model's numerical settings, measured: each variant changes one thing from the defaults.

For each variant: CPU µs per physics step at each length (pattern Type2, median of
``--repeats``), the same per simulated second of the shortest (a longer time step
makes fewer steps), the largest gap between the two anchors of any joint seen at any step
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


def step_cost(config: CreatureConfig, tweak: Tweak | None, intervals: int, repeats: int) -> float:
    model = build(config, tweak)
    data = mujoco.MjData(model)
    forces = pattern_actions("Type2", config.n_units)
    times = []
    for _ in range(repeats):
        mujoco.mj_resetData(model, data)
        start = time.process_time()
        for step in range(2 * intervals):
            data.ctrl[:] = forces[:, step % 2].ravel()
            mujoco.mj_step(model, data, nstep=config.steps_per_phase)
        times.append((time.process_time() - start) / (2 * intervals * config.steps_per_phase) * 1e6)
    return statistics.median(times)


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
    print(f"| variant | {header} | ms per simulated s at {args.units[0]} | × default | max anchor gap (edges) "
          "| finite |")
    print("|---|" + "---:|" * (len(args.units) + 3) + "---|")
    default = None
    rows = {}
    for label, (tweak, fields) in VARIANTS.items():
        costs = {n: step_cost(replace(CreatureConfig(n_units=n), **fields), tweak, args.intervals, args.repeats)
                 for n in args.units}
        gap, finite = anchor_gap(replace(CreatureConfig(), **fields), tweak, args.intervals)
        per_second = costs[args.units[0]] / replace(CreatureConfig(), **fields).timestep / 1e3
        default = per_second if default is None else default
        rows[label] = {"us_per_step": costs, "ms_per_simulated_second": per_second,
                       "ratio_to_default": per_second / default, "max_anchor_gap": gap, "finite": finite}
        cells = " | ".join(f"{costs[n]:.0f}" for n in args.units)
        print(f"| {label} | {cells} | {per_second:.1f} | {per_second / default:.2f} | {gap:.5f} | {finite} |",
              flush=True)
    if args.json:
        write_result(args.json, {"units": args.units, "intervals": args.intervals, "variants": rows}, CreatureConfig())
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
