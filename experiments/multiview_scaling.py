"""Issue 14: fit time against the number of images, and views against lights at a fixed budget.

Renders turntable targets of scenes/orange.xml (shader backend unless --backend mitsuba), runs
`bumpfit fit` on each as its own process and reads the per-iteration wall time from log.csv
(median over iterations after the first 10: compile and warm-up apart). The exponent is the
slope of log(time per iteration) against log(images).

    .venv/bin/python experiments/multiview_scaling.py --out out/multiview [--iterations 100]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SCENE = HERE.parent / "scenes" / "orange.xml"
CLI = "import sys; from bumpfit.cli import main; sys.exit(main(sys.argv[1:]))"
# (rings, views, lights): the scaling series (one ring, 4 lights) and the 48-image budget study
SCALING = [("0", 2, 4), ("0", 4, 4), ("0", 8, 4), ("0", 16, 4)]
BUDGET = [("-25,5,35", 4, 4), ("-15,25", 6, 4), ("-25,5,35", 8, 2)]


def bumpfit(*args):
    subprocess.run([sys.executable, "-c", CLI, *args], check=True, stdout=subprocess.DEVNULL)


def run(out, rings, views, lights, iterations, backend, spp):
    name = f"r{rings.replace(',', '_')}-v{views}-l{lights}"
    targets, fit = out / f"targets-{name}", out / f"fit-{name}"
    if not (targets / "manifest.json").exists():
        bumpfit("render", str(SCENE), "--lights", str(lights), "--views", str(views), f"--rings={rings}",
                "--backend", backend, "--spp", str(spp), "--out", str(targets), "--force")
    bumpfit("fit", "--targets", str(targets), "--out", str(fit), "--force", "--no-progress",
            "--iterations", str(iterations))
    with open(fit / "log.csv") as f:
        seconds = np.array([float(r["seconds"]) for r in csv.DictReader(f)])
    m = json.loads((fit / "metrics.json").read_text())
    return {"rings": rings, "views": views, "lights": lights, "images": m["images"],
            "ms_per_iteration": 1e3 * float(np.median(np.diff(seconds[10:]))), "first_iteration_s": float(seconds[0]),
            "height_rel_rmse": m.get("height_rel_rmse"), "normal_mae_deg": m.get("normal_mae_deg"),
            "observed_fraction": m["observed_fraction"]}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--budget-iterations", type=int, default=600)
    p.add_argument("--backend", default="shader", choices=("shader", "mitsuba"))
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--skip-budget", action="store_true")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    rows = [run(a.out, *c, a.iterations, a.backend, a.spp) for c in SCALING]
    n = np.log([r["images"] for r in rows])
    t = np.log([r["ms_per_iteration"] for r in rows])
    slope = float(np.polyfit(n, t, 1)[0])
    print("| images | ms / iteration (median) | first iteration s |\n|---|---|---|")
    for r in rows:
        print(f"| {r['images']} | {r['ms_per_iteration']:.1f} | {r['first_iteration_s']:.2f} |")
    print(f"exponent (time per iteration ~ images^k): k = {slope:.2f}")
    result = {"scaling": rows, "exponent": slope}
    if not a.skip_budget:
        budget = [run(a.out, *c, a.budget_iterations, a.backend, a.spp) for c in BUDGET]
        print("| rings x views x lights | observed | height rel. RMSE | normal MAE (deg) |\n|---|---|---|---|")
        for r in budget:
            print(f"| {len(r['rings'].split(','))} x {r['views']} x {r['lights']} | {r['observed_fraction']:.3f} | "
                  f"{r['height_rel_rmse']:.4f} | {r['normal_mae_deg']:.4f} |")
        result["budget"] = budget
    (a.out / "multiview_scaling.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
