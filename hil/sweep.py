"""`hil sweep SPEC.yaml --out DIR`: robustness and gain studies on dask.distributed.

The spec (hil/sweep_spec.py, docs/sweep.md) expands into cases; each case is one offline
lock-step run (hil/sweep_run.py: the bus nodes' rig and controller cores and frames, so
`hil run` over a real bus reproduces it) on a Dask worker:

- default: an embedded `LocalCluster` (processes, one thread each, as many workers as
  cores, `--workers N`), on 127.0.0.1, dashboard on 127.0.0.1 (its address is printed);
- `--scheduler tcp://HOST:8786`: an existing cluster (`dask scheduler` + `dask worker` on
  other machines, dask-jobqueue, dask-kubernetes); workers import the installed package;
- `--serial`: no Dask, every case in this process (debugging, and the reference the tests
  compare the Dask runs with, bit for bit).

Nothing lost, nothing done twice: each finished case is written at once (atomically) to
DIR/cases/<hash>.json, keyed by the hash of its resolved config; `--resume` skips those;
a case that raises or diverges is a row with its error; a worker that dies mid-case has
its case rescheduled by Dask; Ctrl-C leaves every finished case on disk.

Outputs: DIR/results.csv (one row per case: axes and metrics; CSV rather than parquet:
no pyarrow/pandas dependency for a table of a few thousand rows), DIR/summary.md (per law:
median, p95 and worst of each metric, the criterion's pass fraction, law against law on the
same draws), DIR/heatmap_<law>.png (a 2-axis grid), DIR/box.png (random axes), and
DIR/worst/<law>/ (the worst case re-run with its config.yaml, results and plots).
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from psfb_hil.hil.sweep_run import LOWER_IS_WORSE, NUMERIC_EXCLUDE, run_case, run_case_saved
from psfb_hil.hil.rigs import rig_kind
from psfb_hil.hil.sweep_spec import Spec, expand, metric_names
from psfb_hil.models.validate import ConfigError
from psfb_hil.models.errors import NodeError


class SweepError(NodeError):
    """The sweep's engine cannot run (no scheduler at the address, a cluster that fails)."""


# --- the case store ------------------------------------------------------------------------

def case_path(out: Path, h: str) -> Path:
    return out / "cases" / f"{h}.json"


def write_case(out: Path, row: dict) -> None:
    p = case_path(out, row["hash"])
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(json.dumps(row, sort_keys=True) + "\n")
    os.replace(tmp, p)                   # a reader sees the whole file or none


def finished_cases(out: Path, cases: list[dict]) -> dict[str, dict]:
    done = {}
    want = {c["hash"] for c in cases}
    for p in sorted((out / "cases").glob("*.json")):
        if p.stem not in want:
            continue
        try:
            row = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            print(f"hil sweep: warning: {p} is unreadable; its case runs again", file=sys.stderr)
            continue
        done[p.stem] = row
    return done


# --- progress --------------------------------------------------------------------------

class Progress:
    def __init__(self, total: int, already: int, stream=sys.stderr):
        self.total, self.done, self.failed = total, already, 0
        self.start_done = already
        self.t0 = time.perf_counter()
        self.stream = stream
        self.tty = stream.isatty()
        self.last = 0.0

    def update(self, row: dict) -> None:
        self.done += 1
        m = row["metrics"]
        self.failed += bool(m.get("error")) or bool(m.get("diverged"))
        now = time.perf_counter()
        if self.tty or now - self.last >= 5.0 or self.done == self.total:
            self.last = now
            self.stream.write(("\r" if self.tty else "") + self.line() + ("" if self.tty else "\n"))
            self.stream.flush()

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        ran = self.done - self.start_done
        rate = ran / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        width = 30
        fill = int(width * self.done / max(self.total, 1))
        return (f"[sweep] [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} cases, "
                f"{self.failed} failed or diverged, {rate:.2f} cases/s, ETA {eta:.0f} s   ")

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# --- engines ----------------------------------------------------------------------------

def _serial(todo: list[dict], out: Path, prog: Progress) -> None:
    for case in todo:
        row = run_case(case)
        write_case(out, row)
        prog.update(row)


