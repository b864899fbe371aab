#!/usr/bin/python3
"""Figures of one closed-loop run (beliefdrive drive --out RUN), in the style of the paper's top-down speed maps.

Usage: drive_report.py RUN [--out DIR]

Reads RUN/log.csv, RUN/report.json, RUN/summary.json (optional: titles only) and the predictions CSV that
report.json names (default predictions.csv; optional), and writes into DIR (default RUN):
  speed_vx.png     driven path over the world preview, coloured by v_x [m/s]
  speed_vy.png     the same, coloured by v_y [m/s] (diverging colormap centred at 0)
  uncertainty.png  per controller call: predicted mean path, 2-sigma position ellipses, sigma points
  profiles.png     v_x, roll and pitch against distance travelled, with the limits and the zone spans
Ground-truth log columns (true_*) are used when present, else the estimates; columns are selected by name.
Exit status: 0 ok, 2 bad input or usage (one error line on stderr), 1 matplotlib missing.
"""
import argparse
import csv
import json
import math
import os
import sys

PROG = "drive_report.py"
DPI = 120
# figure sizes [inch]; pixel size = size * DPI (no tight bbox, so it is fixed)
FIGSIZE = {"speed_vx": (7.0, 6.0), "speed_vy": (7.0, 6.0), "uncertainty": (7.0, 6.0), "profiles": (8.0, 8.0)}
# channel groups read from log.csv (true_* used when the whole group has them); the first is the position
LOG_CHANNELS = [("p_x", "p_y"), ("v_x",), ("v_y",), ("roll",), ("pitch",)]
PRED_COLUMNS = ["t_s", "step", "x", "y", "P_xx", "P_xy", "P_yy"]
ELLIPSE_EVERY = 5     # draw a 2-sigma ellipse at every 5th predicted step (and the last)
NSIGMA = 2.0

try:
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.patches import Circle, Ellipse
    from matplotlib.transforms import blended_transform_factory
    IMPORT_ERROR = None
except ImportError as e:  # reported by main()
    IMPORT_ERROR = e


from plot_io import InputError, read_json  # noqa: E402


