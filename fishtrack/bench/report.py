"""A benchmark result as a terminal table and as a PNG of throughput against batch size."""

from __future__ import annotations

import pathlib
from collections import defaultdict
from typing import Any


def table(doc: dict[str, Any]) -> str:
    """One line per measurement: throughput, first call (compile) and the ratio to each peer."""
    by_key = defaultdict(list)
    for r in doc["ratios"]:
        by_key[(r["benchmark"], r["ours"], r["device"], tuple(r["size"]), r["batch"])].append(r)
    head = f"{'benchmark':10s} {'impl':16s} {'device':6s} {'size':>9s} {'batch':>5s} {'throughput':>18s} {'first call':>10s}  ratio vs peer(s)"
    lines = [head, "-" * len(head)]
    for m in doc["measurements"]:
        size = f"{m['size'][0]}x{m['size'][1]}"
        key = (m["benchmark"], m["impl"], m["device"], tuple(m["size"]), m["batch"])
        rs = ", ".join(f"{r['ratio']:.2f}x {r['peer']}" for r in by_key.get(key, []))
        tp = f"{m['throughput']:.1f} {m['unit']}"
        lines.append(f"{m['benchmark']:10s} {m['impl']:16s} {m['device']:6s} {size:>9s} {m['batch']:5d} "
                     f"{tp:>18s} {m['first_call_s']:9.2f}s  {rs}")
    for s in doc["skipped"]:
        lines.append(f"{s['benchmark']:10s} {s['impl']:16s} skipped: {s['reason']}")
    acc = doc["machine"].get("accelerators") or []
    gpu = ", ".join(a["name"] for a in acc) or "none"
    lines.append(f"machine: {doc['machine']['cpu_model']} ({doc['machine']['cpu_count']} cores), "
                 f"accelerators: {gpu}, load {doc['machine'].get('load_average_1min')}")
    settings = doc.get("settings", {})
    if settings.get("xla_flags"):
        lines.append(f"XLA_FLAGS: {settings['xla_flags']}")
    if settings.get("quick_note"):
        lines.append(f"NOTE: {settings['quick_note']}")
    return "\n".join(lines)


def plot(doc: dict[str, Any], path: str | pathlib.Path) -> pathlib.Path:
    """Throughput against batch size, one panel per benchmark, one line per (impl, device, size).

    Uses a ``Figure`` with the Agg canvas directly: no process-wide backend switch."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    names = list(dict.fromkeys(m["benchmark"] for m in doc["measurements"]))
    n = max(len(names), 1)
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig = Figure(figsize=(5.0 * cols, 3.6 * rows), constrained_layout=True)
    FigureCanvasAgg(fig)
    for i, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1)
        series = defaultdict(list)
        unit = ""
        for m in doc["measurements"]:
            if m["benchmark"] != name:
                continue
            unit = m["unit"]
            series[(m["impl"], m["device"], f"{m['size'][0]}x{m['size'][1]}", m["role"])].append(
                (m["batch"], m["throughput"]))
        for (impl, dev, size, role), pts in sorted(series.items()):
            pts.sort()
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o",
                    linestyle="-" if role == "ours" else "--", label=f"{impl} {dev} {size}")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel("batch")
        ax.set_ylabel(unit)
        ax.set_title(name)
        ax.legend(fontsize=6)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


#: Benchmarks whose input size is fixed by the case (``--sizes`` does not apply) and those
#: that run at batch 1 only (``--batch`` does not apply): the reproducing command leaves
#: those options out.
_FIXED_SIZE = frozenset({"matching", "sonar"})
_NO_BATCH = frozenset({"tracker"})


def reproduce_command(doc: dict[str, Any], benchmark: str, size, batch: int) -> str:
    """The ``fishtrack bench`` command that measures one row of ``doc`` again."""
    s = doc.get("settings", {})
    if s.get("quick"):
        return f"fishtrack bench {benchmark} --quick"
    parts = ["fishtrack bench", benchmark]
    if benchmark not in _FIXED_SIZE:
        parts.append(f"--sizes {size[0]}x{size[1]}")
    if benchmark not in _NO_BATCH:
        parts.append(f"--batch {batch}")
    if s.get("device", "cpu") != "cpu":
        parts.append(f"--device {s['device']}")
    if s.get("repeats") not in (None, 3):
        parts.append(f"--repeats {s['repeats']}")
    return " ".join(parts)


def markdown(doc: dict[str, Any]) -> str:
    """The result as a Markdown table, one row per (benchmark, size, batch): each of our
    implementations' throughput, each peer's from the same run, the ratios, and the command
    that measures the row again — what the README's benchmark table is made of."""
    m_all = doc["measurements"]
    keys = list(dict.fromkeys((m["benchmark"], tuple(m["size"]), m["batch"]) for m in m_all))
    mach = doc["machine"]
    acc = ", ".join(a["name"] for a in mach.get("accelerators") or []) or "none"
    v = mach.get("versions", {})
    vers = ", ".join(f"{k} {v[k]}" for k in sorted(v) if v[k])
    lines = [f"`fishtrack bench` on {mach['cpu_model']} ({mach['cpu_count']} cores; accelerators: "
             f"{acc}), {mach.get('date_utc', '?')}, load {_load(mach)}; {vers}.", ""]
    if doc.get("settings", {}).get("quick_note"):
        lines += [f"NOTE: {doc['settings']['quick_note']}", ""]
    lines += ["| benchmark | size | batch | fishtrack | peer (same run) | ratio | reproduce |",
              "|---|---|---|---|---|---|---|"]

    def fmt(m):
        dev = "" if m["device"] == "cpu" else f" ({m['device']})"
        return f"{m['impl'].removeprefix('fishtrack-')}{dev} {m['throughput']:.4g}"

    for name, size, batch in keys:
        here = [m for m in m_all if (m["benchmark"], tuple(m["size"]), m["batch"]) == (name, size, batch)]
        ours = [m for m in here if m["role"] == "ours"]
        peers = [m for m in here if m["role"] == "peer"]
        unit = here[0]["unit"]
        rs = [r for r in doc["ratios"] if (r["benchmark"], tuple(r["size"]), r["batch"]) == (name, size, batch)]
        ratio = "; ".join(f"{r['ours'].removeprefix('fishtrack-')}"
                          f"{'' if r['device'] == 'cpu' else ' (' + r['device'] + ')'} "
                          f"{r['ratio']:.2f}× {r['peer']}" for r in rs) or "—"
        lines.append(f"| {name} | {size[0]}×{size[1]} | {batch} | "
                     f"{', '.join(fmt(m) for m in ours) or '—'} {unit} | "
                     f"{', '.join(fmt(m) for m in peers) or '—'} | {ratio} | "
                     f"`{reproduce_command(doc, name, size, batch)}` |")
    for s in doc.get("skipped", []):
        lines.append(f"| {s['benchmark']} | | | {s['impl']} skipped: {s['reason']} | | | |")
    return "\n".join(lines) + "\n"


def _load(machine: dict[str, Any]) -> str:
    v = machine.get("load_average_1min")
    return "?" if v is None else f"{v:.1f}"
