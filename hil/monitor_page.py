"""The page of `hil monitor`: a Bokeh server app with streaming ColumnDataSources.

Bokeh was chosen because it is a well-kept library made for live plots in the browser. Its
server pushes `ColumnDataSource.stream` updates over a websocket, and it serves BokehJS from
the installed package (resources "server"), so the page loads nothing from the internet.
These machines and many lab networks have none. The plots update every `update_ms` (100 ms
= 10 Hz by default) with a scrolling window of the last `window_s` of run time.

Routes: `/` the page, `/state.json` the status as JSON (scripts, tests), both on
`host:port` (127.0.0.1 by default: loopback only).
"""
from __future__ import annotations

import html
import json
import math
import signal
import sys

from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, Div
from bokeh.palettes import Category10_10
from bokeh.plotting import figure
from bokeh.server.server import Server
from tornado.web import RequestHandler

RED, GREEN, GREY, AMBER = "#c62828", "#2e7d32", "#757575", "#ef6c00"


def _fig(title: str, ylabel: str, height=220):
    f = figure(title=title, height=height, sizing_mode="stretch_width", x_axis_label="t [s]", y_axis_label=ylabel,
               tools="pan,wheel_zoom,box_zoom,reset,save", output_backend="canvas")
    f.title.text_font_size = "11pt"
    return f


def _lines(f, src, cols, labels, dashes=None):
    for i, (c, lab) in enumerate(zip(cols, labels)):
        f.line("t", c, source=src, legend_label=lab, color=Category10_10[i % 10], line_width=1.5,
               line_dash=(dashes[i] if dashes else "solid"))
    f.legend.location = "top_left"
    f.legend.label_text_font_size = "8pt"
    f.legend.click_policy = "hide"


def status_html(s: dict) -> str:
    """The status strip (a fault is shown at once: red, with its name)."""
    ctrl, rig = s["ctrl"], s["rig"]
    fault = s.get("fault")
    if fault:
        head = (f'<div id="fault" style="background:{RED};color:white;padding:6px 10px;font-size:16pt;'
                f'font-weight:bold">FAULT: {html.escape(fault)} (controller {html.escape(ctrl["state"])})</div>')
    elif ctrl.get("seen"):
        colour = GREEN if ctrl["state"] == "RUNNING" else AMBER
        head = (f'<div id="fault" style="background:{colour};color:white;padding:6px 10px;font-size:14pt">'
                f'controller {html.escape(ctrl["state"])}, no fault</div>')
    else:
        head = (f'<div id="fault" style="background:{GREY};color:white;padding:6px 10px;font-size:14pt">'
                f'waiting for frames</div>')
    b, j = s["bus"], s.get("jitter")
    bits = (f'{b["frames_per_s"]:.0f} frames/s, {b["bits_per_s_nominal"] / 1e3:.0f}–{b["bits_per_s_worst"] / 1e3:.0f} kbit/s '
            f'(no stuffing – worst case) = {b["load_nominal"]:.1%}–{b["load_worst"]:.1%} of {b["bitrate"] / 1e6:g} Mbit/s')
    jit = (f'mean period {j["mean_period_ms"]:.3f} ms, |dev| from {s["period_s"] * 1e3:g} ms: p50 {j["p50_abs_dev_ms"]:.3f}, '
           f'p99 {j["p99_abs_dev_ms"]:.3f}, max {j["max_abs_dev_ms"]:.3f} ms') if j else "–"
    bad = {k: v for k, v in s["classes"].items() if k != "ok" and v}
    cls = ", ".join(f"{k} {v}" for k, v in s["classes"].items() if v or k in ("ok", "crc", "repeated"))
    cls += f", lost {s['lost_frames']}"
    per = "; ".join(f"{m}: " + ", ".join(f"{k} {v}" for k, v in sorted(c.items())) for m, c in sorted(s["by_message"].items()))
    rig_bits = (f'enabled {"".join(str(x) for x in rig["enabled"]) or "–"}, '
                f'clamped {"".join(str(x) for x in rig["clamped"]) or "–"}, '
                f'watchdog {"TRIPPED" if rig["watchdog"] else "ok"}, amplifier {"FAULT" if rig["amp_fault"] else "ok"}')
    for key in s.get("rig_status_extra", ()):
        rig_bits += f', {key.replace("_", " ")} {rig[key]}'
    warn = f' style="color:{RED};font-weight:bold"'
    first = s.get("first_fault")
    if s.get("reader_error"):
        head += (f'<div style="background:{RED};color:white;padding:4px 10px">the frame reader stopped: '
                 f'{html.escape(s["reader_error"])}</div>')
    return (head + '<table style="font-size:10pt;border-collapse:collapse">'
            f'<tr><td><b>run</b></td><td>t = {s["t"]:.3f} s (period {s["period"]}), {s["frames"]} frames'
            f'{", first fault " + html.escape(first[0]) + f" at t = {first[1]:.3f} s" if first else ""}</td></tr>'
            f'<tr><td><b>controller</b></td><td id="ctrl">state {html.escape(ctrl["state"])}, '
            f'fault {html.escape(ctrl["fault"])}, '
            f'rx errors {ctrl["rx_errors"]}</td></tr>'
            f'<tr><td><b>rig</b></td><td id="rig"{warn if rig["watchdog"] or rig["amp_fault"] else ""}>'
            f'state {html.escape(rig["state"])}, {rig_bits}, rx errors {rig["rx_errors"]}</td></tr>'
            f'<tr><td><b>frames</b></td><td id="classes"{warn if bad or s["lost_frames"] else ""}>'
            f'{cls}; unknown ids {s["unknown_ids"]}</td></tr>'
            f'<tr><td><b>per message</b></td><td style="font-size:9pt">{html.escape(per)}</td></tr>'
            f'<tr><td><b>bus load</b></td><td id="busload">{bits}</td></tr>'
            f'<tr><td><b>deadline misses</b></td><td id="deadline"{warn if s["deadline_flags"] else ""}>'
            f'{s["deadline_flags"]} CTRL_Status frames flagged a miss (last: {ctrl["deadline_miss"]})</td></tr>'
            f'<tr><td><b>period on the wire</b></td><td id="jitter">{jit}</td></tr></table>')


def make_document(model, update_ms: int, title: str):
    exp = model.exp
    cols = list(model.cols)
    keep = max(10, int(math.ceil(model.window_s / (model.T * model.every))))

    def document(doc):
        src = ColumnDataSource({c: [] for c in cols}, name="monitor_data")
        status = Div(text=status_html(model.status()), name="status", sizing_mode="stretch_width")
        figs = model.view.figures(src, _fig, _lines, exp)
        for f in figs[1:]:
            f.x_range = figs[0].x_range
        head = Div(text=f"<h2 style='margin:4px 0'>hil monitor: {html.escape(title)}</h2>"
                        f"<p style='margin:0;font-size:9pt'>listen-only; window {model.window_s:g} s; "
                        f"{1 / (model.T * model.every):g} rows/s; updated every {update_ms} ms</p>",
                   sizing_mode="stretch_width")
        grid = [row(figs[i], figs[i + 1], sizing_mode="stretch_width") if i + 1 < len(figs) else figs[i]
                for i in range(0, len(figs), 2)]
        doc.add_root(column(head, status, *grid, sizing_mode="stretch_width"))
        doc.title = f"hil monitor: {title}"
        state = {"seq": 0, "gen": model.generation}

        def tick():
            seq, new, gen = model.rows_since(state["seq"])
            state["seq"] = seq
            if gen != state["gen"]:                  # the followed log started over: a new run
                state["gen"] = gen
                src.data = {c: [] for c in cols}
            if new["t"]:
                src.stream(new, rollover=keep)
            status.text = status_html(model.status())
        doc.add_periodic_callback(tick, update_ms)

    return document


class StateHandler(RequestHandler):
    def initialize(self, model):
        self.model = model

    def get(self):
        self.set_header("Content-Type", "application/json")
        self.write(json.dumps(self.model.status(), default=str))


def serve(model, host: str, port: int, update_ms: int, title: str = "") -> int:
    from tornado.ioloop import IOLoop

    app = Application(FunctionHandler(make_document(model, update_ms, title)))
    origins = [f"{host}:{port}", f"localhost:{port}", f"127.0.0.1:{port}"]
    try:
        server = Server({"/": app}, address=host, port=port, allow_websocket_origin=origins,
                        extra_patterns=[(r"/state.json", StateHandler, {"model": model})], io_loop=IOLoop.current())
        server.start()
    except OSError as exc:
        print(f"hil: error: cannot serve on {host}:{port}: {exc.strerror or exc}", file=sys.stderr)
        return 3
    print(f"hil monitor: http://{host}:{port}/ (listen-only; Ctrl-C stops it)", flush=True)
    loop = server.io_loop
    signal.signal(signal.SIGTERM, lambda *a: loop.add_callback_from_signal(loop.stop))
    try:
        loop.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
