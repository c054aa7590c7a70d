"""The job and event protocol between the add-on and the core (stdlib only).

The add-on imports this module from Blender's Python, so it must never import numpy, torch or any
other part of the core. The core writes one JSON object per line on stdout:

    {"event": "progress", "stage": "coarse", "fraction": 0.42, "message": "..."}
    {"event": "done", "outputs": {"glb": "/abs/mesh.glb", ...}}
    {"event": "error", "message": "...", "hint": "..."}

Logs go to stderr. Exit codes: 0 success, 2 bad input, 1 internal failure.
"""

import json
import os
import sys
import threading
import time

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2

# Stages of `reconstruct`, in order, with their share of the total wall time (measured on the
# default preset); used to turn a stage's own fraction into one overall fraction.
RECONSTRUCT_STAGES = (
    ("load", 0.02),
    ("coarse", 0.05),
    ("fine", 0.45),
    ("extract", 0.05),
    ("enhance", 0.13),
    ("decimate", 0.02),  # only with a face budget (--target-faces)
    ("uv", 0.10),
    ("bake", 0.13),
    ("export", 0.05),
)


# How often the parent watch looks whether the parent process still lives (seconds).
PARENT_POLL_SECONDS = 1.0
# Exit status of a core that ended because its parent (Blender) died.
EXIT_PARENT_GONE = 3


def pid_alive(pid: int) -> bool:
    """Whether process `pid` still runs (POSIX: a signal-0 probe; Windows: OpenProcess and its
    exit code). A process we may not signal counts as alive."""
    if pid <= 0:
        return False
    if os.name == "nt":
        import ctypes

        kernel32 = ctypes.WinDLL("kernel32", use_last_error=True)
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return ctypes.get_last_error() == 5  # ERROR_ACCESS_DENIED: it runs, not ours
        try:
            code = ctypes.c_ulong()
            kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
            return code.value == 259  # STILL_ACTIVE
        finally:
            kernel32.CloseHandle(handle)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def exit_when_parent_dies(parent_pid: int, poll_seconds: float = PARENT_POLL_SECONDS,
                          on_exit=None) -> threading.Thread:
    """Start a daemon thread that ends this process (`os._exit(EXIT_PARENT_GONE)`, or calls
    `on_exit()` instead) once `parent_pid` no longer runs: when it is this process's parent, as
    soon as this process is re-parented (POSIX), else when `pid_alive` says it is gone. Used
    by the CLI so that a core started by Blender never outlives a crashed or killed Blender."""
    is_parent = os.name == "posix" and os.getppid() == parent_pid

    def gone():
        return os.getppid() != parent_pid if is_parent else not pid_alive(parent_pid)

    def watch():
        while not gone():
            time.sleep(poll_seconds)
        if on_exit is not None:
            on_exit()
            return
        sys.stderr.write(f"meshformer: parent process {parent_pid} is gone; stopping\n")
        sys.stderr.flush()
        os._exit(EXIT_PARENT_GONE)

    thread = threading.Thread(target=watch, name="meshformer-parent-watch", daemon=True)
    thread.start()
    return thread


def overall_fraction(stage: str, fraction: float, stages=RECONSTRUCT_STAGES) -> float:
    """Overall progress in [0, 1] of `fraction` in [0, 1] through `stage`; unknown stages give the
    stage fraction unchanged."""
    done = 0.0
    for name, share in stages:
        if name == stage:
            return min(1.0, done + share * max(0.0, min(1.0, fraction)))
        done += share
    return max(0.0, min(1.0, fraction))


def parse_event(line: str):
    """The event dict of one stdout line, or None if the line is not an event (stray output)."""
    line = line.strip()
    if not line.startswith("{"):
        return None
    try:
        event = json.loads(line)
    except ValueError:
        return None
    if not isinstance(event, dict) or event.get("event") not in ("progress", "done", "error"):
        return None
    return event


class Reporter:
    """Reports progress: JSON lines on stdout (``mode="jsonl"``), a progress bar on stderr
    (``mode="bar"``) or nothing (``mode="quiet"``). Each stage may call `progress` many times."""

    def __init__(self, mode: str = "bar", stream_out=None, stream_err=None, stages=RECONSTRUCT_STAGES):
        if mode not in ("jsonl", "bar", "quiet"):
            raise ValueError(f"unknown progress mode {mode!r}")
        self.mode = mode
        self.out = stream_out or sys.stdout
        self.err = stream_err or sys.stderr
        self.stages = stages
        self._last_bar = 0.0

    def _emit(self, event: dict) -> None:
        self.out.write(json.dumps(event) + "\n")
        self.out.flush()

    def progress(self, stage: str, fraction: float, message: str = "") -> None:
        overall = overall_fraction(stage, fraction, self.stages)
        if self.mode == "jsonl":
            self._emit({"event": "progress", "stage": stage, "fraction": round(overall, 4),
                        "message": message})
        elif self.mode == "bar":
            now = time.monotonic()
            if now - self._last_bar < 0.2 and fraction < 1.0:
                return
            self._last_bar = now
            filled = int(round(30 * overall))
            self.err.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {overall * 100:5.1f}% "
                           f"{stage:<8} {message[:40]:<40}")
            self.err.flush()

    def done(self, outputs: dict) -> None:
        if self.mode == "jsonl":
            self._emit({"event": "done", "outputs": outputs})
        elif self.mode == "bar":
            self.err.write("\n")
            self.err.flush()

    def warning(self, message: str) -> None:
        """A problem that does not stop the job (it also goes into report.json): one line on
        stderr, in every mode but quiet."""
        if self.mode == "quiet":
            return
        self.err.write(("\n" if self.mode == "bar" else "") + f"warning: {message}\n")
        self.err.flush()

    def error(self, message: str, hint: str = "") -> None:
        if self.mode == "jsonl":
            self._emit({"event": "error", "message": message, "hint": hint})
        if self.mode == "bar":
            self.err.write("\n")
        self.err.write(f"error: {message}\n" + (f"hint: {hint}\n" if hint else ""))
        self.err.flush()
