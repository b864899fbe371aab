#!/usr/bin/python3
"""Tabulates `beliefdrive ablate` runs and checks the paper's ablation findings against them.

Usage: /usr/bin/python3 tools/plots/ablation_findings.py ROOT [--out FILE.md] [--csv FILE.csv]

ROOT holds one directory per suite, each the --out of `beliefdrive ablate --suite S` (its
ablation.json and summary.json). Writes Markdown: one table per suite (test-set median and mean of
NLL + c_pi, the paper's reported loss; median NLL alone; coverage; median final distance error;
best epoch; training time) and the findings table (each of the paper's conclusions, the numbers
it rests on, and whether they reproduce). --csv writes every variant as one row. Standard library
only. Exit 1 with a message naming the file for a missing or malformed input, 2 for usage errors.

"Better" is a lower test median of NLL + c_pi (the paper: "the reported statistics for all
comparisons have the regularization loss for consistency"), by more than LOSS_TIE; the distance
findings use the median final distance error [m], by more than DIST_TIE relative.
"""
import argparse
import csv
import math
import os
import sys

from plot_io import InputError, read_json

SUITES = ["structure", "architecture", "init", "loss", "tau", "size", "final"]
DIST_KEY = "median_final_distance_error_m"
# Differences smaller than these are ties, not findings: median NLL + c_pi summed over the horizon,
# and the relative difference of two distance errors.
LOSS_TIE = 2.0
DIST_TIE = 0.01


def number(value):
    """JSON number or null -> float (NaN for null)."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"not a number: {value!r}")
    return float(value)


def load_suite(directory):
    """One suite: {label: row}, in the suite's order, and the ablation.json header."""
    abl_path = os.path.join(directory, "ablation.json")
    sum_path = os.path.join(directory, "summary.json")
    abl = read_json(abl_path)
    summary = read_json(sum_path)
    if not isinstance(abl, dict) or not isinstance(abl.get("variants"), list):
        raise InputError(f"{abl_path}: no \"variants\" list")
    rows = {}
    for i, v in enumerate(abl["variants"]):
        if not isinstance(v, dict) or "label" not in v or "name" not in v:
            raise InputError(f"{abl_path}: variant {i} lacks \"label\" or \"name\"")
        row = {"suite": abl.get("suite", os.path.basename(directory)), "label": v["label"], "name": v["name"],
               "error": v.get("error", "")}
        try:
            row["best_epoch"] = int(v.get("best_epoch", -1)) + 1
            row["train_s"] = number(v.get("train_seconds"))
        except (TypeError, ValueError) as e:
            raise InputError(f"{abl_path}: variant {v['label']}: {e}")
        s = summary.get(v["name"]) if isinstance(summary, dict) else None
        if s is None and isinstance(summary, dict) and summary.get("model") == v["name"]:
            s = summary  # a one-model report keeps its fields at the top level
        if s is None:
            if not row["error"]:
                raise InputError(f"{sum_path}: no entry for variant {v['label']} ({v['name']})")
            for key in ("median_loss", "mean_loss", "median_nll", "coverage_68", "coverage_95", "dist"):
                row[key] = math.nan
        else:
            try:
                for key in ("median_loss", "mean_loss", "median_nll", "coverage_68", "coverage_95"):
                    row[key] = number(s.get(key))
                row["dist"] = number(s.get(DIST_KEY))
            except ValueError as e:
                raise InputError(f"{sum_path}: {v['name']}: {e}")
        rows[v["label"]] = row
    return rows, abl


