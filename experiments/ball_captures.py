"""Issue 18: the sphere model on photometric-stereo captures of balls rendered by Mitsuba's own
BSDFs (bumpfit._study.capture_synth), beside `bumpfit fit-ps` on the same folders.

Writes three captures in the DiLiGenT layout (a smooth Lambertian ball, a glossy roughplastic
ball, a bumpy ball: Mitsuba's bumpmap over a peel of pits), lit by the bunny sets' 50 light
directions and intensities, then runs each fit as its own process under /usr/bin/time -v (wall
time and peak RSS) and tabulates normal error, height error and time. --diligent-size adds a
612 x 512 capture with 96 lights (a DiLiGenT-like grid; the bunny sets have 50) for runtime
and memory.

    .venv/bin/python experiments/ball_captures.py --out out/ball_captures [--diligent-size]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BUNNY_LIGHTS = HERE.parents[1] / "shared/data/bunny-ps/lambertPNG"

# (run name, ball, command-line options of `bumpfit fit --capture`); fit-ps runs on every ball
SPHERE_RUNS = [
    ("sphere default (lobe, L2)", "smooth", []),
    ("sphere robust (L1, no lobe)", "smooth", ["--highlights", "robust"]),
    ("sphere default (lobe, L2)", "glossy", []),
    ("sphere robust (L1, no lobe)", "glossy", ["--highlights", "robust"]),
    ("sphere lobe + coat 1.49 (known)", "glossy", ["--fresnel-ior", "1.49"]),
    ("sphere lobe + L1 + coat 1.49 (known)", "glossy", ["--highlights", "both", "--fresnel-ior", "1.49"]),
    ("sphere lobe + coat fitted", "glossy", ["--fit-ior"]),
    ("sphere lobe + coat fitted", "smooth", ["--fit-ior"]),
    ("sphere default (lobe, L2)", "bumpy", []),
    ("sphere robust (L1, no lobe)", "bumpy", ["--highlights", "robust"]),
    ("sphere lobe + coat fitted", "bumpy", ["--fit-ior"]),
]
GOALS = {"smooth": 0.3, "glossy": 1.0, "bumpy": 1.0}
CLI = "import sys; from bumpfit.cli import main; sys.exit(main(sys.argv[1:]))"


def timed(cmd):
    """Run a command under /usr/bin/time -v: (exit status, wall seconds, peak RSS in MB, stderr tail)."""
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", proc.stderr)
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr)
    seconds = None
    if wall:
        h, m, s = wall.groups()
        seconds = int(h or 0) * 3600 + int(m) * 60 + float(s)
    return proc.returncode, seconds, int(rss.group(1)) / 1024 if rss else None, proc.stderr[-2000:]


def bumpfit_cmd(*args):
    return [sys.executable, "-c", CLI, *args]


def make_captures(out, names, lights_folder, diligent_size):
    from bumpfit._base.backend import init
    init("cpu")
    from bumpfit._study.capture_synth import BALLS, Framing, grid_lights, read_light_set, write_capture
    L, E = read_light_set(lights_folder)
    made = {}
    for name in names:
        folder = out / "captures" / name
        if not (folder / "ball.json").is_file():
            info = write_capture(folder, BALLS[name], Framing(), L, E, progress=True, measure_normals=True)
            print(f"{name}: rendered {len(L)} images in {info.seconds:.1f} s; normal agreement {info.agreement}")
        made[name] = folder
    if diligent_size:
        folder = out / "captures" / "bumpy_612x512_96"
        if not (folder / "ball.json").is_file():
            Ld, Ed = grid_lights(96)
            framing = Framing(width=612, height=512, centre=(306.4, 255.7), radius=200.0, spp=16)
            info = write_capture(folder, BALLS["bumpy"], framing, Ld, Ed, progress=True)
            print(f"bumpy_612x512_96: rendered 96 images in {info.seconds:.1f} s")
        made["bumpy_612x512_96"] = folder
    return made


def run_all(out, captures, iterations, diligent_size):
    rows = []
    runs = [r for r in SPHERE_RUNS if r[1] in captures]
    if diligent_size:
        runs.append(("sphere default (lobe, L2)", "bumpy_612x512_96", []))
    for label, ball, options in runs:
        dest = out / "fits" / f"{ball}-{re.sub(r'[^a-z0-9]+', '-', label.lower()).strip('-')}"
        cmd = bumpfit_cmd("fit", "--capture", str(captures[ball]), "--out", str(dest), "--force", "--no-progress",
                          "--iterations", str(iterations), *options)
        rows.append(record(label, ball, cmd, dest))
    for ball in captures:
        dest = out / "fits" / f"{ball}-fit-ps"
        rows.append(record("fit-ps (default)", ball, bumpfit_cmd("fit-ps", str(captures[ball]), "--out", str(dest),
                                                                "--force", "--no-progress"), dest))
    return rows


def record(label, ball, cmd, dest):
    status, wall, rss, err = timed(cmd)
    row = {"ball": ball, "method": label, "command": " ".join(["bumpfit", *cmd[3:]]), "exit": status,
           "wall_s": wall, "peak_rss_mb": rss}
    if status == 0:
        m = json.loads((dest / "metrics.json").read_text())
        for key in ("normal_mae_deg", "normal_median_deg", "height_rel_rmse", "observed_fraction", "seconds",
                    "fitted_ks", "fitted_shininess", "circle_rms_px", "circle_method", "baseline_l2_mae_deg"):
            if key in m:
                row[key] = m[key]
    else:
        row["error"] = err.strip().splitlines()[-1] if err.strip() else "failed"
    print(json.dumps(row))
    return row


def table(rows):
    def f(v, digits=3):
        return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))
    lines = ["| ball | method | normal MAE (deg) | median | height RMSE / spread | fit s | wall s | peak RSS MB |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['ball']} | {r['method']} | {f(r.get('normal_mae_deg'))} | {f(r.get('normal_median_deg'))} | "
                     f"{f(r.get('height_rel_rmse'))} | {f(r.get('seconds'), 1)} | {f(r.get('wall_s'), 1)} | "
                     f"{f(r.get('peak_rss_mb'), 0)} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/ball_captures")
    ap.add_argument("--lights-from", default=str(BUNNY_LIGHTS), help="a DiLiGenT-layout folder whose lights are reused")
    ap.add_argument("--balls", default="smooth,glossy,bumpy")
    ap.add_argument("--iterations", type=int, default=600)
    ap.add_argument("--diligent-size", action="store_true", help="also a 612 x 512, 96-light capture (runtime, memory)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    captures = make_captures(out, [b for b in args.balls.split(",") if b], args.lights_from, args.diligent_size)
    rows = run_all(out, captures, args.iterations, args.diligent_size)
    (out / "results.json").write_text(json.dumps({"rows": rows, "goals_normal_mae_deg": GOALS}, indent=2) + "\n")
    (out / "results.md").write_text(table(rows) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