def _dask(todo: list[dict], out: Path, prog: Progress, scheduler: str | None, workers: int | None,
          say) -> dict:
    import logging

    from distributed import Client, LocalCluster, as_completed

    cluster = None
    t0 = time.perf_counter()
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise SweepError(f"--scheduler {scheduler}: no Dask scheduler answers there ({exc})") from exc
        else:
            n = workers or os.cpu_count() or 1
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
            client = Client(cluster)
    except ImportError as exc:           # pragma: no cover - dask is a dependency
        raise SweepError(f"dask.distributed is not installed ({exc})") from exc
    info = {"scheduler": client.scheduler.address, "dashboard": client.dashboard_link,
            "workers": len(client.scheduler_info(n_workers=-1)["workers"]),
            "start_s": time.perf_counter() - t0}           # connecting, or starting the LocalCluster
    say(f"hil sweep: Dask scheduler {info['scheduler']}, {info['workers']} workers, dashboard {info['dashboard']}")
    futures = []
    try:
        futures = [client.submit(run_case, c, key=f"psfb-hil-case-{c['hash']}", pure=False) for c in todo]
        for fut in as_completed(futures):
            row = fut.result()
            write_case(out, row)
            prog.update(row)
            fut.release()
    finally:
        t1 = time.perf_counter()
        if futures:
            client.cancel([f for f in futures if not f.done()])
        client.close()
        if cluster is not None:
            cluster.close()
        info["close_s"] = time.perf_counter() - t1
    return info


def run_sweep(spec: Spec, out: Path, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, limit: int | None = None, serial: bool = False, worst: bool = True,
              say=print) -> dict:
    """Run (or resume) the sweep; write cases, results.csv, summary.md and plots. Returns
    {"cases", "ran", "skipped", "engine", "wall_s", ..., "rows"}: rows are the finished
    cases' records (as in DIR/cases) in case order."""
    t0 = time.perf_counter()
    cases = expand(spec, limit)
    t_expand = time.perf_counter() - t0
    (out / "cases").mkdir(parents=True, exist_ok=True)
    done = finished_cases(out, cases)
    others = [p for p in (out / "cases").glob("*.json")]
    if done and not resume:
        raise ConfigError(f"--out {out}: {len(done)} finished cases of this sweep are there already; "
                          f"--resume runs only the missing ones, or choose another --out")
    if others and not done and not resume:
        raise ConfigError(f"--out {out}: holds {len(others)} cases of another sweep; choose another --out")
    shutil.copyfile(spec.path, out / "spec.yaml")
    (out / "cases.json").write_text(json.dumps(
        [{"index": c["index"], "hash": c["hash"], "draw": c["draw"], "labels": c["labels"], "law": c["law"]}
         for c in cases], indent=1) + "\n")
    todo = [c for c in cases if c["hash"] not in done]
    say(f"hil sweep: {spec.path.name}: {len(cases)} cases ({len(done)} finished before, {len(todo)} to run) "
        f"-> {out}")
    prog = Progress(len(cases), len(done))
    info = {"engine": "serial" if serial else ("scheduler" if scheduler else "LocalCluster")}
    interrupted = False
    t_eng = time.perf_counter()
    try:
        if todo:
            if serial:
                _serial(todo, out, prog)
            else:
                info.update(_dask(todo, out, prog, scheduler, workers, say))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        prog.close()
    info["engine_s"] = time.perf_counter() - t_eng       # cluster start, all cases, cluster stop
    info["expand_s"] = t_expand                          # expanding and checking every case
    rows = finished_cases(out, cases)
    info.update({"cases": len(cases), "finished": len(rows), "ran": len(rows) - len(done),
                 "skipped": len(done), "wall_s": time.perf_counter() - t0, "interrupted": interrupted})
    ordered = [rows[c["hash"]] for c in cases if c["hash"] in rows]
    write_csv(out / "results.csv", spec, ordered)
    worst_cases = {}
    if worst and not interrupted and ordered:
        by_hash = {c["hash"]: c for c in cases}
        for law, row in worst_rows(spec, ordered).items():
            run_case_saved(by_hash[row["hash"]], out / "worst" / law)
            worst_cases[law] = row
    write_summary(out / "summary.md", spec, ordered, info, worst_cases)
    plots(out, spec, ordered)
    info["rows"] = ordered
    if interrupted:
        raise KeyboardInterrupt(f"{len(rows)} of {len(cases)} cases on disk under {out / 'cases'}; "
                                f"--resume runs the rest")
    return info


# --- results ------------------------------------------------------------------------------

def _metric_keys(spec: Spec) -> list[str]:
    return metric_names(spec.kind, spec.base)


def write_csv(path: Path, spec: Spec, rows: list[dict]) -> None:
    axes = [a.name for a in spec.axes]
    keys = _metric_keys(spec)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "hash", "draw", "law"] + [f"axis:{a}" for a in axes] + keys)
        for r in rows:
            m = r["metrics"]
            w.writerow([r["index"], r["hash"], "" if r["draw"] is None else r["draw"], r["law"]]
                       + [r["labels"].get(a, "") for a in axes]
                       + ["" if m.get(k) is None else (repr(m[k]) if isinstance(m[k], float) else m[k]) for k in keys])


def default_metric(spec: Spec) -> str:
    if spec.compare:
        return spec.compare
    if spec.criterion:
        return spec.criterion["metric"]
    return rig_kind(spec.kind).default_metric