def read_rows(path):
    """Header (stripped names) and [(line number, fields)] of a CSV file; blank lines skipped."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise InputError(f"{path}: file not found")
    except (OSError, ValueError, csv.Error) as e:
        raise InputError(f"{path}: cannot read ({e})")
    header = [h.strip() for h in rows[0]] if rows else []
    data = [(n, r) for n, r in enumerate(rows[1:], start=2) if any(x.strip() for x in r)]
    return header, data


def columns(path, header, rows, names):
    """{name: float array} of the named columns; errors name the file, line and column."""
    for n in names:
        if n not in header:
            raise InputError(f"{path}: missing column {n}")
    index = {n: header.index(n) for n in names}
    out = {n: np.empty(len(rows)) for n in names}
    for k, (line, row) in enumerate(rows):
        if len(row) != len(header):
            raise InputError(f"{path}: line {line}: {len(row)} fields, the header has {len(header)}")
        for n, i in index.items():
            text = row[i].strip()
            try:
                out[n][k] = float(text)
            except ValueError:
                raise InputError(f"{path}: line {line}, column {n}: '{text}' is not a number")
    return out


def resolve(path, header, group):
    """Column names for a channel group: the true_* ones when all are present, else the estimates."""
    if all("true_" + c in header for c in group):
        return ["true_" + c for c in group]
    for c in group:
        if c not in header:
            raise InputError(f"{path}: missing column {c} (nor true_{c})")
    return list(group)


def distance(x, y):
    """Cumulative path length [m] of positions x, y [m]."""
    return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])


def read_log(run, groups=LOG_CHANNELS):
    """RUN/log.csv as {channel (without true_): array}, plus "distance" [m] and "source" (column names)."""
    path = os.path.join(run, "log.csv")
    header, rows = read_rows(path)
    if not header:
        raise InputError(f"{path}: empty file")
    names = {}
    for group in groups:
        names.update(zip(group, resolve(path, header, group)))
    if len(rows) < 2:
        raise InputError(f"{path}: needs at least 2 data rows, has {len(rows)}")
    values = columns(path, header, rows, list(names.values()))
    log = {c: values[n] for c, n in names.items()}
    for c in groups[0]:  # a non-finite position breaks the path and the distance
        bad = np.flatnonzero(~np.isfinite(log[c]))
        if bad.size:
            raise InputError(f"{path}: line {rows[bad[0]][0]}, column {names[c]}: position is not finite")
    log["distance"] = distance(log["p_x"], log["p_y"])
    log["source"] = names
    return log


def number(value, what, path):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{path}: {what} must be a finite number, got {json.dumps(value)}")
    return float(value)


def numbers(value, n, what, path):
    """A JSON list of n numbers as floats."""
    if not isinstance(value, list) or len(value) != n:
        raise InputError(f"{path}: {what} must be a list of {n} numbers, got {json.dumps(value)}")
    return [number(v, f"{what}[{i}]", path) for i, v in enumerate(value)]


def json_list(obj, key, path):
    value = obj.get(key)
    if value is None:
        return []
    if not isinstance(value, list):
        raise InputError(f"{path}: {key} must be a list")
    return value


def read_zone(z, i, path):
    if not isinstance(z, dict):
        raise InputError(f"{path}: zones[{i}] must be an object")
    return {"name": str(z.get("name", f"zone {i}")),
            "center": numbers(z.get("center"), 2, f"zones[{i}].center", path),
            "radius_m": number(z.get("radius_m"), f"zones[{i}].radius_m", path)}


def read_limits(limits, path):
    """The limits object: scalars stay numbers, pairs become [a, b]; unknown keys kept as they are."""
    if not isinstance(limits, dict):
        raise InputError(f"{path}: limits must be an object")
    out = dict(limits)
    if "speed_max_mps" in limits:
        out["speed_max_mps"] = number(limits["speed_max_mps"], "limits.speed_max_mps", path)
    for key in ("roll_rad", "roll_speed_mps", "pitch_up_rad", "pitch_up_speed_mps",
                "pitch_down_rad", "pitch_down_speed_mps"):
        if key in limits:
            out[key] = numbers(limits[key], 2, f"limits.{key}", path)
    return out


def read_preview(world, run, path):
    """(image array, [x_min, x_max, y_min, y_max] [m]) of the world preview, or None without one."""
    if not isinstance(world, dict):
        raise InputError(f"{path}: world must be an object")
    if not world.get("preview"):
        return None
    extent = [number(world.get(k), f"world.{k}", path) for k in ("x_min", "x_max", "y_min", "y_max")]
    image_path = os.path.join(run, str(world["preview"]))
    try:
        image = mpimg.imread(image_path)
    except FileNotFoundError:
        raise InputError(f"{image_path}: file not found (world.preview in {path})")
    except Exception as e:  # PIL/PNG decoder errors have no common base class
        raise InputError(f"{image_path}: not a readable image ({e})")
    return image, extent


def read_report(run):
    """RUN/report.json, validated; absent optional parts become None / []."""
    path = os.path.join(run, "report.json")
    rep = read_json(path)
    if not isinstance(rep, dict):
        raise InputError(f"{path}: expected a JSON object")
    return {
        "scenario": str(rep.get("scenario") or ""),
        "seed": rep.get("seed"),
        "world": read_preview(rep["world"], run, path) if rep.get("world") is not None else None,
        "start": numbers(rep["start"], 3, "start", path) if rep.get("start") is not None else None,
        "waypoints": [numbers(w, 2, f"waypoints[{i}]", path) for i, w in enumerate(json_list(rep, "waypoints", path))],
        "zones": [read_zone(z, i, path) for i, z in enumerate(json_list(rep, "zones", path))],
        "limits": read_limits(rep.get("limits") or {}, path),
        "predictions": os.path.join(run, str(rep.get("predictions") or "predictions.csv")),
    }


def read_summary(run):
    """RUN/summary.json as a dict, {} when the file is absent."""
    path = os.path.join(run, "summary.json")
    if not os.path.exists(path):
        return {}
    summary = read_json(path)
    if not isinstance(summary, dict):
        raise InputError(f"{path}: expected a JSON object")
    return summary


def read_predictions(path):
    """[(t_s [s], {column: array ordered by step})] per controller call; [] when the file is missing or empty."""
    if not os.path.exists(path):
        return []
    header, rows = read_rows(path)
    if not rows:
        return []
    sigma = []
    while f"s{len(sigma)}_x" in header and f"s{len(sigma)}_y" in header:
        sigma.append(len(sigma))
    names = PRED_COLUMNS + [f"s{k}_{a}" for k in sigma for a in "xy"]
    data = columns(path, header, rows, names)
    for n in ("t_s", "step"):
        bad = np.flatnonzero(~np.isfinite(data[n]))
        if bad.size:
            raise InputError(f"{path}: line {rows[bad[0]][0]}, column {n}: not finite")
    calls = []
    for t in np.unique(data["t_s"]):
        rows_t = np.flatnonzero(data["t_s"] == t)
        rows_t = rows_t[np.argsort(data["step"][rows_t], kind="stable")]
        call = {n: data[n][rows_t] for n in names}
        call["sigma"] = sigma
        calls.append((float(t), call))
    return calls


# ---------------------------------------------------------------- geometry

def ellipse_axes(cov, nsigma=NSIGMA):
    """(major, minor semi-axis [m], major-axis angle [rad] from +x) of the nsigma ellipse of a 2x2 covariance [m^2]."""
    lam, vec = np.linalg.eigh(np.asarray(cov, dtype=float))   # ascending eigenvalues
    lam = np.clip(lam, 0.0, None)                             # round-off may leave -0
    return nsigma * math.sqrt(lam[1]), nsigma * math.sqrt(lam[0]), math.atan2(vec[1, 1], vec[0, 1])


def ellipse_steps(n):
    """Indices of the predicted steps that get an ellipse: every ELLIPSE_EVERY-th and the last."""
    steps = list(range(0, n, ELLIPSE_EVERY))
    return steps + [n - 1] if n and steps[-1] != n - 1 else steps


def square_view(xs, ys, margin_frac=0.08, min_margin_m=5.0):
    """(x_lo, x_hi, y_lo, y_hi) [m]: a square around the finite points' bounding box plus a margin."""
    x = np.concatenate([np.ravel(v) for v in xs])
    y = np.concatenate([np.ravel(v) for v in ys])
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    cx, cy = 0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max())
    half = 0.5 * max(x.max() - x.min(), y.max() - y.min())
    half += max(min_margin_m, 2.0 * margin_frac * half)
    return cx - half, cx + half, cy - half, cy + half