def fmt(x, digits=1):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def suite_table(name, rows, header):
    preset = header.get("preset", {}) if isinstance(header, dict) else {}
    split = header.get("split", {}) if isinstance(header, dict) else {}
    lines = [f"### {name}", "",
             f"Preset `{preset.get('name', '?')}`: {preset.get('epochs', '?')} epochs, batch {preset.get('batch', '?')}, "
             f"lr {preset.get('lr', '?')}, {split.get('train_trajectories', '?')} training and "
             f"{split.get('test_trajectories', '?')} test trajectories of {preset.get('horizon_s', '?')} s; "
             f"seed {header.get('seed', '?') if isinstance(header, dict) else '?'}.", "",
             "| variant | median NLL + c_pi | mean NLL + c_pi | median NLL | coverage 68 % | coverage 95 % "
             "| median final distance error m | best epoch | train s |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows.values():
        if r["error"]:
            lines.append(f"| {r['label']} | failed: {r['error']} | | | | | | | |")
            continue
        lines.append(f"| {r['label']} | {fmt(r['median_loss'])} | {fmt(r['mean_loss'])} | {fmt(r['median_nll'])} | "
                     f"{fmt(r['coverage_68'], 3)} | {fmt(r['coverage_95'], 3)} | {fmt(r['dist'], 2)} | "
                     f"{r['best_epoch']} | {fmt(r['train_s'], 0)} |")
    return lines


# ---------------------------------------------------------------- findings

def metric(suites, suite, label, key):
    """One trained variant's value of key ("median_loss" or "dist"); KeyError when it is missing."""
    r = suites.get(suite, {}).get(label)
    if r is None or r["error"] or math.isnan(r[key]):
        raise KeyError(f"{suite}/{label}")
    return r[key]


def loss(suites, suite, label):
    return metric(suites, suite, label, "median_loss")


def dist(suites, suite, label):
    return metric(suites, suite, label, "dist")


def lt(a, b):
    """a is lower than b by more than a tie (median NLL + c_pi)."""
    return a < b - LOSS_TIE


def dist_lt(a, b):
    return a < b * (1.0 - DIST_TIE)


def ranked(suites, suite):
    """Labels of a suite that trained, best (lowest median loss) first."""
    rows = [r for r in suites.get(suite, {}).values() if not r["error"] and not math.isnan(r["median_loss"])]
    if not rows:
        raise KeyError(suite)
    return [r["label"] for r in sorted(rows, key=lambda r: r["median_loss"])]


def f_force_space(s):
    a, b = loss(s, "structure", "bline"), loss(s, "structure", "D")
    c, d = loss(s, "structure", "No PAG"), loss(s, "structure", "D No PAG")
    return lt(a, b) and lt(c, d), f"bline {a:.1f} vs D {b:.1f}; No PAG {c:.1f} vs D No PAG {d:.1f}"


def f_no_a_worst(s):
    order = ranked(s, "structure")
    return order[-1] == "No A", f"worst: {order[-1]} ({loss(s, 'structure', order[-1]):.1f}); No A ranks " \
                                f"{order.index('No A') + 1} of {len(order)} ({loss(s, 'structure', 'No A'):.1f})"


def f_no_ag_vs_no_a(s):
    a, b = loss(s, "structure", "No AG"), loss(s, "structure", "No A")
    return lt(a, b), f"No AG {a:.1f} vs No A {b:.1f}"


def f_hq_best(s):
    order = ranked(s, "structure")
    return order[0] == "HQ", f"best: {order[0]} ({loss(s, 'structure', order[0]):.1f}); HQ ranks " \
                             f"{order.index('HQ') + 1} ({loss(s, 'structure', 'HQ'):.1f}), bline {loss(s, 'structure', 'bline'):.1f}"


def f_c_worse(s):
    a, b = loss(s, "structure", "C"), loss(s, "structure", "bline")
    return lt(b, a), f"C {a:.1f} vs bline {b:.1f}"


def f_mean_net(s):
    b, f, l = loss(s, "architecture", "bline"), loss(s, "architecture", "M FNN"), loss(s, "architecture", "M LSTM")
    return lt(b, f) and lt(b, l), f"bline {b:.1f}, M FNN {f:.1f}, M LSTM {l:.1f}"


def f_diag_p0(s):
    dp, np_, dm, nm = (loss(s, "init", k) for k in ("D Pred", "ND Pred", "D Meta", "ND Meta"))
    return lt(dp, np_) and lt(dm, nm), f"D Pred {dp:.1f} vs ND Pred {np_:.1f}; D Meta {dm:.1f} vs ND Meta {nm:.1f}"


def f_pred_meta(s):
    p = min(loss(s, "init", "D Pred"), loss(s, "init", "ND Pred"))
    m = min(loss(s, "init", "D Meta"), loss(s, "init", "ND Meta"))
    return lt(p, m), f"best Pred {p:.1f} vs best Meta {m:.1f}"


def f_ta_best(s):
    order = ranked(s, "loss")
    return order[0] == "TA", f"best: {order[0]} ({loss(s, 'loss', order[0]):.1f}); TA {loss(s, 'loss', 'TA'):.1f}, " \
                             f"bline {loss(s, 'loss', 'bline'):.1f}"


def f_tau_init(s):
    a, b = loss(s, "tau", "0.0"), loss(s, "tau", "None")
    return lt(a, b), f"tau 0.0 {a:.1f} vs None {b:.1f}"


def f_tau_distance(s):
    a, b = dist(s, "tau", "1.0"), dist(s, "tau", "None")
    return dist_lt(a, b), f"tau 1.0 {a:.2f} m vs None {b:.2f} m ({(a / b - 1) * 100:+.0f} %; paper -20 %)"


def f_hidden(s):
    small, big = loss(s, "size", "hidden 2"), loss(s, "size", "hidden 32")
    return lt(big, small), f"hidden 2 {small:.1f}, bline (4) {loss(s, 'size', 'bline'):.1f}, 8 {loss(s, 'size', 'hidden 8'):.1f}, " \
                        f"16 {loss(s, 'size', 'hidden 16'):.1f}, 32 {big:.1f}"


def f_bline_plus(s):
    a, b = loss(s, "final", "bline+"), loss(s, "final", "bline")
    return lt(a, b), f"bline+ {a:.1f} vs bline {b:.1f}"


def f_bline_minus(s):
    a, b = loss(s, "final", "bline-"), loss(s, "final", "bline")
    return not lt(a, b), f"bline- {a:.1f} vs bline {b:.1f}"


def f_bline_fast(s):
    a, b = dist(s, "final", "bline fast"), dist(s, "final", "bline")
    ratio = a / b
    return 0.95 <= ratio <= 1.15, f"bline fast {a:.2f} m vs bline {b:.2f} m ({(ratio - 1) * 100:+.0f} %; paper +5 %)"


def f_networks(s):
    b, p, c = loss(s, "final", "bline"), loss(s, "final", "parametric"), loss(s, "final", "constant velocity")
    return lt(b, p) and lt(p, c), f"bline {b:.1f} < parametric {p:.1f} < constant velocity {c:.1f}"


FINDINGS = [
    ("Force space beats direct compensation (bline < D, No PAG < D No PAG)", f_force_space),
    ("No A is the worst structure", f_no_a_worst),
    ("Matching structure: No AG beats No A", f_no_ag_vs_no_a),
    ("HQ is the best structure", f_hq_best),
    ("A combined network (C) is worse than bline", f_c_worse),
    ("The I-LSTM mean network beats an FNN and an uninitialised LSTM", f_mean_net),
    ("A diagonal P0 beats a full one", f_diag_p0),
    ("Pred (P0 from the init network) beats Meta", f_pred_meta),
    ("TA is the best loss change", f_ta_best),
    ("Initialising from the current state (tau 0.0) beats none", f_tau_init),
    ("A longer history (tau 1.0) lowers the distance error against None", f_tau_distance),
    ("A larger predictor hidden size helps (32 < 2)", f_hidden),
    ("bline+ beats bline", f_bline_plus),
    ("bline- is worse than bline (the paper: slightly)", f_bline_minus),
    ("bline fast is about 5 % worse in distance error", f_bline_fast),
    ("Networks help: bline < parametric < constant velocity", f_networks),
]


def findings_table(suites):
    lines = ["| paper's finding | measured | reproduced |", "| --- | --- | --- |"]
    results = []
    for text, check in FINDINGS:
        try:
            ok, detail = check(suites)
            verdict = "yes" if ok else "no"
        except KeyError as e:
            ok, detail, verdict = None, f"not measured ({e.args[0]} missing or failed)", "-"
        results.append((text, ok, detail))
        lines.append(f"| {text} | {detail} | {verdict} |")
    return lines, results


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="directory with one `beliefdrive ablate --out` directory per suite")
    ap.add_argument("--out", help="Markdown file (default: standard output)")
    ap.add_argument("--csv", help="one row per variant")
    args = ap.parse_args(argv)
    if not os.path.isdir(args.root):
        print(f"ablation_findings.py: {args.root}: not a directory", file=sys.stderr)
        return 1
    suites, headers = {}, {}
    try:
        for name in SUITES:
            d = os.path.join(args.root, name)
            if os.path.isdir(d):
                suites[name], headers[name] = load_suite(d)
    except InputError as e:
        print(f"ablation_findings.py: {e}", file=sys.stderr)
        return 1
    if not suites:
        print(f"ablation_findings.py: {args.root}: no suite directory ({', '.join(SUITES)})", file=sys.stderr)
        return 1
    lines, _ = findings_table(suites)
    out = ["## Findings", ""] + lines + ["", "## Suites", ""]
    for name in SUITES:
        if name in suites:
            out += suite_table(name, suites[name], headers[name]) + [""]
    text = "\n".join(out)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
        print(args.out)
    else:
        print(text)
    if args.csv:
        keys = ["suite", "label", "name", "median_loss", "mean_loss", "median_nll", "coverage_68", "coverage_95",
                "dist", "best_epoch", "train_s", "error"]
        with open(args.csv, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            for name in SUITES:
                for r in suites.get(name, {}).values():
                    w.writerow({k: r[k] for k in keys})
        print(args.csv)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