def ok(m: dict) -> bool:
    return not m.get("error") and not m.get("diverged") and m.get("fault") == "none"


def meets(spec: Spec, m: dict) -> bool:
    c = spec.criterion
    v = m.get(c["metric"])
    if not ok(m) or v is None:
        return False
    return v < c["below"] if "below" in c else v > c["above"]


def _badness(spec: Spec, row: dict, metric: str) -> tuple:
    m = row["metrics"]
    v = m.get(metric)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        v = math.inf
    return (bool(m.get("diverged")), m.get("fault") not in ("none", None), -v if metric in LOWER_IS_WORSE else v)


def worst_rows(spec: Spec, rows: list[dict]) -> dict[str, dict]:
    """Per law, the worst case that ran (a raised case has nothing to re-run)."""
    metric = default_metric(spec)
    out = {}
    for law in sorted({r["law"] for r in rows}):
        cand = [r for r in rows if r["law"] == law and not r["metrics"].get("error")]
        if cand:
            out[law] = max(cand, key=lambda r: _badness(spec, r, metric))
    return out


def _stats(vals: list[float], lower_worse: bool) -> tuple:
    a = np.asarray(vals, dtype=float)
    return (float(np.median(a)), float(np.percentile(a, 5 if lower_worse else 95)),
            float(a.min() if lower_worse else a.max()))


