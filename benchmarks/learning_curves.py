"""Does training help?  Tracking, step changes and the learned model over the amount of training.

For each deep mode, seed and training setting, runs the paper scenario (or
another plant, ``--plant``) in the in-process loop (the FMU's controller core)
and prints one Markdown row:

- RMS ``e_phi`` [rad] over the run;
- the largest step-to-step change of ``u_ad_mean`` [rad/s^2];
- the error of the final model: RMS over the visited states ``x_k`` (every
  10th step) of ``W^T mean_i Phi_i(x_k) - Delta(x_k)`` [rad/s^2], with the
  controller's weights and features at the end of the run, and its ratio to
  the same controller's without any training round (``train_steps = 0`` in the
  table: ``train_interval`` beyond the horizon);
- training rounds, buffer points.

    python benchmarks/learning_curves.py [--modes sdmrac,dmrac] [--seeds 0,1]
        [--curve steps|interval|both] [--plant paper|W0,..,W5[,U_sin,U_bump]] [--set NAME=VALUE ...]
        [--out FILE.md]

``--out`` also writes the table, headed by the command that made it, to a
Markdown file: the docs include these files (``docs/learning/``) rather than
copies of the figures.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import numpy as np

from cosim.cli_types import setting
from cosim.results import atomic_write_text
from cosim.inprocess import run_inprocess, visited_model_error
from fmu_common.scenarios import get_scenario
from fmu_controller.config import ConfigError, ControllerConfig
from fmu_plant import wing_rock

#: ``train_interval`` that means "no round in the run" (beyond any scenario's horizon) [s].
NO_TRAINING = 1e6

STEPS = (0, 100, 300, 1000)
INTERVALS = (1.0, 2.0, 5.0, 10.0)


def measure(mode: str, seed: int, settings: dict, plant: tuple[float, ...]) -> dict:
    data, info = run_inprocess(get_scenario("paper"), 0.01, {"mode": mode, "seed": seed, **settings},
                               plant_weights=plant, probe=visited_model_error)
    e = data["controller.e_phi"]
    return {"rms": float(np.sqrt(np.mean(e ** 2))),
            "jump": float(np.abs(np.diff(data["controller.u_ad_mean"])).max()),
            "model": info["probe"], "rounds": info["train_count"], "points": info["buffer_size"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", default="sdmrac,dmrac")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--curve", choices=("steps", "interval", "both"), default="both")
    ap.add_argument("--plant", default="paper",
                    help="'paper', or the weights W0..W5 and optionally U_sin,U_bump, comma-separated")
    ap.add_argument("--set", action="append", type=setting, default=[], metavar="NAME=VALUE",
                    help="controller parameter (repeatable), e.g. train_interval=1000")
    ap.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    args = ap.parse_args()
    extra = dict(args.set)
    try:
        ControllerConfig.from_values(extra)
    except ConfigError as exc:
        ap.error(str(exc))
    plant = wing_rock.PAPER_WEIGHTS if args.plant == "paper" else tuple(
        float(w) for w in args.plant.split(","))
    if len(plant) not in (6, 8):
        ap.error("--plant needs six weights W0..W5, or eight with U_sin, U_bump")
    settings = [("train_steps", 0, {"train_interval": NO_TRAINING})]
    if args.curve in ("steps", "both"):
        settings += [("train_steps", s, {"train_steps": s}) for s in STEPS if s]
    if args.curve in ("interval", "both"):
        settings += [("train_interval", i, {"train_interval": i}) for i in INTERVALS]
    lines = ["| mode | setting | RMS e_phi [rad] | max step change [rad/s^2] | final model error "
             "[rad/s^2] | ratio to untrained | rounds | points |", "|---|---|---|---|---|---|---|---|"]
    print("\n".join(lines))
    for mode in args.modes.split(","):
        untrained = {}
        for name, value, overrides in settings:
            rows = [measure(mode, seed, {**extra, **overrides}, plant)
                    for seed in (int(s) for s in args.seeds.split(","))]
            mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            if value == 0:
                untrained = mean
            lines.append(f"| {mode} | {name} = {value:g} | {mean['rms']:.4f} | {mean['jump']:.3f} | "
                         f"{mean['model']:.3f} | {mean['model'] / untrained['model']:.2f} | "
                         f"{mean['rounds']:.0f} | {mean['points']:.0f} |")
            print(lines[-1], flush=True)
    if args.out is not None:
        command = shlex.join(["python", "benchmarks/learning_curves.py", *sys.argv[1:]])
        head = [f"<!-- written by: {command} -->", "",
                f"Paper scenario, h = 0.01 s, in-process loop (the FMU's controller core), plant "
                f"{args.plant}, mean over seeds {args.seeds}; the untrained row has no training "
                f"round in the run.", ""]
        print(f"wrote {atomic_write_text(args.out, chr(10).join(head + lines) + chr(10))}")


if __name__ == "__main__":
    main()