def spans(mask):
    """(first, last) index pairs of the runs of True in a boolean array."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


# ---------------------------------------------------------------- drawing

def caption(report, summary):
    """Two-line figure title: scenario and seed, then the run's outcome from summary.json."""
    head = report["scenario"] or str(summary.get("scenario") or "run")
    seed = report["seed"] if report["seed"] is not None else summary.get("seed")
    if seed is not None:
        head += f" (seed {seed})"
    bits = []
    if isinstance(summary.get("goal_reached"), bool):
        bits.append("goal reached" if summary["goal_reached"] else "goal not reached")
    for key, fmt in (("collisions", "{:g} collisions"), ("rollovers", "{:g} rollovers"),
                     ("distance_m", "{:.0f} m"), ("duration_s", "{:.1f} s"), ("mean_speed_mps", "mean {:.1f} m/s")):
        v = summary.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            bits.append(fmt.format(v))
    if isinstance(summary.get("termination"), str) and summary["termination"]:
        bits.append("termination: " + summary["termination"])
    return head + ("\n" + " | ".join(bits) if bits else "")


def draw_world(ax, report, view, alpha=1.0):
    """Preview image, zone circles (labelled), waypoints and start pose; axes set to view [m]."""
    if report["world"] is not None:
        image, extent = report["world"]
        ax.imshow(image, extent=extent, origin="upper", alpha=alpha, zorder=0,
                  cmap="gray" if image.ndim == 2 else None)
    size = view[1] - view[0]
    for z in report["zones"]:
        (cx, cy), r = z["center"], z["radius_m"]
        ax.add_patch(Circle((cx, cy), r, fill=False, ec="tab:red", lw=1.5, ls="--", zorder=4))
        ax.text(cx, cy + r, z["name"], color="tab:red", ha="center", va="bottom", fontsize=9, zorder=6,
                bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75}, clip_on=True)
    if report["waypoints"]:
        w = np.array(report["waypoints"])
        ax.plot(w[:, 0], w[:, 1], "X", color="white", mec="black", ms=8, ls="none", zorder=5, label="waypoints")
    if report["start"] is not None:
        sx, sy, yaw = report["start"]
        ax.annotate("", xy=(sx + 0.06 * size * math.cos(yaw), sy + 0.06 * size * math.sin(yaw)), xytext=(sx, sy),
                    arrowprops={"arrowstyle": "->", "color": "black", "lw": 1.5}, zorder=6)
        ax.plot([sx], [sy], "*", color="gold", mec="black", ms=14, ls="none", zorder=6, label="start")
    ax.set_xlim(view[0], view[1])
    ax.set_ylim(view[2], view[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")


def colored_path(ax, x, y, values, cmap, norm):
    """The path x, y [m] as a LineCollection coloured by values (segment mean), over a black outline."""
    ax.plot(x, y, color="black", lw=4.5, zorder=2, solid_capstyle="round")
    points = np.column_stack([x, y])
    lc = LineCollection(np.stack([points[:-1], points[1:]], axis=1), cmap=cmap, norm=norm,
                        linewidths=3.0, zorder=3, capstyle="round")
    lc.set_array(0.5 * (values[:-1] + values[1:]))
    ax.add_collection(lc)
    return lc


def save(fig, path):
    try:
        fig.savefig(path, dpi=DPI, metadata={"Software": None})   # no version chunk: reproducible bytes
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e})")
    finally:
        plt.close(fig)
    return path


