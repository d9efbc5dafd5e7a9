"""Writes docs/results.md and docs/img/*.png from real runs of `hil sim`, `hil sweep`,
`hil demo` and `hil identify`.

Every figure and number in the page comes from the command shown next to it; rerun with
`tools/results`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
IMG = DOCS / "img"


def hil(*args: str, tries: int = 1) -> dict[str, Any]:
    """``hil ARGS --json``; a real-time run (``tries`` > 1) that a loaded machine stalled into
    a driver's watchdog is run again."""
    cmd = [sys.executable, "-m", "hil.cli", *args, "--json"]
    for attempt in range(tries):
        print("+ hil " + " ".join(args), file=sys.stderr)
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
        if proc.returncode == 0:
            return dict(json.loads(proc.stdout))
        if attempt + 1 < tries:
            print(f"  failed (exit {proc.returncode}), again: {proc.stderr.strip()[-200:]}",
                  file=sys.stderr)
    sys.exit(f"hil {' '.join(args)} failed:\n{proc.stderr}")


def table(m: dict[str, Any]) -> list[str]:
    rows = ["| span | output | RMSE [m] | MAE [m] | EPAE [m] |", "|---|---|---|---|---|"]
    for span, label in (("plan", "[t0, tf]"), ("run", "whole run")):
        for out in ("x", "y", "norm"):
            v = m[span][out]
            rows.append(f"| {label} | {out} | {v['rmse']:.5f} | {v['mae']:.5f} | {v['epae']:.5f} |")
    return rows


def params_line(p: dict[str, Any]) -> str:
    r, pl, c, lim = p["robot"], p["plan"], p["control"], p["limits"]
    g = c["gains"]
    return (
        f"m0 = {r['mass']} kg, I0 = {r['inertia']} kg m², d = {r['cm_offset']} m, "
        f"r = {r['wheel_radius']} m, b = {r['half_track']} m; tf − t0 = {pl['duration']} s; "
        f"period {c['period'] * 1e3:g} ms; gains k2 = {g['k2']}, k1 = {g['k1']}, k0 = {g['k0']}; "
        f"v_min = {c['v_min']} m/s; torque limit {lim['wheel_torque']} N m, speed limit "
        f"{lim['wheel_speed']} rad/s; plant {p['plant']['integrator']} × "
        f"{p['plant']['substeps']} per period"
    )


def restored_by_identification(study: str, tmp: Path) -> tuple[list[float], list[Any], list[Any]]:
    """At a few values of the study: identify from a run of the identification case with the
    wrong model, then run case II with the identified one."""
    values = [0.2, 0.5, 0.8, 1.0, 1.25, 1.6, 2.0] if study == "mass-inertia" else \
        [-0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2]
    rows, found = [], []
    for value in values:
        wrong = (["--set", f"robot.mass={20.0 * value}", "--set", f"robot.inertia={0.3 * value}"]
                 if study == "mass-inertia" else ["--set", f"robot.cm_offset={value}"])
        log = tmp / f"{study}-{value}.mcap"
        hil("sim", "--case", "identify", *wrong, "--log", str(log))
        ident = hil_identify(log)
        model = ident["robot"]
        rows.append(hil("sim", "--case", "case2", *model_sets(model, friction=False)))
        found.append({k: v["value"] for k, v in ident["params"].items()})
    return values, rows, found


def hil_identify(log: Path) -> dict[str, Any]:
    return hil("identify", str(log))


def model_sets(model: dict[str, float], friction: bool = True) -> list[str]:
    keys = ["robot.mass", "robot.inertia", "robot.cm_offset"]
    if friction:
        keys += ["robot.friction.coulomb", "robot.friction.viscous"]
    return [a for k in keys for a in ("--set", f"{k}={model[k]:.6g}")]


REAL = ["--config", "config/robot-real.yaml"]
EXACT_ENCODERS = ["--set", "plant.encoder.cpr=null", "--set", "plant.encoder.speed_noise=0"]
TRUTHS = [
    {"mass": 24.0, "inertia": 0.40, "cm_offset": 0.03, "coulomb": 0.06, "viscous": 0.012},
    {"mass": 16.0, "inertia": 0.22, "cm_offset": 0.08, "coulomb": 0.04, "viscous": 0.008},
    {"mass": 30.0, "inertia": 0.50, "cm_offset": 0.00, "coulomb": 0.08, "viscous": 0.015},
]


def truth_sets(truth: dict[str, float]) -> list[str]:
    return [a for k, v in (("plant.mass", truth["mass"]), ("plant.inertia", truth["inertia"]),
                           ("plant.cm_offset", truth["cm_offset"]),
                           ("plant.friction.coulomb", truth["coulomb"]),
                           ("plant.friction.viscous", truth["viscous"]))
            for a in ("--set", f"{k}={v}")]


def friction_truth(params: dict[str, Any], mass: float) -> float:
    """Coulomb friction per wheel as the model sees it: the plant's plus rolling resistance."""
    p = params["plant"]
    share = p["traction"]["load_share"] or 1.0
    return float(p["friction"]["coulomb"] + (p["rolling_resistance"] or 0.0) * 0.5 * share
                 * mass * 9.81 * p["wheel_radius"])


def realistic_case2() -> list[str]:
    base = hil("sim", "--case", "case2")
    none = hil("sim", "--case", "case2", *REAL)
    p = none["parameters"]
    coulomb = friction_truth(p, p["plant"]["mass"])
    viscous = p["plant"]["friction"]["viscous"]
    ff = ["--set", f"robot.friction.coulomb={coulomb:.6g}", "--set",
          f"robot.friction.viscous={viscous:.6g}"]
    with_ff = hil("sim", "--case", "case2", *REAL, *ff)
    rows = [("paper's plant (rigid body, ideal torques)", "`hil sim --case case2`", base),
            ("realistic plant, no feed-forward", "`hil sim --case case2 --config "
             "config/robot-real.yaml`", none),
            ("realistic plant, friction feed-forward", "`... " + " ".join(ff) + "`", with_ff)]
    out = ["## Case II against a plant that behaves like a robot", "",
           "`config/robot-real.yaml`: friction with stiction, rolling resistance, motor current "
           "limit, back-EMF envelope and current lag, traction, encoder counts and noise "
           "(docs/plant.md); the controller's model is the paper's (m0, I0, d exact). Friction "
           f"per wheel as the model sees it: Coulomb {coulomb:.4f} N m (plant.friction.coulomb "
           f"plus rolling resistance), viscous {viscous:g} N m s/rad; the feed-forward is "
           "`robot.friction.*` set to those. Dynamic controller, over [t0, tf]:", "",
           "| plant, controller | command | RMSE norm [m] | MAE norm [m] | EPAE norm [m] |",
           "|---|---|---|---|---|"]
    for label, cmd, res in rows:
        m = res["measures"]["plan"]["norm"]
        out.append(f"| {label} | {cmd} | {m['rmse']:.5f} | {m['mae']:.5f} | {m['epae']:.5f} |")
    out.append("")
    return out


NOTE = ("These are real-time runs (the 5 ms controller and the plant on one machine, the plant "
        "in a thread beside the loop): on a loaded machine they have missed and held cycles, "
        "which the fit leaves out (a block across a missed cycle) or absorbs as noise, and a run "
        "stalled into a driver's watchdog is run again. Cycles whose torque the emulated drivers "
        "may have cut near their velocity limit are left out (docs/identify.md). The same "
        "identification offline "
        "(`hil sim`, the same plants and encoders, no timing noise; `tests/test_identify.py`) "
        "is within 1 % for mass, inertia and friction and 0.3 mm for the CM offset.")


