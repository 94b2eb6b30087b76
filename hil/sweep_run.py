"""One sweep case on a worker: the offline lock-step run of hil/offline.py (the rig and
controller cores of the bus nodes, every frame encoded and decoded) and its metrics.

`run_case(case)` is what Dask ships: a plain function of a plain dict (hil/sweep_spec.py),
importable from the installed package on every worker; it never raises (a case that
raises is a row with its error) and returns JSON-ready values only.

Metrics (after the spec's settle time `settle_s`; the run's whole length for tensions,
torques, voltages and clamps):
- tendon rigs: `rms_error_deg_<i>`, `max_error_deg_<i>` per link i (1-based), their worst
  over the links `rms_error_deg_max`, `max_error_deg_max`; `min_tension_n`, `max_tension_n`
  (load-cell readings, all tendons); `peak_torque_nm` (commanded |tau_a|); `clamps`
  (commands clamped to the amplifier's current limit);
  (`rms_error_deg_run_<i>`, `max_error_deg_run_<i>`: the same over the whole run);
- the maglev: `rms_error_mm`, `max_error_mm` (gap error), `peak_voltage_v`,
  `peak_coil_current_a`, `final_gap_mm` (the body's true gap at the end), `final_state` (levitating, at magnet, on stop),
  `ud_clipped`, `ic_limited` (periods the law clipped u_d or limited i_c, Remark 6.2),
  `clamps` (voltage commands clamped to the supply);
- both: `fault` (the supervisor's latched fault, `none` if it never latched), `diverged`
  (a non-finite error or plant state, or a `law_nonfinite` / `position_range` fault: the
  loop left its operating range), `periods`, `sim_s` (simulated time reached), `wall_s`
  (the run), `setup_s` (building the experiment), `metrics_s` (results and metrics after
  the run) and `error` (empty, or the exception's one line).
"""
from __future__ import annotations

import math
import time

import numpy as np

DIVERGED_FAULTS = ("law_nonfinite", "position_range")
# metrics where a smaller value is the worse one (the rest: larger is worse)
LOWER_IS_WORSE = {"min_tension_n"}
NUMERIC_EXCLUDE = {"fault", "diverged", "error", "periods", "final_state"}


def finite_or_none(x) -> float | None:
    """x as a float, None when it is not finite (a JSON-ready metric)."""
    x = float(x)
    return x if math.isfinite(x) else None


def run_case(case: dict) -> dict:
    """The case's metrics (see the module docstring), with its hash, index and labels."""
    from pathlib import Path

    from psfb_hil.hil.config import experiment_from_dict
    from psfb_hil.hil.offline import run_offline

    row = {"hash": case["hash"], "index": case["index"], "draw": case["draw"], "labels": case["labels"],
           "law": case["law"]}
    t0 = time.perf_counter()
    try:
        exp = experiment_from_dict(case["experiment"], Path(case["config_path"]))
        with np.errstate(all="ignore"):
            t1 = time.perf_counter()
            rig, ctrl = run_offline(exp)
            t2 = time.perf_counter()
            res = ctrl.results()
            m, finite = exp.kind.case_metrics(res, float(case["settle_s"]), rig, ctrl)
        fault = ctrl.sup.fault
        m["clamps"] = int(sum(ctrl.summary()["clamp_counts"]))
        m["fault"] = fault
        m["diverged"] = bool(not finite or fault in DIVERGED_FAULTS)
        m["periods"] = int(len(res["t"]))
        m["sim_s"] = float(len(res["t"]) * exp.run.period_s)
        # setup: building the experiment (run_offline builds law and cores before its loop,
        # counted in wall_s; the compiled numerics load once per worker process)
        m["wall_s"] = t2 - t1
        m["setup_s"] = t1 - t0
        m["metrics_s"] = time.perf_counter() - t2       # results, summary, the metrics above
        m["error"] = ""
    except Exception as exc:             # a case that raises is recorded, the sweep goes on
        m = {"fault": "", "diverged": True, "periods": 0, "sim_s": 0.0, "wall_s": time.perf_counter() - t0,
             "setup_s": 0.0, "metrics_s": 0.0, "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:500]}
    row["metrics"] = m
    return row


def run_case_saved(case: dict, out) -> dict:
    """The case run again in this process with its config, results and plots under `out`
    (the worst case of a sweep: `hil sim --config out/config.yaml` replays it)."""
    from pathlib import Path

    from psfb_hil.hil.config import experiment_from_dict
    from psfb_hil.hil.offline import run_offline
    from psfb_hil.hil.results import write_results
    from psfb_hil.hil.sweep_spec import case_yaml

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(case_yaml(case))
    exp = experiment_from_dict(case["experiment"], Path(case["config_path"]))
    with np.errstate(all="ignore"):
        rig, ctrl = run_offline(exp)
    res = ctrl.results()
    summary = ctrl.summary()
    summary.update({"config": str(out / "config.yaml"), "mode": "offline (sweep worst case)",
                    "sweep_case": case["hash"], "labels": case["labels"], "rig": rig.summary()})
    truth = rig.truth()
    write_results(out, res, summary, truth)
    exp.plot(out, res, f"sweep worst case {case['hash']} / {exp.law}", truth)
    return summary
