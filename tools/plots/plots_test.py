#!/usr/bin/python3
"""Tests of drive_report.py and compare_runs.py on a synthetic run directory.

Run: /usr/bin/python3 tools/plots/plots_test.py   (exit 77, ctest's skip code, without matplotlib)
"""
import csv
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
DRIVE_REPORT = os.path.join(HERE, "drive_report.py")
COMPARE_RUNS = os.path.join(HERE, "compare_runs.py")
TRAINING_CURVES = os.path.join(HERE, "training_curves.py")
ABLATION_FINDINGS = os.path.join(HERE, "ablation_findings.py")
COVERAGE_BY_TERRAIN = os.path.join(HERE, "coverage_by_terrain.py")
PLAN_CALIBRATION = os.path.join(HERE, "plan_calibration.py")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DRIVE_PNGS = ["speed_vx.png", "speed_vy.png", "uncertainty.png", "profiles.png"]

try:
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.image as mpimg
except ImportError as e:
    np = None
    IMPORT_ERROR = e
else:
    IMPORT_ERROR = None


def load_module(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- synthetic run

LOG_HEADER = ["t", "terrain_class", "p_x", "p_y", "yaw", "roll", "pitch", "v_x", "v_y", "throttle", "brake",
              "steering", "true_v_y", "true_p_x", "true_p_y", "true_v_x", "true_roll", "true_pitch"]


def log_rows(n=600, dt=0.02):
    """A curved path (arc of radius 40 m, 60 m long) with a speed that rises and falls: rows as dicts."""
    rows = []
    s = 0.0
    for i in range(n):
        t = i * dt
        v = 4.0 + 6.0 * math.sin(math.pi * i / (n - 1))          # [m/s]
        theta = s / 40.0                                           # [rad] along the arc
        x, y = 40.0 * math.sin(theta), 40.0 * (1.0 - math.cos(theta))
        vy = 0.8 * math.sin(2.0 * math.pi * t / 4.0)
        rows.append({"t": t, "terrain_class": "grass" if i % 100 < 50 else "dirt",
                     "p_x": x + 0.1, "p_y": y - 0.1, "yaw": theta, "roll": 0.2 * math.sin(t), "pitch": 0.1 * math.cos(t),
                     "v_x": v - 0.1, "v_y": vy, "throttle": 0.3, "brake": 0.0, "steering": 0.1,
                     "true_p_x": x, "true_p_y": y, "true_v_x": v, "true_v_y": vy,
                     "true_roll": 0.25 * math.sin(t), "true_pitch": 0.3 * math.cos(0.7 * t)})
        s += v * dt
    return rows


def write_log(run, rows, header=LOG_HEADER):
    with open(os.path.join(run, "log.csv"), "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow([r[c] if isinstance(r[c], str) else f"{r[c]:.6f}" for c in header])


def write_predictions(run, rows):
    """Two controller calls (t_s = 2 s and 6 s), 40 steps each, growing PD covariances and 9 sigma points."""
    header = ["t_s", "step", "t_pred_s", "x", "y", "yaw", "v_x", "P_xx", "P_xy", "P_xyaw", "P_xv", "P_yy",
              "P_yyaw", "P_yv", "P_yawyaw", "P_yawv", "P_vv"] + [f"s{k}_{a}" for k in range(9) for a in "xy"]
    dt = 0.02 * 5
    with open(os.path.join(run, "predictions.csv"), "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for t_s in (2.0, 6.0):
            r0 = rows[int(t_s / 0.02)]
            x, y, yaw, v = r0["true_p_x"], r0["true_p_y"], r0["yaw"], r0["true_v_x"]
            for step in range(40):
                g = 0.05 + 0.1 * step                            # variance growth [m^2]
                a = np.array([[g, 0.3 * g, 0.0, 0.0], [0.0, 0.5 * g, 0.0, 0.0],
                              [0.01 * g, 0.0, 0.1, 0.0], [0.0, 0.02, 0.0, 0.2]])
                p = a @ a.T + 1e-3 * np.eye(4)                  # symmetric positive definite
                mean = np.array([x, y, yaw, v])
                chol = np.linalg.cholesky(2.0 ** 2 * p)         # sigma_point_scale 2
                sigma = [mean] + [mean + chol[:, i] for i in range(4)] + [mean - chol[:, i] for i in range(4)]
                cov = [p[0, 0], p[0, 1], p[0, 2], p[0, 3], p[1, 1], p[1, 2], p[1, 3], p[2, 2], p[2, 3], p[3, 3]]
                w.writerow([t_s, step, t_s + step * dt, x, y, yaw, v] + cov + [c for s in sigma for c in s[:2]])
                x += v * dt * math.cos(yaw)
                y += v * dt * math.sin(yaw)
                yaw += 0.01


def make_run(root, name="run_a"):
    run = os.path.join(root, name)
    os.makedirs(run)
    yy, xx = np.mgrid[0:64, 0:64] / 63.0
    mpimg.imsave(os.path.join(run, "world_preview.png"),
                 np.dstack([0.4 + 0.3 * xx, 0.5 + 0.2 * yy, 0.3 + 0.1 * xx * yy]), origin="upper")
    rows = log_rows()
    write_log(run, rows)
    write_predictions(run, rows)
    report = {"scenario": "narrow_gap", "seed": 1,
              "world": {"preview": "world_preview.png", "x_min": -80.0, "x_max": 80.0, "y_min": -80.0, "y_max": 80.0},
              "start": [0.0, 0.0, 0.0], "waypoints": [[30.0, 15.0], [50.0, 40.0]],
              "zones": [{"name": "gap", "center": [30.0, 12.0], "radius_m": 8.0}],
              "limits": {"speed_max_mps": 15.0, "roll_rad": [0.15, 0.3], "roll_speed_mps": [6.0, 2.0],
                         "pitch_up_rad": [0.3, 0.8], "pitch_up_speed_mps": [8.0, 4.0],
                         "pitch_down_rad": [0.2, 0.4], "pitch_down_speed_mps": [4.0, 2.0]},
              "sigma_point_scale": 2.0, "predictions": "predictions.csv"}
    with open(os.path.join(run, "report.json"), "w", encoding="utf-8") as f:
        json.dump(report, f)
    summary = {"scenario": "narrow_gap", "goal_reached": True, "collisions": 0, "rollovers": 0, "distance_m": 60.0,
               "duration_s": 12.0, "mean_speed_mps": 7.8, "seed": 1, "termination": "goal", "extra_key": [1, 2]}
    with open(os.path.join(run, "summary.json"), "w", encoding="utf-8") as f:
        json.dump(summary, f)
    return run, rows


def run_script(*args):
    return subprocess.run([sys.executable] + list(args), capture_output=True, text=True, timeout=300)


# ---------------------------------------------------------------- tests

class PlotsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.root = tempfile.mkdtemp(prefix="plots_test_")
        cls.run_dir, cls.rows = make_run(cls.root)
        cls.dr = load_module("drive_report_under_test", DRIVE_REPORT)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.root, ignore_errors=True)

    def out(self, name):
        path = os.path.join(self.root, name)
        os.makedirs(path, exist_ok=True)
        return path

    def copy_run(self, name):
        path = os.path.join(self.root, name)
        shutil.copytree(self.run_dir, path)
        return path

    def assert_png(self, path, figsize, dpi):
        self.assertTrue(os.path.isfile(path), path)
        with open(path, "rb") as f:
            self.assertEqual(f.read(8), PNG_SIGNATURE, path)
        height, width = mpimg.imread(path).shape[:2]
        self.assertEqual((width, height), (round(figsize[0] * dpi), round(figsize[1] * dpi)), path)

    def assert_input_error(self, result, prog, *needles):
        self.assertEqual(result.returncode, 2, result.stderr)
        self.assertNotIn("Traceback", result.stderr)
        lines = [l for l in result.stderr.splitlines() if l.startswith(prog + ": error:")]
        self.assertEqual(len(lines), 1, result.stderr)
        for needle in needles:
            self.assertIn(needle, lines[0])

    def test_drive_report_writes_deterministic_pngs(self):
        outs = [self.out("det1"), self.out("det2")]
        for out in outs:
            r = run_script(DRIVE_REPORT, self.run_dir, "--out", out)
            self.assertEqual(r.returncode, 0, r.stderr)
            self.assertEqual(r.stdout.split(), [os.path.join(out, p) for p in DRIVE_PNGS])
        for name in DRIVE_PNGS:
            self.assert_png(os.path.join(outs[0], name), self.dr.FIGSIZE[name[:-4]], self.dr.DPI)
            with open(os.path.join(outs[0], name), "rb") as a, open(os.path.join(outs[1], name), "rb") as b:
                self.assertEqual(a.read(), b.read(), f"{name} differs between two runs")

    def test_default_out_is_the_run_dir(self):
        run = self.copy_run("default_out")
        r = run_script(DRIVE_REPORT, run)
        self.assertEqual(r.returncode, 0, r.stderr)
        for name in DRIVE_PNGS:
            self.assertTrue(os.path.isfile(os.path.join(run, name)))

    def test_speed_colouring_depends_on_v_x(self):
        run = self.copy_run("reversed_vx")
        rows = [dict(r) for r in self.rows]
        for i, r in enumerate(rows):  # a ramp instead of the rise and fall; same path
            r["v_x"] = r["true_v_x"] = 2.0 + 10.0 * i / (len(rows) - 1)
        write_log(run, rows)
        out_a, out_b = self.out("vx_a"), self.out("vx_b")
        self.assertEqual(run_script(DRIVE_REPORT, self.run_dir, "--out", out_a).returncode, 0)
        self.assertEqual(run_script(DRIVE_REPORT, run, "--out", out_b).returncode, 0)
        a = mpimg.imread(os.path.join(out_a, "speed_vx.png"))
        b = mpimg.imread(os.path.join(out_b, "speed_vx.png"))
        self.assertGreater(np.abs(a - b).sum(), 100.0, "speed_vx.png does not depend on v_x")

    def test_missing_predictions_still_draws(self):
        run = self.copy_run("no_predictions")
        os.remove(os.path.join(run, "predictions.csv"))
        r = run_script(DRIVE_REPORT, run)
        self.assertEqual(r.returncode, 0, r.stderr)
        self.assert_png(os.path.join(run, "uncertainty.png"), self.dr.FIGSIZE["uncertainty"], self.dr.DPI)
        open(os.path.join(run, "predictions.csv"), "w").close()  # empty file
        self.assertEqual(run_script(DRIVE_REPORT, run).returncode, 0)

    def test_missing_v_x_column(self):
        run = self.copy_run("no_vx")
        write_log(run, self.rows, [c for c in LOG_HEADER if c not in ("v_x", "true_v_x")])
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "v_x", "log.csv")

    def test_non_numeric_cell_names_line_and_column(self):
        run = self.copy_run("non_numeric")
        rows = [dict(r) for r in self.rows]
        rows[9]["true_roll"] = "abc"  # data row 10 = line 11 of the file
        write_log(run, rows)
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "line 11", "true_roll", "log.csv")

    def test_nan_position(self):
        run = self.copy_run("nan_position")
        rows = [dict(r) for r in self.rows]
        rows[4]["true_p_y"] = float("nan")
        write_log(run, rows)
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "line 6", "true_p_y")

    def test_missing_files(self):
        run = self.copy_run("missing_files")
        os.remove(os.path.join(run, "world_preview.png"))
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "world_preview.png")
        os.remove(os.path.join(run, "report.json"))
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "report.json")
        os.remove(os.path.join(run, "log.csv"))
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "log.csv")

    def test_bad_prediction_column(self):
        run = self.copy_run("bad_predictions")
        path = os.path.join(run, "predictions.csv")
        with open(path, encoding="utf-8") as f:
            text = f.read()
        with open(path, "w", encoding="utf-8") as f:
            f.write(text.replace("P_xy,", "P_xy_typo,", 1))
        self.assert_input_error(run_script(DRIVE_REPORT, run), "drive_report.py", "P_xy", "predictions.csv")

    def test_compare_runs(self):
        run_b = self.copy_run("run_b")
        rows = [dict(r) for r in self.rows]
        for r in rows:
            r["true_v_x"] *= 0.7
        write_log(run_b, rows)
        out = self.out("compare")
        r = run_script(COMPARE_RUNS, "--out", out, "--labels", "CVaR,mean", self.run_dir, run_b)
        self.assertEqual(r.returncode, 0, r.stderr)
        path = os.path.join(out, "speed_profiles.png")
        self.assertEqual(r.stdout.split(), [path])
        cr = load_module("compare_runs_under_test", COMPARE_RUNS)
        self.assert_png(path, cr.FIGSIZE, self.dr.DPI)
        with open(path, "rb") as f:
            first = f.read()
        self.assertEqual(run_script(COMPARE_RUNS, "--out", out, "--labels", "CVaR,mean", self.run_dir, run_b).returncode, 0)
        with open(path, "rb") as f:
            self.assertEqual(f.read(), first)
        self.assertEqual(run_script(COMPARE_RUNS, "--out", self.out("compare_default"), self.run_dir).returncode, 0)

    def test_compare_runs_errors(self):
        out = self.out("compare_err")
        self.assert_input_error(run_script(COMPARE_RUNS, "--out", out, "--labels", "A,B,C", self.run_dir),
                                "compare_runs.py", "--labels")
        run = self.copy_run("compare_no_vy")
        write_log(run, self.rows, [c for c in LOG_HEADER if c not in ("v_y", "true_v_y")])
        self.assert_input_error(run_script(COMPARE_RUNS, "--out", out, self.run_dir, run), "compare_runs.py", "v_y")

    def write_train_log(self, name, trajectories, horizon, rows, horizon_line=True):
        path = os.path.join(self.root, name)
        with open(path, "w", encoding="utf-8") as f:
            f.write("data: 3 logs\n")
            f.write(f"train trajectories {trajectories}, validation 5\nseed 0\n")
            if horizon_line:
                f.write(f"horizon steps {horizon}\n")
            f.write("epoch lr train_loss val_loss val_median val_nll jittered seconds\n")
            for e, (val, seconds) in enumerate(rows):
                f.write(f"{e} 0.001 10.0 {val} {val - 1.0} {val - 0.5} 0 {seconds}\n")
            f.write(f"{len(rows)} epochs, best epoch 0 with mean validation loss {rows[0][0]}\n")
        return path

    def test_training_curves_put_runs_on_trajectory_steps(self):
        a = self.write_train_log("a.train.txt", 100, 250, [(5.0, 10.0), (3.0, 12.0)])
        b = self.write_train_log("b.train.txt", 40, 50, [(7.0, 1.5), (6.0, 2.5), (4.0, 1.0)])
        png = os.path.join(self.out("curves"), "curves.png")
        r = run_script(TRAINING_CURVES, "--out", png, "A=" + a, "B, with a comma=" + b)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(png, "rb") as f:
            self.assertEqual(f.read(8), PNG_SIGNATURE)
        with open(os.path.splitext(png)[0] + ".csv", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        # One epoch = trajectories x horizon steps; seconds accumulate over the epochs.
        got = [(r["label"], int(r["trajectory_steps"]), float(r["seconds"]), float(r["val_loss"])) for r in rows]
        self.assertEqual(got, [("A", 25000, 10.0, 5.0), ("A", 50000, 22.0, 3.0),
                               ("B, with a comma", 2000, 1.5, 7.0), ("B, with a comma", 4000, 4.0, 6.0),
                               ("B, with a comma", 6000, 5.0, 4.0)])

    def test_training_curves_errors(self):
        png = os.path.join(self.out("curves_err"), "c.png")
        old = self.write_train_log("old.train.txt", 10, 0, [(1.0, 1.0)], horizon_line=False)
        r = run_script(TRAINING_CURVES, "--out", png, "old=" + old)
        self.assertEqual(r.returncode, 1)
        self.assertIn("horizon steps", r.stderr)
        self.assertNotIn("Traceback", r.stderr)
        r = run_script(TRAINING_CURVES, "--out", png, "x=" + os.path.join(self.root, "missing.train.txt"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("missing.train.txt", r.stderr)
        self.assertEqual(run_script(TRAINING_CURVES, "--out", png, old).returncode, 2)  # no LABEL=

    def write_suite(self, root, suite, losses, dists=None, failed=()):
        """An `ablate --out` directory: ablation.json and summary.json with the given median losses."""
        d = os.path.join(root, suite)
        os.makedirs(d, exist_ok=True)
        names = {label: label.lower().replace(" ", "_").replace("+", "_plus") for label in losses}
        variants, summary = [], {"models": []}
        for i, (label, value) in enumerate(losses.items()):
            v = {"label": label, "name": names[label], "epochs": 10, "best_epoch": i, "train_seconds": 12.5}
            if label in failed:
                v["error"] = "non-finite loss"
            else:
                summary["models"].append(names[label])
                summary[names[label]] = {"model": names[label], "median_loss": value, "mean_loss": value + 100.0,
                                         "median_nll": value - 1.0, "coverage_68": 0.7, "coverage_95": 0.94,
                                         "median_final_distance_error_m": (dists or {}).get(label, 1.0)}
            variants.append(v)
        with open(os.path.join(d, "ablation.json"), "w", encoding="utf-8") as f:
            json.dump({"suite": suite, "preset": {"name": "medium", "epochs": 10}, "seed": 0, "variants": variants}, f)
        with open(os.path.join(d, "summary.json"), "w", encoding="utf-8") as f:
            json.dump(summary, f)
        return d

    def findings(self, root):
        md = os.path.join(root, "findings.md")
        r = run_script(ABLATION_FINDINGS, root, "--out", md, "--csv", os.path.join(root, "rows.csv"))
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(md, encoding="utf-8") as f:
            text = f.read()
        verdicts = {}
        for line in text.splitlines():
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) == 3 and cells[2] in ("yes", "no", "-"):
                verdicts[cells[0]] = cells[2]
        return text, verdicts

    def test_ablation_findings_follow_the_numbers(self):
        root = self.out("ablation_a")
        structure = {"bline": -100.0, "D": -90.0, "No PAG": 50.0, "D No PAG": 60.0, "No AG": 10.0, "No A": 80.0,
                     "No G": -95.0, "No Prior": -99.0, "C": -50.0, "Large Q": -101.0, "HQ": -120.0}
        self.write_suite(root, "structure", structure)
        self.write_suite(root, "final", {"bline": -100.0, "bline+": -110.0, "bline-": -98.0, "bline fast": -90.0,
                                         "parametric": 0.0, "constant velocity": 500.0},
                         dists={"bline": 2.0, "bline fast": 2.1})
        _, v = self.findings(root)
        self.assertEqual(v["Force space beats direct compensation (bline < D, No PAG < D No PAG)"], "yes")
        self.assertEqual(v["No A is the worst structure"], "yes")
        self.assertEqual(v["HQ is the best structure"], "yes")
        self.assertEqual(v["A combined network (C) is worse than bline"], "yes")
        self.assertEqual(v["bline+ beats bline"], "yes")
        self.assertEqual(v["bline fast is about 5 % worse in distance error"], "yes")    # +5 %
        self.assertEqual(v["Networks help: bline < parametric < constant velocity"], "yes")
        self.assertEqual(v["TA is the best loss change"], "-")                            # suite not run
        with open(os.path.join(root, "rows.csv"), encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        self.assertEqual(len(rows), len(structure) + 6)
        self.assertEqual(float(rows[0]["median_loss"]), -100.0)

        # The same suites with the orderings reversed: the verdicts follow.
        root = self.out("ablation_b")
        structure.update({"D": -130.0, "No A": 0.0, "HQ": -60.0, "C": -99.0})  # C within a tie of bline
        self.write_suite(root, "structure", structure)
        self.write_suite(root, "final", {"bline": -100.0, "bline+": -90.0, "bline-": -98.0, "bline fast": -90.0,
                                         "parametric": 0.0, "constant velocity": 500.0},
                         dists={"bline": 2.0, "bline fast": 3.0})
        text, v = self.findings(root)
        self.assertEqual(v["Force space beats direct compensation (bline < D, No PAG < D No PAG)"], "no")
        self.assertEqual(v["No A is the worst structure"], "no")
        self.assertEqual(v["HQ is the best structure"], "no")
        self.assertEqual(v["bline+ beats bline"], "no")
        self.assertEqual(v["bline fast is about 5 % worse in distance error"], "no")     # +50 %
        self.assertIn("worst: D No PAG", text)
        self.assertEqual(v["A combined network (C) is worse than bline"], "no")

    def test_ablation_findings_errors(self):
        root = self.out("ablation_err")
        self.write_suite(root, "final", {"bline": -100.0, "bline+": -90.0}, failed=("bline+",))
        text, v = self.findings(root)                     # a failed variant is reported, not fatal
        self.assertIn("failed: non-finite loss", text)
        self.assertEqual(v["bline+ beats bline"], "-")
        with open(os.path.join(root, "final", "summary.json"), "w", encoding="utf-8") as f:
            f.write("{ truncated")
        r = run_script(ABLATION_FINDINGS, root)
        self.assertEqual(r.returncode, 1)
        self.assertIn(os.path.join("final", "summary.json"), r.stderr)
        self.assertNotIn("Traceback", r.stderr)
        r = run_script(ABLATION_FINDINGS, os.path.join(root, "nowhere"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("nowhere", r.stderr)

    def write_eval(self, name, windows):
        """An `eval --out` folder with one model whose trajectories lie on a 20 s log: dirt until
        t = 10 s, mud after; |roll| 0.5 rad from t = 15 s. windows: [(t0, inside_68, inside_95, dist)]."""
        d = self.out(name)
        log = os.path.join(d, "episode.csv")
        with open(log, "w", encoding="utf-8") as f:
            f.write("# units: s,rad,id\nt,roll,terrain_class\n")
            for i in range(1001):
                t = i * 0.02
                f.write(f"{t:.2f},{-0.5 if t >= 15.0 else 0.05},{3 if t >= 10.0 else 0}\n")
        os.makedirs(os.path.join(d, "m"), exist_ok=True)
        with open(os.path.join(d, "m", "trajectories.csv"), "w", encoding="utf-8") as f:
            f.write("trajectory,source,t0_s,nll,final_distance_m,inside_68,inside_95\n")
            for k, (t0, c68, c95, dist) in enumerate(windows):
                f.write(f"{k},{log},{t0},-1.0,{dist},{c68},{c95}\n")
        return d

    def test_coverage_by_terrain_groups_windows_by_class_and_roll(self):
        # 0 and 2: dirt, low roll; 5.5 (5.5-10.5 s): mostly dirt; 11 (11-16 s): mud, reaches the roll.
        windows = [(0.0, 0.9, 1.0, 1.0), (2.0, 0.7, 0.9, 3.0), (5.5, 0.5, 0.8, 2.0), (11.0, 0.1, 0.2, 9.0)]
        d = self.write_eval("cov_eval", windows)
        out_csv = os.path.join(d, "groups.csv")
        r = run_script(COVERAGE_BY_TERRAIN, d, "--csv", out_csv)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out_csv, encoding="utf-8") as f:
            rows = {row["group"]: row for row in csv.DictReader(f)}
        self.assertEqual(sorted(rows), ["dirt", "mud", "roll <= 0.3 rad", "roll > 0.3 rad"])
        dirt, mud = windows[:3], windows[3:]
        for key, members in (("dirt", dirt), ("mud", mud), ("roll <= 0.3 rad", dirt), ("roll > 0.3 rad", mud)):
            self.assertEqual(int(rows[key]["windows"]), len(members))
            self.assertAlmostEqual(float(rows[key]["coverage_68"]), sum(w[1] for w in members) / len(members))
            self.assertAlmostEqual(float(rows[key]["coverage_95"]), sum(w[2] for w in members) / len(members))
            self.assertAlmostEqual(float(rows[key]["share_under_half_95"]),
                                   sum(w[2] < 0.5 for w in members) / len(members))
        self.assertAlmostEqual(float(rows["dirt"]["median_final_distance_m"]), 2.0)
        # A split above 0.5 rad moves the mud window into the low-roll group.
        r = run_script(COVERAGE_BY_TERRAIN, d, "--roll-split", "0.6", "--csv", out_csv)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out_csv, encoding="utf-8") as f:
            rows = {row["group"]: row for row in csv.DictReader(f)}
        self.assertEqual(int(rows["roll <= 0.6 rad"]["windows"]), 4)

    def test_coverage_by_terrain_groups_windows_by_rear_slip(self):
        # A log with v_x = 4 m/s whose rear wheels spin at 4 / 0.32 rad/s (no slip) until t = 8 s and
        # at 1.5 times that after (slip 0.5). Windows start 0.2 s (the history) before their
        # prediction: t0 = 2 starts rolling, t0 = 7.9 and 12 start slipping.
        d = self.out("cov_slip")
        log = os.path.join(d, "episode.csv")
        with open(log, "w", encoding="utf-8") as f:
            f.write("# units: s,rad,id,m/s,rad/s,rad/s\nt,roll,terrain_class,v_x,wheel_speed_rl,wheel_speed_rr\n")
            for i in range(1001):
                t = i * 0.02
                spin = 4.0 / 0.32 * (1.5 if t >= 8.0 else 1.0)
                f.write(f"{t:.2f},0.0,0,4.0,{spin},{spin}\n")
        os.makedirs(os.path.join(d, "m"), exist_ok=True)
        windows = [(2.0, 0.9, 1.0, 1.0), (7.9, 0.5, 0.7, 4.0), (12.0, 0.3, 0.4, 6.0)]
        with open(os.path.join(d, "m", "trajectories.csv"), "w", encoding="utf-8") as f:
            f.write("trajectory,source,t0_s,nll,final_distance_m,inside_68,inside_95\n")
            for k, (t0, c68, c95, dist) in enumerate(windows):
                f.write(f"{k},{log},{t0},-1.0,{dist},{c68},{c95}\n")
        out_csv = os.path.join(d, "groups.csv")
        r = run_script(COVERAGE_BY_TERRAIN, d, "--csv", out_csv)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out_csv, encoding="utf-8") as f:
            rows = {row["group"]: row for row in csv.DictReader(f)}
        self.assertEqual(int(rows["rear slip <= 0.1"]["windows"]), 1)
        self.assertEqual(int(rows["rear slip > 0.1"]["windows"]), 2)
        self.assertAlmostEqual(float(rows["rear slip > 0.1"]["coverage_95"]), (0.7 + 0.4) / 2)
        # A split above the slip of 0.5 puts every window below it; without a history the window
        # from 7.9 s starts its prediction before the slip.
        r = run_script(COVERAGE_BY_TERRAIN, d, "--slip-split", "0.6", "--csv", out_csv)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out_csv, encoding="utf-8") as f:
            rows = {row["group"]: row for row in csv.DictReader(f)}
        self.assertEqual(int(rows["rear slip <= 0.6"]["windows"]), 3)
        r = run_script(COVERAGE_BY_TERRAIN, d, "--history", "0.0", "--csv", out_csv)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out_csv, encoding="utf-8") as f:
            rows = {row["group"]: row for row in csv.DictReader(f)}
        self.assertEqual(int(rows["rear slip > 0.1"]["windows"]), 1, "7.9 s starts before the slip")

    def test_coverage_by_terrain_errors(self):
        d = self.write_eval("cov_eval_bad", [(0.0, 0.9, 1.0, 1.0)])
        with open(os.path.join(d, "episode.csv"), "w", encoding="utf-8") as f:
            f.write("t,roll\n0,0\n")
        r = run_script(COVERAGE_BY_TERRAIN, d)
        self.assertEqual(r.returncode, 1)
        self.assertIn("terrain_class", r.stderr)
        self.assertIn("episode.csv", r.stderr)
        self.assertNotIn("Traceback", r.stderr)
        r = run_script(COVERAGE_BY_TERRAIN, self.out("cov_empty"))
        self.assertEqual(r.returncode, 1)
        self.assertIn("trajectories.csv", r.stderr)

    def write_calibration_run(self, name, predictions):
        """A true path along x at 5 m/s, 0.2 m left of y = 0; predictions: (t_s, tau, x, y, yaw, P_xx, P_xy, P_yy)."""
        run = self.out(name)
        with open(os.path.join(run, "log.csv"), "w", encoding="utf-8") as f:
            f.write("t,true_p_x,true_p_y\n")
            for k in range(501):
                f.write(f"{0.02 * k},{0.1 * k},0.2\n")
        with open(os.path.join(run, "predictions.csv"), "w", encoding="utf-8") as f:
            f.write("t_s,step,t_pred_s,x,y,yaw,P_xx,P_xy,P_yy\n")
            for step, (t0, tau, x, y, yaw, pxx, pxy, pyy) in enumerate(predictions):
                f.write(f"{t0},{step},{t0 + tau},{x},{y},{yaw},{pxx},{pxy},{pyy}\n")
        return run

    def test_plan_calibration_normalises_in_the_plans_heading_frame(self):
        pc = load_module("plan_calibration_under_test", PLAN_CALIBRATION)
        # Heading +x: the 0.2 m offset is lateral (left), sigma_lat 0.08 -> z_lat 2.5. Heading +y: the
        # same offset is longitudinal, and the covariance's y variance is the longitudinal one.
        run = self.write_calibration_run("calib", [
            (1.0, 0.5, 7.5, 0.0, 0.0, 0.09, 0.0, 0.0064),
            (2.0, 0.5, 12.5, 0.0, math.pi / 2, 0.01, 0.0, 0.16),
            (2.0, 1.0, 15.3, 0.2, 0.0, 0.04, 0.01, 0.04),
            (9.8, 1.0, 54.0, 0.0, 0.0, 0.04, 0.0, 0.04),   # t + tau past the log's end: left out
        ])
        e = pc.errors(run, [0.5, 1.0])
        self.assertEqual(len(e[0.5]), 2)
        for got, want in zip(e[0.5][0], (0.0, 0.2, 0.3, 0.08)):
            self.assertAlmostEqual(got, want)
        for got, want in zip(e[0.5][1], (0.2, 0.0, 0.4, 0.1)):   # lateral = -x: 0 here
            self.assertAlmostEqual(got, want)
        self.assertEqual(len(e[1.0]), 1)
        self.assertAlmostEqual(e[1.0][0][0], -0.3)
        self.assertAlmostEqual(e[1.0][0][1], 0.0)
        r = run_script(PLAN_CALIBRATION, run, "--taus", "0.5")
        self.assertEqual(r.returncode, 0, r.stderr)
        row = [l for l in r.stdout.splitlines() if l.startswith("| 0.5 |")]
        self.assertEqual(len(row), 1, r.stdout)
        cells = [c.strip() for c in row[0].strip("|").split("|")]
        self.assertEqual(cells[1], "2")
        self.assertEqual(cells[7], f"{math.sqrt((2.5 ** 2 + 0.0) / 2):.2f}")   # RMS z_lat of 2.5 and 0
        self.assertEqual(cells[8], "0.50")                                       # |z| > 2: one of two

    def test_plan_calibration_errors(self):
        run = self.write_calibration_run("calib_bad", [(1.0, 0.5, 7.5, 0.0, 0.0, -0.09, 0.0, 0.01)])
        r = run_script(PLAN_CALIBRATION, run, "--taus", "0.5")
        self.assertEqual(r.returncode, 1)
        self.assertIn("predictions.csv", r.stderr)
        self.assertIn("non-positive", r.stderr)
        os.remove(os.path.join(run, "log.csv"))
        r = run_script(PLAN_CALIBRATION, run)
        self.assertEqual(r.returncode, 1)
        self.assertIn("log.csv", r.stderr)
        self.assertNotIn("Traceback", r.stderr)
        self.assertEqual(run_script(PLAN_CALIBRATION).returncode, 2)
        self.assertEqual(run_script(PLAN_CALIBRATION, run, "--taus", "a,b").returncode, 2)

    def test_ellipse_axes(self):
        a, b, angle = self.dr.ellipse_axes([[4.0, 0.0], [0.0, 1.0]])   # 2-sigma
        self.assertAlmostEqual(a, 4.0)
        self.assertAlmostEqual(b, 2.0)
        self.assertAlmostEqual(math.sin(angle), 0.0)                     # major axis along x (either sign)
        # rotated by 30 deg: variances 9 and 0.25 along the rotated axes
        c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
        r = np.array([[c, -s], [s, c]])
        cov = r @ np.diag([9.0, 0.25]) @ r.T
        a, b, angle = self.dr.ellipse_axes(cov, 1.0)
        self.assertAlmostEqual(a, 3.0)
        self.assertAlmostEqual(b, 0.5)
        self.assertAlmostEqual(math.tan(angle), math.tan(math.radians(30)))

    def test_ellipse_steps(self):
        self.assertEqual(self.dr.ellipse_steps(12), [0, 5, 10, 11])
        self.assertEqual(self.dr.ellipse_steps(11), [0, 5, 10])
        self.assertEqual(self.dr.ellipse_steps(0), [])


if __name__ == "__main__":
    if IMPORT_ERROR is not None:
        print(f"plots_test.py: skipped: matplotlib/numpy not importable ({IMPORT_ERROR})")
        sys.exit(77)
    unittest.main()
