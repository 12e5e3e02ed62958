"""Issue 13's table: an orange of Mitsuba's roughplastic under four rooms, fitted with its material unknown.

For each room and peel seed it renders one view of 8 rotating-light images with Mitsuba (GGX
`roughplastic`, alpha 0.15, over its built-in `bumpmap`; path integrator for the room, 256 spp,
stratified), unless the folder already holds them, fits them with `bumpfit fit --targets DIR`
plus each variant's options (none: the defaults), and prints and writes the table:

    .venv/bin/python experiments/unknown_material_rooms.py --out DIR
        [--rooms embedded,sunsky,hall,x10] [--seeds 0,1,2] [--variant "no prior=--height-prior 0" ...]

The rooms: `embedded` (scenes/default_env.exr), `sunsky` (Mitsuba's sunsky baked by `bumpfit
envmap --sky sunsky`), `hall` (../shared/data/probes/hall.exr, which must be there) and `x10` (the
embedded probe at 10x its brightness). What each case costs here: ~1 minute to render, 15-30 s to
fit. A rerun with the same --out reuses what is there (renders and fits), so an interrupted
run goes on where it stopped.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from tqdm import tqdm

from bumpfit._base.files import atomic_path, write_json

REPO = Path(__file__).resolve().parent.parent
HALL = REPO.parent / "shared" / "data" / "probes" / "hall.exr"
ROOMS = ("embedded", "sunsky", "hall", "x10")


def fail(message):
    """Bad input or a failed step: one line, exit 2 (as the CLI's own errors)."""
    print(f"unknown_material_rooms: {message}", file=sys.stderr)
    sys.exit(2)


def bumpfit(*args):
    """Run the CLI as a user would; its one-line error, if any, ends the experiment."""
    cmd = [str(Path(sys.executable).with_name("bumpfit")), *map(str, args)]
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        fail(f"`{' '.join(cmd)}` failed: {last}")


def room_options(room, out: Path):
    if room == "sunsky":
        sky = out / "sunsky.exr"
        if not sky.exists():
            bumpfit("envmap", "--sky", "sunsky", "--out", sky)
        return ["--envmap", sky]
    if room == "hall":
        return ["--envmap", HALL]
    env = ["--envmap", REPO / "scenes" / "default_env.exr"]
    return env + (["--env-scale", "10"] if room == "x10" else [])


def targets(room, seed, out: Path):
    """The case's target folder, rendered if it is not there yet."""
    folder = out / f"targets_{room}_s{seed}"
    if (folder / "manifest.json").exists():
        return folder
    scene = out / f"orange_s{seed}.xml"
    if not scene.exists():
        text = (REPO / "scenes" / "orange.xml").read_text()
        if "seed=0)" not in text:
            fail("scenes/orange.xml no longer names its peel as orange(..., seed=0)")
        scene.write_text(text.replace("seed=0)", f"seed={seed})"))
    bumpfit("render", scene, "--lights", 8, "--backend", "mitsuba", "--material", "roughplastic", "--alpha", 0.15,
            "--spp", 256, "--sampler", "multijitter", "--seed", seed, *room_options(room, out), "--out", folder,
            "--no-progress")
    return folder


def fitted(folder: Path, out: Path, options):
    """The fit's metrics.json, fitted if it is not there yet."""
    if not (out / "metrics.json").exists():
        # an interrupted fit left its checkpoint there: go on from it
        again = ["--resume"] if (out / "checkpoint.npz").exists() else []
        bumpfit("fit", "--targets", folder, "--out", out, "--no-progress", *again, *options)
    return json.loads((out / "metrics.json").read_text())


def parse_variant(text):
    name, sep, options = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"a variant is NAME=OPTIONS, e.g. 'no prior=--height-prior 0'; got {text!r}")
    return name.strip(), options.split()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="a folder for the targets, the fits and the table")
    ap.add_argument("--rooms", default=",".join(ROOMS), help=f"comma-separated, of {', '.join(ROOMS)}")
    ap.add_argument("--seeds", default="0,1,2", help="the peels' seeds, comma-separated")
    ap.add_argument("--variant", type=parse_variant, action="append", default=[], metavar="NAME=OPTIONS",
                    help="fit options to compare with the defaults (repeatable)")
    args = ap.parse_args(argv)
    rooms = args.rooms.split(",")
    if set(rooms) - set(ROOMS):
        fail(f"unknown room(s) {', '.join(sorted(set(rooms) - set(ROOMS)))}; choose from {', '.join(ROOMS)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        fail(f"--seeds takes integers, e.g. 0,1,2; got {args.seeds!r}")
    if "hall" in rooms and not HALL.exists():
        fail(f"the hall room needs {HALL} (or leave it out: --rooms embedded,sunsky,x10)")
    args.out.mkdir(parents=True, exist_ok=True)
    variants = [("defaults", [])] + args.variant
    cases = [(room, seed, name, options) for room in rooms for seed in seeds for name, options in variants]
    rows = []
    for room, seed, name, options in tqdm(cases, desc="cases", unit="fit"):
        folder = targets(room, seed, args.out)
        slug = "".join(c if c.isalnum() else "_" for c in name)
        m = fitted(folder, args.out / f"fit_{room}_s{seed}_{slug}", options)
        rows.append({"room": room, "seed": seed, "variant": name, "options": options,
                     **{k: m.get(k) for k in ("height_rel_rmse", "normal_mae_deg", "observed_fraction", "iterations",
                                              "seconds", "fitted_lobe", "fitted_ggx_alpha", "fitted_shininess",
                                              "fitted_ior", "fitted_env_scale")},
                     "snr_at_reweigh": (m.get("budget") or {}).get("snr_at_reweigh")})
    lines = ["| room | variant | seed | height RMSE / spread | normal MAE | lobe: alpha or width / index / room scale "
             "| iterations (snr read) | fit |",
             "|---|---|---|---|---|---|---|---|"]
    fmt = lambda v: "-" if v is None else f"{v:.3f}"
    for r in rows:
        snr = f" ({r['snr_at_reweigh']:.1f})" if r["snr_at_reweigh"] is not None else ""
        lines.append(f"| {r['room']} | {r['variant']} | {r['seed']} | {r['height_rel_rmse']:.3f} | "
                     f"{r['normal_mae_deg']:.2f} deg | {r['fitted_lobe']}: "
                     f"{fmt(r['fitted_ggx_alpha'] if r['fitted_lobe'] == 'ggx' else r['fitted_shininess'])} / "
                     f"{fmt(r['fitted_ior'])} / {fmt(r['fitted_env_scale'])} | {r['iterations']}{snr} | "
                     f"{r['seconds']:.0f} s |")
    table = "\n".join(lines)
    with atomic_path(args.out / "table.md") as tmp:
        Path(tmp).write_text(table + "\n")
    write_json(args.out / "results.json", rows)
    print(table)
    print(f"wrote {args.out / 'table.md'} and results.json")


if __name__ == "__main__":
    main()