def _fmt(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def paired(spec: Spec, rows: list[dict], metric: str) -> list[tuple]:
    """Law against law on the same draws (cases that differ only in `controller`):
    (law A, law B, pairs, A better, B better, ties, A worse by how much at worst)."""
    axis = next((a for a in spec.grid_axes if a.kind == "grid" and a.keys == ["controller"]), None)
    if axis is None:
        return []
    groups: dict = {}
    for r in rows:
        key = (r["draw"], tuple(sorted((k, v) for k, v in r["labels"].items() if k != axis.name)))
        groups.setdefault(key, {})[r["law"]] = r["metrics"]
    laws = [str(v) for v in axis.values]
    out = []
    for i, a in enumerate(laws):
        for b in laws[i + 1:]:
            n = better = worse = tie = 0
            for g in groups.values():
                if a in g and b in g:
                    va = g[a].get(metric) if ok(g[a]) else math.inf
                    vb = g[b].get(metric) if ok(g[b]) else math.inf
                    va = math.inf if va is None else va
                    vb = math.inf if vb is None else vb
                    n += 1
                    if va < vb:
                        better += 1
                    elif va > vb:
                        worse += 1
                    else:
                        tie += 1
            out.append((a, b, n, better, worse, tie))
    return out


def write_summary(path: Path, spec: Spec, rows: list[dict], info: dict, worst: dict) -> None:
    keys = [k for k in _metric_keys(spec) if k not in NUMERIC_EXCLUDE]
    L = [f"# Sweep {spec.path.name}", ""]
    if spec.description:
        L += [spec.description, ""]
    L += [f"Base: `{spec.base_path.name}` ({spec.kind}); {info['cases']} cases, {info['finished']} finished "
          f"({info['ran']} run now, {info['skipped']} from an earlier run); engine {info['engine']}"
          + (f", {info.get('workers')} workers" if info.get("workers") else "") + f"; {info['wall_s']:.1f} s wall.",
          f"Metrics after settle_s = {spec.settle_s:g} s (errors), over the whole run (tensions, torques, "
          f"voltages, clamps); every case counts, a failed one is reported, never dropped.", ""]
    metric = default_metric(spec)
    for law in sorted({r["law"] for r in rows}):
        lr = [r for r in rows if r["law"] == law]
        errs = [r for r in lr if r["metrics"].get("error")]
        div = [r for r in lr if r["metrics"].get("diverged") and not r["metrics"].get("error")]
        faults: dict = {}
        for r in lr:
            f = r["metrics"].get("fault")
            if f and f != "none":
                faults[f] = faults.get(f, 0) + 1
        L += [f"## {law}: {len(lr)} cases", "",
              f"Raised: {len(errs)}; diverged: {len(div)}; faults latched: "
              + (", ".join(f"{k} {v}" for k, v in sorted(faults.items())) or "none") + ".", ""]
        if spec.criterion:
            c = spec.criterion
            n_ok = sum(meets(spec, r["metrics"]) for r in lr)
            L += [f"Criterion {c['metric']} {'<' if 'below' in c else '>'} {c.get('below', c.get('above')):g} "
                  f"(and no fault, no divergence): **{n_ok}/{len(lr)} = {n_ok / len(lr):.1%}**.", ""]
        L += ["| metric | median | p95 (p5 where lower is worse) | worst | cases with a value |", "|---|---|---|---|---|"]
        for k in keys:
            vals = [r["metrics"][k] for r in lr if isinstance(r["metrics"].get(k), (int, float))
                    and not isinstance(r["metrics"].get(k), bool)]
            if vals:
                med, p, w = _stats(vals, k in LOWER_IS_WORSE)
                L.append(f"| {k} | {med:.4g} | {p:.4g} | {w:.4g} | {len(vals)} |")
        L.append("")
        if law in worst:
            r = worst[law]
            L += [f"Worst case by {metric}: #{r['index']} `{r['hash']}` ({json.dumps(r['labels'])}): "
                  f"{metric} {_fmt(r['metrics'].get(metric))}, fault {r['metrics'].get('fault')}"
                  f"{', diverged' if r['metrics'].get('diverged') else ''}; re-run in `worst/{law}/` "
                  f"(`hil sim --config worst/{law}/config.yaml --out ...` replays it).", ""]
    for a, b, n, better, worse, tie in paired(spec, rows, metric):
        if n:
            L += [f"## {a} against {b} on the same draws", "",
                  f"{metric}: {a} lower in **{better}/{n} = {better / n:.1%}**, {b} lower in {worse}/{n}, equal in {tie} "
                  f"(a case that raised, diverged or latched a fault counts as infinitely bad).", ""]
    if len(rows) <= 60:
        cols = [a.name for a in spec.axes]
        show = [metric] + [k for k in ("max_error_deg_max", "min_tension_n", "max_tension_n", "peak_torque_nm",
                                       "max_error_mm", "final_gap_mm", "final_state", "ud_clipped", "ic_limited",
                                       "clamps", "fault") if k in _metric_keys(spec) and k != metric]
        L += ["## Every case", "", "| # | " + " | ".join(cols) + " | " + " | ".join(show) + " |",
              "|" + "---|" * (1 + len(cols) + len(show))]
        for r in rows:
            L.append(f"| {r['index']} | " + " | ".join(str(r["labels"].get(c, "")) for c in cols) + " | "
                     + " | ".join(_fmt(r["metrics"].get(k)) for k in show) + " |")
        L.append("")
    path.write_text("\n".join(L))


def plots(out: Path, spec: Spec, rows: list[dict]) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    metric = default_metric(spec)
    laws = sorted({r["law"] for r in rows})
    others = [a for a in spec.grid_axes if a.keys != ["controller"]]
    if len(others) == 2 and not spec.random_axes:
        ax1, ax2 = others
        lab1 = [str(v[0]) if ax1.kind == "cases" else str(v if not isinstance(v, float) else f"{v:g}")
                for v in ax1.values]
        lab2 = [str(v[0]) if ax2.kind == "cases" else str(v if not isinstance(v, float) else f"{v:g}")
                for v in ax2.values]
        for law in laws:
            grid = np.full((len(lab1), len(lab2)), np.nan)
            for r in rows:
                if r["law"] != law:
                    continue
                i, j = lab1.index(r["labels"][ax1.name]), lab2.index(r["labels"][ax2.name])
                v = r["metrics"].get(metric)
                grid[i, j] = v if (v is not None and ok(r["metrics"])) else np.nan
            fig, ax = plt.subplots(figsize=(1.2 + 0.9 * len(lab2), 1.2 + 0.6 * len(lab1)))
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            for i in range(len(lab1)):
                for j in range(len(lab2)):
                    ax.text(j, i, "fail" if np.isnan(grid[i, j]) else f"{grid[i, j]:.3g}", ha="center",
                            va="center", fontsize=7, color="w")
            ax.set_xticks(range(len(lab2)), lab2, fontsize=8)
            ax.set_yticks(range(len(lab1)), lab1, fontsize=8)
            ax.set_xlabel(ax2.name)
            ax.set_ylabel(ax1.name)
            ax.set_title(f"{law}: {metric} (fail: fault, diverged or raised)", fontsize=9)
            fig.colorbar(im, ax=ax)
            fig.tight_layout()
            p = out / f"heatmap_{law}.png"
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)
    if spec.random_axes:
        show = list(rig_kind(spec.kind).box_metrics)
        fig, axs = plt.subplots(1, len(show), figsize=(3.2 * len(show), 3.4))
        for ax, k in zip(np.atleast_1d(axs), show):
            data = [[r["metrics"][k] for r in rows if r["law"] == law and r["metrics"].get(k) is not None]
                    for law in laws]
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(laws) + 1), laws)
            ax.set_title(k, fontsize=9)
            if k.startswith(("rms", "max_error")) and all(len(d) and min(d) > 0 for d in data):
                ax.set_yscale("log")
            ax.grid(True, lw=0.3)
        fig.suptitle(f"{spec.path.name}: {len(rows)} cases", fontsize=10)
        fig.tight_layout()
        p = out / "box.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths
