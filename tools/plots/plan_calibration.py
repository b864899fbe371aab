#!/usr/bin/python3
"""How honest the plans' covariance is in closed loop.

Usage: /usr/bin/python3 tools/plots/plan_calibration.py RUN [RUN ...] [--taus 0.2,0.6,1]

For every controller call saved in RUN/predictions.csv (the plan's mean x, y, yaw and the position
covariance P_xx, P_xy, P_yy at each step) and each horizon time tau, the true position of
RUN/log.csv (true_p_x, true_p_y, linearly interpolated in t) at t + tau, minus the plan's mean,
rotated into the plan's heading frame at that step: e_lon along it, e_lat to its left [m]. Prints a
Markdown table per tau: the count, the RMS of each error, the mean predicted standard deviation
(sqrt of the rotated covariance's diagonal), the RMS of the normalised error z = e / sigma (1 for
an honest Gaussian) and the fraction of |z_lat| > 2 (0.05 for an honest Gaussian). In closed loop
the vehicle follows later plans, not this one, so beyond a fraction of a second z measures how far
replanning moves the path, not the model's error. Exit 1 naming the file for a missing or
malformed input, 2 for a usage error.
"""
import csv
import math
import sys

DEFAULT_TAUS = [0.1, 0.2, 0.4, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0]


class InputError(Exception):
    pass


def read_columns(path, names):
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            missing = [n for n in names if n not in (reader.fieldnames or [])]
            if missing:
                raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
            rows = []
            for line, row in enumerate(reader, start=2):
                try:
                    values = [float(row[n]) for n in names]
                except (TypeError, ValueError):
                    raise InputError(f"{path}:{line}: a non-numeric value in {', '.join(names)}")
                if not all(math.isfinite(v) for v in values):
                    raise InputError(f"{path}:{line}: a non-finite value in {', '.join(names)}")
                rows.append(values)
            return rows
    except OSError as e:
        raise InputError(f"{path}: {e.strerror}")


def interpolate(times, values, t):
    """values at t, linear between the samples; None outside [times[0], times[-1]]."""
    if not times or t < times[0] or t > times[-1]:
        return None
    lo, hi = 0, len(times) - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if times[mid] <= t:
            lo = mid
        else:
            hi = mid
    if times[hi] == times[lo]:
        return values[lo]
    w = (t - times[lo]) / (times[hi] - times[lo])
    return [a + w * (b - a) for a, b in zip(values[lo], values[hi])]


def errors(run, taus):
    """{tau: [(e_lon, e_lat, sigma_lon, sigma_lat)]} of one run directory."""
    log = read_columns(f"{run}/log.csv", ["t", "true_p_x", "true_p_y"])
    times = [r[0] for r in log]
    positions = [r[1:] for r in log]
    names = ["t_s", "t_pred_s", "x", "y", "yaw", "P_xx", "P_xy", "P_yy"]
    out = {tau: [] for tau in taus}
    for t0, tp, x, y, yaw, pxx, pxy, pyy in read_columns(f"{run}/predictions.csv", names):
        tau = round(tp - t0, 6)
        match = [k for k in taus if abs(k - tau) < 1e-6]
        true = interpolate(times, positions, tp)
        if not match or true is None:
            continue
        c, s = math.cos(yaw), math.sin(yaw)
        ex, ey = true[0] - x, true[1] - y
        var_lon = c * c * pxx + 2 * c * s * pxy + s * s * pyy
        var_lat = s * s * pxx - 2 * c * s * pxy + c * c * pyy
        if var_lon <= 0.0 or var_lat <= 0.0:
            raise InputError(f"{run}/predictions.csv: a non-positive position variance at t_s {t0}, t_pred_s {tp}")
        out[match[0]].append((c * ex + s * ey, -s * ex + c * ey, math.sqrt(var_lon), math.sqrt(var_lat)))
    return out


def table(runs, taus):
    rows = {tau: [] for tau in taus}
    for run in runs:
        for tau, e in errors(run, taus).items():
            rows[tau].extend(e)
    lines = ["| tau s | n | RMS e_lon m | mean sigma_lon m | RMS z_lon | RMS e_lat m | mean sigma_lat m | RMS z_lat | share abs(z_lat) > 2 |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rms = lambda v: math.sqrt(sum(a * a for a in v) / len(v))
    for tau in taus:
        e = rows[tau]
        if not e:
            continue
        z_lat = [a[1] / a[3] for a in e]
        lines.append(f"| {tau:g} | {len(e)} | {rms([a[0] for a in e]):.3f} | {sum(a[2] for a in e) / len(e):.3f} | "
                     f"{rms([a[0] / a[2] for a in e]):.2f} | {rms([a[1] for a in e]):.3f} | "
                     f"{sum(a[3] for a in e) / len(e):.3f} | {rms(z_lat):.2f} | "
                     f"{sum(abs(z) > 2 for z in z_lat) / len(e):.2f} |")
    return "\n".join(lines)


def main(argv):
    args, taus = [], DEFAULT_TAUS
    i = 0
    while i < len(argv):
        if argv[i] == "--taus":
            if i + 1 >= len(argv):
                print("usage: --taus needs a list, e.g. 0.2,1", file=sys.stderr)
                return 2
            try:
                taus = [float(v) for v in argv[i + 1].split(",")]
            except ValueError:
                print(f"usage: --taus: not numbers: {argv[i + 1]}", file=sys.stderr)
                return 2
            i += 2
        else:
            args.append(argv[i])
            i += 1
    if not args:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    try:
        print(table(args, taus))
    except InputError as e:
        print(f"plan_calibration: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
