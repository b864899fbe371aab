#!/usr/bin/python3
"""Box plots of an evaluation report (beliefdrive eval / ablate), in the style of the paper's figures.

Usage: eval_boxplots.py REPORT_DIR

Reads REPORT_DIR/summary.json (one model: its summary at the top level with a "model" key; several:
{"models": [names in order], "<name>": {...}}) and REPORT_DIR/<name>/trajectories.csv per model, and
writes
  REPORT_DIR/nll_boxplot.png           summed NLL + c_pi term (column `loss`; `nll` in older reports)
                                       over the horizon per trajectory, one box per model
  REPORT_DIR/final_errors_boxplot.png  one panel per end-of-horizon error (distance, yaw, v_x, ...)
Boxes: quartiles; whiskers at the fences Q1 - 1.5 IQR and Q3 + 1.5 IQR (drawn to the furthest datum
inside them, as matplotlib's default); green line = median, orange triangle = mean (over all
trajectories, outliers included); outliers hidden; models in the report's order.
When REPORT_DIR/ablation.json exists (beliefdrive ablate), boxes are labelled with the paper's keys.
Exit status: 0 ok, 1 missing or malformed input, 2 usage error.
"""
import csv
import json
import math
import os
import sys

PROG = "eval_boxplots.py"

# (csv column, panel title, y label with unit)
FINAL_ERRORS = [
    ("final_distance_m", "distance", "final distance error [m]"),
    ("final_yaw_rad", "yaw", "final yaw error [rad]"),
    ("final_v_x_mps", "v_x", "final v_x error [m/s]"),
    ("final_v_y_mps", "v_y", "final v_y error [m/s]"),
    ("final_yaw_rate_radps", "yaw rate", "final yaw-rate error [rad/s]"),
    ("final_steer_deg", "steering", "final steering error [deg]"),
    ("final_rpm", "engine speed", "final engine-speed error [rpm]"),
]
COLUMNS = ["trajectory", "source", "t0_s", "nll"] + [c for c, _, _ in FINAL_ERRORS] + ["inside_68", "inside_95"]


from plot_io import InputError, read_json  # noqa: E402


def model_names(summary, path):
    """Model names in report order."""
    if not isinstance(summary, dict):
        raise InputError(f"{path}: expected a JSON object")
    if "models" in summary:
        names = summary["models"]
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise InputError(f"{path}: \"models\" must be a non-empty list of names")
        for n in names:
            if n not in summary:
                raise InputError(f"{path}: model \"{n}\" is listed in \"models\" but has no summary")
        return names
    if isinstance(summary.get("model"), str) and summary["model"]:
        return [summary["model"]]
    raise InputError(f"{path}: neither a \"models\" list nor a \"model\" name")


def read_trajectories(path):
    """Columns of trajectories.csv as {column: [float]} (non-finite values kept as NaN)."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found")
    except OSError as e:
        raise InputError(f"{path}: {e}")
    if not rows:
        raise InputError(f"{path}: empty file (expected the header {','.join(COLUMNS)})")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    index = {c: header.index(c) for c in COLUMNS}
    data = {c: [] for c, _, _ in FINAL_ERRORS}
    data["nll"] = []
    if "loss" in header:  # NLL + c_pi term (the paper's reported value); absent in older reports
        index["loss"] = header.index("loss")
        data["loss"] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row or all(not x.strip() for x in row):
            continue
        if len(row) != len(header):
            raise InputError(f"{path}:{line}: {len(row)} fields, the header has {len(header)}")
        for c in data:
            text = row[index[c]].strip()
            try:
                data[c].append(float(text))
            except ValueError:
                raise InputError(f"{path}:{line}: column {c}: '{text}' is not a number")
    if not data["nll"]:
        raise InputError(f"{path}: no trajectories")
    return data


def labels_for(report_dir, names):
    """Paper keys from ablation.json (name -> label) when present; else the names."""
    path = os.path.join(report_dir, "ablation.json")
    if not os.path.exists(path):
        return list(names)
    meta = read_json(path)
    by_name = {}
    for v in meta.get("variants", []) if isinstance(meta, dict) else []:
        if isinstance(v, dict) and isinstance(v.get("name"), str) and isinstance(v.get("label"), str):
            by_name[v["name"]] = v["label"]
    return [by_name.get(n, n) for n in names]


def box_stats(values, label):
    """matplotlib bxp stats, whiskers at the furthest data inside Q1 - 1.5 IQR, Q3 + 1.5 IQR; None without data."""
    v = sorted(x for x in values if math.isfinite(x))
    if not v:
        return None

    def quantile(p):  # linear interpolation (numpy's default)
        pos = p * (len(v) - 1)
        lo = math.floor(pos)
        hi = min(lo + 1, len(v) - 1)
        return v[lo] + (v[hi] - v[lo]) * (pos - lo)

    q1, med, q3 = quantile(0.25), quantile(0.5), quantile(0.75)
    iqr = q3 - q1
    inside = [x for x in v if q1 - 1.5 * iqr <= x <= q3 + 1.5 * iqr]
    return {"label": label, "q1": q1, "med": med, "q3": q3, "mean": sum(v) / len(v),
            "whislo": min(inside), "whishi": max(inside), "fliers": []}


def draw(ax, series, labels, ylabel, title=None):
    stats, positions, ticks = [], [], []
    for i, (values, label) in enumerate(zip(series, labels)):
        s = box_stats(values, label)
        if s is not None:
            stats.append(s)
            positions.append(i + 1)
        ticks.append(label)
    if stats:
        ax.bxp(stats, positions=positions, showmeans=True, showfliers=False, meanline=False,
               medianprops={"color": "tab:green", "linewidth": 2.0},
               meanprops={"marker": "^", "markerfacecolor": "tab:orange", "markeredgecolor": "tab:orange"},
               boxprops={"color": "black"}, whiskerprops={"color": "black"}, capprops={"color": "black"})
    else:
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
    ax.set_xticks(range(1, len(ticks) + 1))
    rotate = len(ticks) > 5 or max(len(t) for t in ticks) > 8
    ax.set_xticklabels(ticks, rotation=45 if rotate else 0, ha="right" if rotate else "center")
    ax.set_xlim(0.5, len(ticks) + 0.5)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)


def main(argv):
    if len(argv) != 2 or argv[1] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2 if len(argv) != 2 else 0
    report_dir = argv[1]
    try:
        if not os.path.isdir(report_dir):
            raise InputError(f"{report_dir}: not a directory")
        summary_path = os.path.join(report_dir, "summary.json")
        names = model_names(read_json(summary_path), summary_path)
        data = [read_trajectories(os.path.join(report_dir, n, "trajectories.csv")) for n in names]
        labels = labels_for(report_dir, names)
    except InputError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1

    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        print(f"{PROG}: error: matplotlib is not available ({e}); apt-get install python3-matplotlib",
              file=sys.stderr)
        return 1

    width = max(5.0, 1.0 + 0.7 * len(names))
    fig, ax = plt.subplots(figsize=(width, 4.5))
    paper = all("loss" in d for d in data)
    draw(ax, [d["loss" if paper else "nll"] for d in data], labels,
         "summed NLL + c_pi term over the horizon [nats]" if paper else "summed NLL over the horizon [nats]")
    fig.suptitle(("NLL + c_pi regularisation (as the paper reports it)" if paper else "NLL") +
                 " per trajectory\n(whiskers 1.5 IQR, green median, orange mean)", fontsize=10)
    fig.tight_layout()
    nll_png = os.path.join(report_dir, "nll_boxplot.png")
    fig.savefig(nll_png, dpi=120)
    plt.close(fig)

    cols = 2 if len(FINAL_ERRORS) > 4 else 1
    rows = math.ceil(len(FINAL_ERRORS) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2 * width, 3.2 * rows), squeeze=False)
    for k, (column, title, ylabel) in enumerate(FINAL_ERRORS):
        draw(axes[k // cols][k % cols], [d[column] for d in data], labels, ylabel, title)
    for k in range(len(FINAL_ERRORS), rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    fig.suptitle("End-of-horizon errors |x_T - x^_T|  (whiskers 1.5 IQR, green median, orange mean)")
    fig.tight_layout()
    err_png = os.path.join(report_dir, "final_errors_boxplot.png")
    fig.savefig(err_png, dpi=100)
    plt.close(fig)
    print(f"wrote {nll_png} and {err_png}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