def speed_map(log, report, summary, channel, out_dir):
    """speed_vx.png / speed_vy.png: the path over the terrain coloured by v_x or v_y [m/s]."""
    key = "speed_" + channel.replace("_", "")
    v = log[channel]
    finite = v[np.isfinite(v)]
    if channel == "v_y":  # diverging, centred at 0
        m = max(float(np.abs(finite).max()) if finite.size else 0.0, 1e-3)
        cmap, norm = "RdBu_r", Normalize(-m, m)
    else:
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        cmap, norm = "plasma", Normalize(lo, hi if hi > lo else lo + 1e-3)
    fig, ax = plt.subplots(figsize=FIGSIZE[key], layout="constrained")
    draw_world(ax, report, square_view([log["p_x"]], [log["p_y"]]))
    lc = colored_path(ax, log["p_x"], log["p_y"], v, cmap, norm)
    fig.colorbar(lc, ax=ax, label=f"{channel} [m/s]", shrink=0.9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, framealpha=0.8)
    ax.set_title(caption(report, summary) + f"\npath coloured by {log['source'][channel]}", fontsize=9)
    return save(fig, os.path.join(out_dir, key + ".png"))


def draw_prediction(ax, call, color, label):
    """One controller call: mean path, 2-sigma ellipses, sigma points; returns the drawn extents' x, y [m]."""
    ax.plot(call["x"], call["y"], color=color, lw=1.8, zorder=4, label=label)
    xs, ys = [call["x"]], [call["y"]]
    for i in ellipse_steps(len(call["x"])):
        cov = [[call["P_xx"][i], call["P_xy"][i]], [call["P_xy"][i], call["P_yy"][i]]]
        if not (np.all(np.isfinite(cov)) and math.isfinite(call["x"][i]) and math.isfinite(call["y"][i])):
            continue
        a, b, angle = ellipse_axes(cov)
        ax.add_patch(Ellipse((call["x"][i], call["y"][i]), 2 * a, 2 * b, angle=math.degrees(angle),
                             fill=False, ec=color, lw=1.0, zorder=4))
        xs.append([call["x"][i] - a, call["x"][i] + a])
        ys.append([call["y"][i] - a, call["y"][i] + a])
    for k in call["sigma"]:
        ax.scatter(call[f"s{k}_x"], call[f"s{k}_y"], s=3, color=color, alpha=0.6, linewidths=0, zorder=3)
        xs.append(call[f"s{k}_x"])
        ys.append(call[f"s{k}_y"])
    return xs, ys


def uncertainty_map(log, report, summary, calls, out_dir):
    """uncertainty.png: driven path and, per controller call, the predicted belief."""
    fig, ax = plt.subplots(figsize=FIGSIZE["uncertainty"], layout="constrained")
    ax.plot(log["p_x"], log["p_y"], color="black", lw=1.5, zorder=3, label="driven path")
    xs, ys = [log["p_x"]], [log["p_y"]]
    for k, (t, call) in enumerate(calls):
        cx, cy = draw_prediction(ax, call, f"C{k % 10}", f"prediction at t = {t:.2f} s")
        xs += cx
        ys += cy
    draw_world(ax, report, square_view(xs, ys), alpha=0.6)
    if not calls:
        ax.text(0.5, 0.03, f"no predictions ({os.path.basename(report['predictions'])} missing or empty)",
                transform=ax.transAxes, ha="center", va="bottom", fontsize=9, zorder=7,
                bbox={"boxstyle": "round", "fc": "white", "ec": "gray"})
    ax.legend(loc="best", fontsize=8, framealpha=0.8)
    ax.set_title(caption(report, summary) + f"\npredicted mean, {NSIGMA:g}-sigma position ellipse every "
                 f"{ELLIPSE_EVERY}th step, dots: sigma points", fontsize=9)
    return save(fig, os.path.join(out_dir, "uncertainty.png"))


