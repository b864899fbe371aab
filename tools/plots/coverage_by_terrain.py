#!/usr/bin/python3
"""Coverage of an evaluation, grouped by the terrain under the vehicle, its roll and its wheel slip.

Usage: coverage_by_terrain.py EVAL_DIR [--model NAME] [--horizon S] [--roll-split RAD]
                              [--history S] [--slip-split X] [--wheel-radius M] [--csv OUT]

EVAL_DIR is what `beliefdrive eval --out` wrote: one folder per model with trajectories.csv
(columns source, t0_s, inside_68, inside_95, final_distance_m). Each trajectory's window
[t0, t0 + horizon] is looked up in its source log (the simulator's CSV format: a `# units` line,
then the header; columns t, roll and terrain_class) and assigned to the class it spends most of
its rows on, and to "roll <= split" or "roll > split" by its largest |roll|. Where the log has
v_x, wheel_speed_rl and wheel_speed_rr, each window also goes to "rear slip <= X" or "rear slip > X"
by the slip of its rear wheels when its prediction starts (the last history row, t0 + history):
(mean rear spin rate * wheel radius - v_x) / max(|v_x|, 1 m/s), what the controller knows when it
plans. Prints a Markdown table
per model: windows, mean coverage_68 and coverage_95 (the fractions of steps inside the 68 % and
95 % ellipsoids, as eval reports them), the share of windows with fewer than half their steps inside
the 95 % ellipsoid, and the median final distance error. --csv writes the same rows.
Exit status: 0 ok, 1 missing or malformed input, 2 usage error.
"""
import argparse
import csv
import math
import os
import statistics
import sys

from plot_io import InputError

PROG = "coverage_by_terrain.py"
CLASS_NAMES = ["dirt", "sand", "grass", "mud", "rock", "water"]  # docs/dataset-format.md, terrain_class
NEEDED_TRAJECTORY_COLUMNS = ["source", "t0_s", "inside_68", "inside_95", "final_distance_m"]
NEEDED_LOG_COLUMNS = ["t", "roll", "terrain_class"]
SLIP_LOG_COLUMNS = ["v_x", "wheel_speed_rl", "wheel_speed_rr"]  # optional


