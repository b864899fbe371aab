#!/usr/bin/python3
"""Speed profiles of several closed-loop runs (beliefdrive drive --out RUN) on common axes.

Usage: compare_runs.py --out DIR [--labels A,B,...] RUN [RUN ...]

Reads RUN/log.csv of every run (true_* columns when present, else the estimates) and writes
  DIR/speed_profiles.png  v_x [m/s] (top) and |v_y| [m/s] (bottom) against distance travelled [m],
                          one line per run, labelled by --labels (default: the RUN directory names)
Exit status: 0 ok, 2 bad input or usage (one error line on stderr), 1 matplotlib missing.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import drive_report as dr  # noqa: E402  (shared readers; sets the Agg backend)

PROG = "compare_runs.py"
FIGSIZE = (8.0, 6.0)  # [inch], at dr.DPI


def speed_profiles(logs, labels, out_dir):
    """DIR/speed_profiles.png: v_x and |v_y| [m/s] against distance [m] for every run."""
    fig, (top, bottom) = dr.plt.subplots(2, 1, sharex=True, figsize=FIGSIZE, layout="constrained")
    for k, (log, label) in enumerate(zip(logs, labels)):
        top.plot(log["distance"], log["v_x"], color=f"C{k % 10}", lw=1.2, label=label)
        bottom.plot(log["distance"], dr.np.abs(log["v_y"]), color=f"C{k % 10}", lw=1.2, label=label)
    top.set_ylabel("v_x [m/s]")
    bottom.set_ylabel("|v_y| [m/s]")
    bottom.set_xlabel("distance travelled [m]")
    bottom.set_xlim(0.0, max(max(float(log["distance"][-1]) for log in logs), 1e-3))
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    top.legend(loc="best", fontsize=8)
    fig.suptitle("speed profiles", fontsize=10)
    return dr.save(fig, os.path.join(out_dir, "speed_profiles.png"))


def main(argv):
    parser = argparse.ArgumentParser(prog=PROG, description="Speed profiles of several beliefdrive drive runs.")
    parser.add_argument("--out", metavar="DIR", required=True, help="output directory")
    parser.add_argument("--labels", metavar="A,B,...", help="one label per run (default: directory names)")
    parser.add_argument("runs", metavar="RUN", nargs="+", help="run directories")
    args = parser.parse_args(argv[1:])
    if dr.IMPORT_ERROR is not None:
        print(f"{PROG}: error: matplotlib is not available ({dr.IMPORT_ERROR}); apt-get install python3-matplotlib",
              file=sys.stderr)
        return 1
    labels = args.labels.split(",") if args.labels else [os.path.basename(os.path.abspath(r)) for r in args.runs]
    try:
        if len(labels) != len(args.runs):
            raise dr.InputError(f"--labels has {len(labels)} labels for {len(args.runs)} runs")
        for run in args.runs:
            if not os.path.isdir(run):
                raise dr.InputError(f"{run}: not a directory")
        logs = [dr.read_log(run, [("p_x", "p_y"), ("v_x",), ("v_y",)]) for run in args.runs]
        dr.make_dir(args.out)
        path = speed_profiles(logs, labels, args.out)
    except dr.InputError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
