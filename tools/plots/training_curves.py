#!/usr/bin/python3
"""Validation curves of several training runs, against trajectory-steps trained and wall time.

Usage: training_curves.py --out PNG LABEL=RUN.train.txt [LABEL=RUN.train.txt ...]

Each RUN.train.txt is the log `beliefdrive train` writes beside its model file: a header with
"train trajectories N, validation M" and "horizon steps T", then the epoch table
(epoch lr train_loss val_loss val_median val_nll jittered seconds). One epoch trains N x T
trajectory-steps, so runs with other batch sizes or precisions are compared at equal data seen
(left: mean validation loss, NLL + c_pi term; middle: median) and at equal wall time (right).
Writes PNG and PNG with the extension .csv holding the plotted points
(label, epoch, trajectory_steps, seconds, val_loss, val_median).
Exit status: 0 ok, 1 missing or malformed input, 2 usage error.
"""
import csv
import os
import re
import sys

from plot_io import InputError

PROG = "training_curves.py"
COLUMNS = ["epoch", "lr", "train_loss", "val_loss", "val_median", "val_nll", "jittered", "seconds"]


def read_train_log(path):
    """Returns (train trajectories, horizon steps, [dict per epoch])."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})")
    trajectories = horizon = None
    epochs = []
    in_table = False
    for number, line in enumerate(lines, 1):
        m = re.match(r"train trajectories (\d+), validation (\d+)", line)
        if m:
            trajectories = int(m.group(1))
        m = re.match(r"horizon steps (\d+)", line)
        if m:
            horizon = int(m.group(1))
        if line.split() == COLUMNS:
            in_table = True
            continue
        if in_table:
            fields = line.split()
            if len(fields) != len(COLUMNS):
                break  # the table ends at the summary line
            try:
                row = dict(zip(COLUMNS, (float(v) for v in fields)))
            except ValueError:
                raise InputError(f"{path}:{number}: non-numeric epoch row: {line!r}")
            epochs.append(row)
    if trajectories is None:
        raise InputError(f"{path}: no 'train trajectories N, validation M' line (not a beliefdrive train log)")
    if horizon is None:
        raise InputError(f"{path}: no 'horizon steps T' line (written by beliefdrive 0.1.0 after 2026-12-16)")
    if not epochs:
        raise InputError(f"{path}: no epoch table")
    return trajectories, horizon, epochs


def main(argv):
    args = argv[1:]
    if len(args) < 3 or args[0] != "--out":
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    out = args[1]
    runs = []
    for spec in args[2:]:
        label, sep, path = spec.partition("=")
        if not sep or not label or not path:
            print(f"{PROG}: error: expected LABEL=PATH, got {spec!r}", file=sys.stderr)
            return 2
        runs.append((label, path))
    try:
        curves = []
        for label, path in runs:
            n, t, epochs = read_train_log(path)
            steps, seconds, elapsed = [], [], 0.0
            for e in epochs:
                elapsed += e["seconds"]
                steps.append((int(e["epoch"]) + 1) * n * t)
                seconds.append(elapsed)
            curves.append((label, epochs, steps, seconds))
    except InputError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1

    import matplotlib
    matplotlib.use("Agg")
    matplotlib.rcParams["svg.hashsalt"] = "beliefdrive"
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    for label, epochs, steps, seconds in curves:
        mean = [e["val_loss"] for e in epochs]
        median = [e["val_median"] for e in epochs]
        axes[0].plot([s / 1e6 for s in steps], mean, marker="o", label=label)
        axes[1].plot([s / 1e6 for s in steps], median, marker="o", label=label)
        axes[2].plot([s / 60.0 for s in seconds], mean, marker="o", label=label)
    axes[0].set_xlabel("trajectory-steps trained [millions]")
    axes[0].set_ylabel("mean validation loss (NLL + c_pi term)")
    axes[1].set_xlabel("trajectory-steps trained [millions]")
    axes[1].set_ylabel("median validation loss")
    axes[2].set_xlabel("wall time, training + validation [min]")
    axes[2].set_ylabel("mean validation loss")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    try:
        fig.savefig(out, dpi=110, metadata={"Software": None})
        with open(os.path.splitext(out)[0] + ".csv", "w", encoding="utf-8", newline="") as f:
            writer = csv.writer(f)  # quotes labels such as "batch 64, float64"
            writer.writerow(["label", "epoch", "trajectory_steps", "seconds", "val_loss", "val_median"])
            for label, epochs, steps, seconds in curves:
                for e, s, w in zip(epochs, steps, seconds):
                    writer.writerow([label, int(e["epoch"]), s, f"{w:.1f}", e["val_loss"], e["val_median"]])
    except OSError as e:
        print(f"{PROG}: error: {out}: cannot write ({e.strerror})", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