def read_log(path):
    """Returns (t, roll, terrain_class, slip columns) of a simulator-format log; the last is a list of
    (v_x, wheel_speed_rl, wheel_speed_rr) rows, or None without those columns."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            lines = [line for line in f if not line.startswith("#")]
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})")
    reader = csv.reader(lines)
    try:
        header = next(reader)
    except StopIteration:
        raise InputError(f"{path}: no header line")
    missing = [c for c in NEEDED_LOG_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (header: {','.join(header[:6])},...)")
    index = [header.index(c) for c in NEEDED_LOG_COLUMNS]
    slip_index = [header.index(c) for c in SLIP_LOG_COLUMNS] if all(c in header for c in SLIP_LOG_COLUMNS) else None
    t, roll, cls, slip = [], [], [], [] if slip_index else None
    for number, row in enumerate(reader, 2):
        try:
            values = [float(row[i]) for i in index]
        except (ValueError, IndexError):
            raise InputError(f"{path}: data row {number}: t, roll or terrain_class is missing or not a number")
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"{path}: data row {number}: t, roll or terrain_class is not finite")
        t.append(values[0])
        roll.append(values[1])
        cls.append(int(values[2]))
        if slip_index:
            try:
                slip.append(tuple(float(row[i]) for i in slip_index))
            except (ValueError, IndexError):
                raise InputError(f"{path}: data row {number}: {', '.join(SLIP_LOG_COLUMNS)}: missing or not a number")
    return t, roll, cls, slip


def read_trajectories(path):
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})")
    if not rows:
        raise InputError(f"{path}: no trajectories")
    missing = [c for c in NEEDED_TRAJECTORY_COLUMNS if c not in rows[0]]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    out = []
    for number, r in enumerate(rows, 2):
        try:
            out.append((r["source"], float(r["t0_s"]), float(r["inside_68"]), float(r["inside_95"]),
                        float(r["final_distance_m"])))
        except ValueError:
            raise InputError(f"{path}:{number}: a non-numeric t0_s, inside_68, inside_95 or final_distance_m")
    return out


def rear_slip(v_x, spin_rl, spin_rr, wheel_radius):
    """(mean rear spin rate * wheel radius - v_x) / max(|v_x|, 1 m/s)."""
    return (0.5 * (spin_rl + spin_rr) * wheel_radius - v_x) / max(abs(v_x), 1.0)


def group(trajectories, horizon_s, roll_split, logs=None, history_s=0.2, slip_split=0.1, wheel_radius=0.32):
    """{group name: [(inside_68, inside_95, final distance)]} by dominant class, by roll and (where the
    log has the wheel speeds) by the rear slip at the prediction start."""
    logs = {} if logs is None else logs
    groups = {}
    for source, t0, in68, in95, dist in trajectories:
        if source not in logs:
            logs[source] = read_log(source)
        t, roll, cls, slip = logs[source]
        window = [i for i, ti in enumerate(t) if t0 - 1e-6 <= ti <= t0 + horizon_s + 1e-6]
        if not window:
            raise InputError(f"{source}: no rows in the window t = {t0} .. {t0 + horizon_s} s of a trajectory")
        counts = [0] * len(CLASS_NAMES)
        for i in window:
            if 0 <= cls[i] < len(CLASS_NAMES):
                counts[cls[i]] += 1
        name = CLASS_NAMES[max(range(len(counts)), key=lambda k: counts[k])]
        max_roll = max(abs(roll[i]) for i in window)
        roll_name = f"roll <= {roll_split:g} rad" if max_roll <= roll_split else f"roll > {roll_split:g} rad"
        keys = [name, roll_name]
        if slip is not None:
            start = min(range(len(t)), key=lambda i: abs(t[i] - (t0 + history_s)))
            s = rear_slip(*slip[start], wheel_radius)
            keys.append(f"rear slip <= {slip_split:g}" if s <= slip_split else f"rear slip > {slip_split:g}")
        for key in keys:
            groups.setdefault(key, []).append((in68, in95, dist))
    return groups


def summarize(groups):
    """Rows (group, windows, coverage_68, coverage_95, share under half in 95, median distance)."""
    order = [c for c in CLASS_NAMES if c in groups] + sorted(k for k in groups if k not in CLASS_NAMES)
    rows = []
    for key in order:
        v = groups[key]
        rows.append((key, len(v), statistics.fmean(x[0] for x in v), statistics.fmean(x[1] for x in v),
                     sum(x[1] < 0.5 for x in v) / len(v), statistics.median(x[2] for x in v)))
    return rows


def main(argv):
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("eval_dir")
    parser.add_argument("--model", help="one model folder of EVAL_DIR (default: every folder with trajectories.csv)")
    parser.add_argument("--horizon", type=float, default=5.0, help="prediction horizon of the evaluation [s]")
    parser.add_argument("--roll-split", type=float, default=0.3, help="|roll| that splits the windows [rad]")
    parser.add_argument("--history", type=float, default=0.2, help="history tau of the evaluation [s]")
    parser.add_argument("--slip-split", type=float, default=0.1, help="rear slip that splits the windows")
    parser.add_argument("--wheel-radius", type=float, default=0.32, help="[m] (the simulator's RZR)")
    parser.add_argument("--csv", help="also write the rows here")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.eval_dir):
        raise InputError(f"{args.eval_dir}: not a directory")
    models = [args.model] if args.model else sorted(
        d for d in os.listdir(args.eval_dir) if os.path.isfile(os.path.join(args.eval_dir, d, "trajectories.csv")))
    if not models:
        raise InputError(f"{args.eval_dir}: no <model>/trajectories.csv (not a beliefdrive eval report)")
    logs = {}
    table = []
    for model in models:
        rows = summarize(group(read_trajectories(os.path.join(args.eval_dir, model, "trajectories.csv")),
                               args.horizon, args.roll_split, logs, args.history, args.slip_split, args.wheel_radius))
        print(f"\n{model}\n")
        print("| windows | n | coverage_68 | coverage_95 | share < 50 % inside 95 | median final distance m |")
        print("|---|---:|---:|---:|---:|---:|")
        for key, n, c68, c95, bad, dist in rows:
            print(f"| {key} | {n} | {c68:.3f} | {c95:.3f} | {bad:.3f} | {dist:.2f} |")
            table.append((model, key, n, c68, c95, bad, dist))
    if args.csv:
        with open(args.csv, "w", encoding="utf-8", newline="") as f:
            w = csv.writer(f)
            w.writerow(["model", "group", "windows", "coverage_68", "coverage_95", "share_under_half_95",
                        "median_final_distance_m"])
            w.writerows(table)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main(sys.argv[1:]))
    except InputError as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        sys.exit(1)