def identification_acceptance(tmp: Path) -> list[str]:
    out = ["## Identification against plants the model does not know", "",
           "Each row: `hil demo --case identify --config config/robot-real.yaml` with the "
           "plant's truth set as shown (the controller keeps the paper's model, no "
           "feed-forward), then `hil identify` on the controller's log (no truth). Encoders "
           "'exact': `plant.encoder.cpr=null`, no noise; 'counts + noise': 8192 counts per "
           "turn, the driver's PLL estimate at 1000 rad/s, 0.02 rad/s noise. Friction truth: "
           "plant Coulomb + rolling resistance per wheel. Then case II (`hil sim`, the same "
           "plant) with the identified model and friction feed-forward against the exact "
           "model (robot.* and robot.friction.* = the truth). Pass: mass and inertia within "
           "5 %, CM offset within 5 mm, friction within 10 %, case II RMSE within 10 % of the "
           "exact model's.", "", NOTE, "",
           "| truth m, I, d, Fc, c | encoders | m [kg] | I [kg m²] | d [m] | Fc [N m] | "
           "c [N m s/rad] | case II RMSE identified / exact [m] | pass |",
           "|---|---|---|---|---|---|---|---|---|"]
    loads: list[float] = []
    for i, truth in enumerate(TRUTHS):
        for label, enc in (("exact", EXACT_ENCODERS), ("counts + noise", [])):
            log = tmp / f"demo-{i}-{len(enc)}.mcap"
            loads.append(os.getloadavg()[0])
            demo = hil("demo", "--case", "identify", *REAL, *truth_sets(truth), *enc,
                       "--log", str(log), tries=3)
            loads.append(os.getloadavg()[0])
            ident = hil_identify(log)
            est = {k: v["value"] for k, v in ident["params"].items()}
            fc = friction_truth(demo["parameters"], truth["mass"])
            exact_model = {"robot.mass": truth["mass"], "robot.inertia": truth["inertia"],
                           "robot.cm_offset": truth["cm_offset"],
                           "robot.friction.coulomb": fc, "robot.friction.viscous": truth["viscous"]}
            plant = [*REAL, *truth_sets(truth), *enc]
            exact = hil("sim", "--case", "case2", *plant, *model_sets(exact_model))
            found = hil("sim", "--case", "case2", *plant, *model_sets(ident["robot"]))
            r_exact = exact["measures"]["plan"]["norm"]["rmse"]
            r_found = found["measures"]["plan"]["norm"]["rmse"]
            ok = (abs(est["mass"] / truth["mass"] - 1) <= 0.05
                  and abs(est["inertia"] / truth["inertia"] - 1) <= 0.05
                  and abs(est["cm_offset"] - truth["cm_offset"]) <= 0.005
                  and abs(est["coulomb"] / fc - 1) <= 0.10
                  and abs(est["viscous"] / truth["viscous"] - 1) <= 0.10
                  and r_found <= 1.10 * r_exact)

            def cell(value: float, true: float, rel: bool = True) -> str:
                err = (f"{100 * (value / true - 1):+.1f} %" if rel
                       else f"{1000 * (value - true):+.1f} mm")
                return f"{value:.4g} ({err})"

            out.append(
                f"| {truth['mass']:g}, {truth['inertia']:g}, {truth['cm_offset']:g}, "
                f"{fc:.4f}, {truth['viscous']:g} | {label} | {cell(est['mass'], truth['mass'])} | "
                f"{cell(est['inertia'], truth['inertia'])} | "
                f"{cell(est['cm_offset'], truth['cm_offset'], rel=False)} | "
                f"{cell(est['coulomb'], fc)} | {cell(est['viscous'], truth['viscous'])} | "
                f"{r_found:.5f} / {r_exact:.5f} ({100 * (r_found / r_exact - 1):+.1f} %) | "
                f"{'yes' if ok else 'NO'} |"
            )
    out += ["", f"Load average (1 min) around the demo runs: {min(loads):.2f} to {max(loads):.2f} "
            f"on {os.cpu_count()} cores.", ""]
    return out


def main() -> int:
    IMG.mkdir(parents=True, exist_ok=True)
    out = [
        "# Results",
        "",
        "Produced by `tools/results` from real runs; each section shows its command. The",
        "paper leaves r, b, d and the manoeuvre time open: the values used are printed with",
        "each result (see `config/robot.yaml` and `config/cases/`).",
        "",
    ]
    for case in ("case1", "case2"):
        for model in ("dynamic", "kinematic"):
            png = IMG / f"{case}-{model}.png"
            args = ["sim", "--case", case, "--model", model, "--plot", str(png.relative_to(ROOT))]
            res = hil(*args, "--overwrite")  # the figures are this page's own outputs
            p = res["parameters"]
            out += [
                f"## {p['description']} — {model} controller",
                "",
                f"`hil {' '.join(args)}`",
                "",
                f"Parameters: {params_line(p)}.",
                "",
                *table(res["measures"]),
                "",
                f"Peak command {res['peak_command']:.3g} "
                f"({'N m' if model == 'dynamic' else 'rad/s'}); the run ends at "
                f"t = {res['t_run_end']:.2f} s {'at rest' if res['at_rest'] else 'still moving'}.",
                "",
                f"![{case} {model}](img/{png.name})",
                "",
            ]
    tmp = Path(tempfile.mkdtemp(prefix="hil-results-"))
    for study, axis in (("mass-inertia", "scale"), ("cm-offset", "value")):
        png = IMG / f"sweep-{study}.png"
        args = ["sweep", "--study", study, "--quiet"]
        res = hil(*args)
        restored = restored_by_identification(study, tmp)
        from hil.plots import plot_sweep

        values = [row["value"] for row in res["rows"]]
        label = ("scale of robot.mass, robot.inertia (model / truth)" if axis == "scale"
                 else "robot.cm_offset (model); truth 0.05 m")
        plot_sweep(values, res["rows"], label, png, title="case2: sensitivity",
                   nominal=1.0 if axis == "scale" else 0.05,
                   restored=(restored[0], restored[1], "norm, model identified"))
        out += [
            f"## Sensitivity: {study}",
            "",
            f"`hil {' '.join(args)}` — the controller's model varies ({', '.join(res['vary'])}), "
            "the plant's truth stays at the configured values; case II, dynamic controller. "
            "The third curve (black, the position norm) is what identification restores: at "
            "each marked value the identification case (`--case identify`) is run offline with "
            "that wrong model, `hil identify` fits the model from the run's log, and case II is "
            "run again with the identified `robot.mass`, `robot.inertia`, `robot.cm_offset`.",
            "",
            f"Parameters: {params_line(res['parameters'])}.",
            "",
            f"| {axis} | RMSE x | RMSE y | EPAE x | EPAE y | peak torque [N m] |",
            "|---|---|---|---|---|---|",
        ]
        for row in res["rows"]:
            m = row["measures"]["plan"]
            out.append(
                f"| {row['value']:.3g} | {m['x']['rmse']:.5f} | {m['y']['rmse']:.5f} | "
                f"{m['x']['epae']:.5f} | {m['y']['epae']:.5f} | {row['peak_command']:.3g} |"
            )
        out += ["", f"| {axis} (model before identification) | identified m0 [kg] | I0 "
                "[kg m²] | d [m] | RMSE norm after [m] |", "|---|---|---|---|---|"]
        for value, row, ident in zip(*restored):
            out.append(f"| {value:.3g} | {ident['mass']:.3f} | {ident['inertia']:.4f} | "
                       f"{ident['cm_offset']:.4f} | "
                       f"{row['measures']['plan']['norm']['rmse']:.5f} |")
        out += ["", f"![{study}](img/{png.name})", ""]
    out += realistic_case2()
    out += identification_acceptance(tmp)
    (DOCS / "results.md").write_text("\n".join(out))
    print(f"wrote {DOCS / 'results.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
