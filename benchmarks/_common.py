"""Helpers shared by the benchmark scripts: machine and load information, the command line,
the Markdown header of a report and writing a script's section of ``RESULTS.md``.

Imported by the scripts as a sibling module (``benchmarks/`` is ``sys.path[0]`` when a script
is run as ``python benchmarks/bench_*.py``).
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
RESULTS_PREAMBLE = (
    "# Benchmark results\n\n"
    "One section per benchmark; each is written by its own script between its "
    "markers and may be regenerated on its own. See benchmarks/README.md.\n"
)


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def machine_info() -> dict[str, Any]:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        # nproc honours OMP_NUM_THREADS, which benchmarks set to 1 for torch: count without it
        env = {k: v for k, v in os.environ.items() if not k.startswith("OMP_")}
        nproc = subprocess.run(["nproc"], capture_output=True, text=True, env=env).stdout.strip()
    except OSError:
        nproc = str(os.cpu_count())
    from uavrl.core.fastpath import cpu_info

    return {
        "nproc": nproc,
        "cpu_model": model,
        "vector": cpu_info()["vector"],
        "platform": platform.platform(),
        "python": platform.python_version(),
    }


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "load average: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def command_line(argv: list[str]) -> str:
    exe = Path(sys.executable)
    try:
        exe_text = str(exe.relative_to(REPO)) if exe.is_absolute() else str(exe)
    except ValueError:
        exe_text = str(exe)
    script = Path(argv[0]).resolve()
    try:
        script_text = str(script.relative_to(REPO))
    except ValueError:
        script_text = str(script)
    return shlex.join([exe_text, script_text, *argv[1:]])


def run_info(
    argv: list[str],
    load_before: str,
    load_after: str,
    load_avg_before: tuple[float, float, float],
    load_avg_after: tuple[float, float, float],
) -> dict[str, Any]:
    """The report fields every benchmark starts with: command, date, machine and load."""
    return {
        "command": command_line(argv),
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "load_before": load_before,
        "load_after": load_after,
        "load_avg_before": list(load_avg_before),
        "load_avg_after": list(load_avg_after),
    }


def header_lines(report: dict[str, Any]) -> list[str]:
    """The first lines of a report: command, date, machine, load before/after, versions."""
    m = report["machine"]
    return [
        f"Command: `{report['command']}`  ",
        f"Date: {report['date']}  ",
        f"Machine: {m['nproc']} cores, {m['cpu_model']}"
        + (f" ({m['vector']})" if m.get("vector") else "")
        + f", {m['platform']}, Python {m['python']}  ",
        f"Load before: `{report['load_before']}`  ",
        f"Load after: `{report['load_after']}`  ",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in report["versions"].items()) + "  ",
    ]


def load_note(report: dict[str, Any], consequence: str) -> list[str]:
    """A note (as a one-item list) when the 1-minute load average exceeded half the cores
    during the run, else ``[]``; ``consequence`` ends the sentence after "so "."""
    peak_load = max(report["load_avg_before"][0], report["load_avg_after"][0])
    nproc = report["machine"]["nproc"]
    cores = int(nproc) if str(nproc).isdigit() else 1
    if peak_load > 0.5 * cores:
        return [
            f"- The 1-minute load average reached {peak_load:.2f} on {cores} cores: other jobs "
            f"were competing for the CPU, so {consequence}"
        ]
    return []


def write_section(path: Path, begin: str, end: str, title: str, body: str) -> None:
    """Write ``title`` and ``body`` between the ``begin`` / ``end`` markers of ``path``
    (replacing what was there; appended if the markers are missing; the file is created with
    the RESULTS.md preamble if it does not exist)."""
    section = f"{begin}\n{title}\n\n{body}\n{end}"
    text = path.read_text() if path.exists() else RESULTS_PREAMBLE
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1]
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    path.write_text(text)