def threshold(ax, y, text, color):
    """A dashed horizontal limit at y, labelled at the right edge."""
    ax.axhline(y, ls="--", lw=1.0, color=color, zorder=1)
    ax.text(0.995, y, text, transform=ax.get_yaxis_transform(), ha="right", va="bottom" if y >= 0 else "top",
            fontsize=7, color=color, bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})


def zone_spans(axes, log, zones):
    """Shade the distance intervals [m] where the vehicle is inside a zone circle; label them in the top panel."""
    d = log["distance"]
    for k, z in enumerate(zones):
        (cx, cy), r = z["center"], z["radius_m"]
        for first, last in spans(np.hypot(log["p_x"] - cx, log["p_y"] - cy) <= r):
            for ax in axes:
                ax.axvspan(d[first], d[last], color=f"C{(k + 2) % 10}", alpha=0.15, lw=0, zorder=0)
            axes[0].text(0.5 * (d[first] + d[last]), 0.97, z["name"], ha="center", va="top", fontsize=8,
                         bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7},
                         transform=blended_transform_factory(axes[0].transData, axes[0].transAxes))


def profiles(log, report, summary, out_dir):
    """profiles.png: v_x [m/s], roll [rad], pitch [rad] against distance travelled [m]."""
    lim = report["limits"]
    d = log["distance"]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=FIGSIZE["profiles"], layout="constrained")
    axes[0].plot(d, log["v_x"], color="C0", lw=1.2)
    if "speed_max_mps" in lim:
        threshold(axes[0], lim["speed_max_mps"], f"speed max {lim['speed_max_mps']:g} m/s", "tab:red")
    axes[0].set_ylabel("v_x [m/s]")
    axes[1].plot(d, log["roll"], color="C0", lw=1.2)
    speeds = lim.get("roll_speed_mps") or [None, None]
    for r, s, color in zip(lim.get("roll_rad", []), speeds, ("tab:orange", "tab:red")):
        for sign in (1, -1):
            threshold(axes[1], sign * r, f"|roll| {r:g} rad" + (f" → {s:g} m/s" if s is not None else ""), color)
    axes[1].set_ylabel("roll [rad]\n(+ left side up)")
    axes[2].plot(d, log["pitch"], color="C0", lw=1.2)
    for key, sign, name in (("pitch_up", -1, "uphill"), ("pitch_down", 1, "downhill")):
        speeds = lim.get(key + "_speed_mps") or [None, None]
        for r, s, color in zip(lim.get(key + "_rad", []), speeds, ("tab:orange", "tab:red")):
            threshold(axes[2], sign * r, f"{name} {r:g} rad" + (f" → {s:g} m/s" if s is not None else ""), color)
    axes[2].set_ylabel("pitch [rad]\n(+ nose down)")
    axes[2].set_xlabel("distance travelled [m]")
    axes[2].set_xlim(0.0, max(float(d[-1]), 1e-3))
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.margins(y=0.1)
    zone_spans(axes, log, report["zones"])
    fig.suptitle(caption(report, summary), fontsize=9)
    return save(fig, os.path.join(out_dir, "profiles.png"))


# ---------------------------------------------------------------- main

def make_dir(path):
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise InputError(f"{path}: cannot create the output directory ({e})")


def main(argv):
    parser = argparse.ArgumentParser(prog=PROG, description="Figures of one beliefdrive drive run.")
    parser.add_argument("run", metavar="RUN", help="run directory written by beliefdrive drive --out RUN")
    parser.add_argument("--out", metavar="DIR", help="output directory (default RUN)")
    args = parser.parse_args(argv[1:])
    if IMPORT_ERROR is not None:
        print(f"{PROG}: error: matplotlib is not available ({IMPORT_ERROR}); apt-get install python3-matplotlib",
              file=sys.stderr)
        return 1
    out_dir = args.out or args.run
    try:
        if not os.path.isdir(args.run):
            raise InputError(f"{args.run}: not a directory")
        log = read_log(args.run)
        report = read_report(args.run)
        summary = read_summary(args.run)
        calls = read_predictions(report["predictions"])
        make_dir(out_dir)
        written = [speed_map(log, report, summary, "v_x", out_dir),
                   speed_map(log, report, summary, "v_y", out_dir),
                   uncertainty_map(log, report, summary, calls, out_dir),
                   profiles(log, report, summary, out_dir)]
    except InputError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
