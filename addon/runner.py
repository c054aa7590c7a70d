"""Running the core in a child process and reading its event stream (DESIGN.md's protocol).

No bpy here. `CoreProcess` starts `PYTHON -m meshformer_core ...`, reads its stdout on a thread
(pipes cannot be polled portably) and hands out the parsed events without blocking; `cancel`
kills the child and everything it started. The modal operator polls it from a timer, the
blocking path polls it with a timeout.
"""

import collections
import os
import queue
import shutil
import signal
import subprocess
import threading

from ..meshformer_core.shared import protocol

# The extension root: the folder holding `addon/` and `meshformer_core/`.
EXTENSION_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class CorePython(str):
    """The path of the core's interpreter, carrying `paths`: the folders its process gets on
    PYTHONPATH after the shipped core. For Blender's own Python these are the extension's
    installed wheels (and the network engine, once installed); an interpreter the user chose
    brings its own packages and gets none. A plain `str` path means no extra folders."""

    def __new__(cls, python, paths=()):
        self = super().__new__(cls, python)
        self.paths = tuple(paths)
        return self


def core_environment(paths=()):
    """The environment of a core process: the shipped `meshformer_core` first on the path, so the
    core that runs is the one this add-on was built with, then the folders `paths`."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (EXTENSION_ROOT, *paths, env.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


# One report of a running job: its stage, the overall fraction done in [0, 1], a message.
Progress = collections.namedtuple("Progress", "stage fraction message")


class JobError(Exception):
    """A failure the user can act on: `message` says what went wrong, `hint` what to do."""

    def __init__(self, message, hint=""):
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self):
        return f"{self.message} ({self.hint})" if self.hint else self.message


PREFERENCES_HINT = ("leave 'Core Python' empty in Edit > Preferences > Add-ons > MeshFormer to use "
                    "Blender's own Python with the extension's packages, or set it to a Python "
                    "3.11-3.13 that has the core's packages")


def resolve_interpreter(python):
    """The interpreter `python` (a path or a name on PATH) as a `CorePython` with an absolute
    path, keeping its `paths`."""
    if not python:
        raise JobError("No Python interpreter is set for the MeshFormer core", PREFERENCES_HINT)
    found = None
    if os.path.dirname(python):
        if os.path.isfile(python) and os.access(python, os.X_OK):
            found = os.path.abspath(python)
    else:
        found = shutil.which(python)
    if not found:
        raise JobError(f"The core's Python interpreter was not found: {python}", PREFERENCES_HINT)
    return CorePython(found, getattr(python, "paths", ()))


class CoreProcess:
    """One run of `python -m meshformer_core ARGS` with `--progress jsonl`; the core is told to
    exit when this process (Blender) dies (`--parent-pid`), and its stderr is copied to
    `log_path` when one is given."""

    def __init__(self, python, args, log_path=None):
        python = resolve_interpreter(python)
        self.command = [python, "-m", "meshformer_core", "--parent-pid", str(os.getpid()), *args]
        self._paths = python.paths
        self.log_path = log_path
        self.stage = ""
        self.fraction = 0.0
        self.message = ""
        self._outcome = None  # the done or error event
        self._events = queue.Queue()
        self._stderr_tail = collections.deque(maxlen=40)
        self._readers = []
        self._process = None

    def start(self):
        posix = os.name == "posix"
        try:
            self._process = subprocess.Popen(
                self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True, encoding="utf-8", errors="replace", bufsize=1,
                env=core_environment(self._paths), start_new_session=posix,
                creationflags=0 if posix else subprocess.CREATE_NEW_PROCESS_GROUP)
        except OSError as error:
            raise JobError(f"Could not start the core with {self.command[0]}: {error}",
                           PREFERENCES_HINT) from error
        self._readers = [
            threading.Thread(target=self._read_events, args=(self._process.stdout,), daemon=True),
            threading.Thread(target=self._read_log, args=(self._process.stderr,), daemon=True),
        ]
        for reader in self._readers:
            reader.start()
        return self

    @property
    def pid(self):
        return self._process.pid if self._process else None

    def _read_events(self, stream):
        for line in stream:
            event = protocol.parse_event(line)
            if event is not None:
                self._events.put(event)
        stream.close()

    def _read_log(self, stream):
        log = None
        if self.log_path:
            try:
                log = open(self.log_path, "w", encoding="utf-8")
                log.write(" ".join(self.command) + "\n")
            except OSError:
                self.log_path = None
        for line in stream:
            self._stderr_tail.append(line.rstrip("\n"))
            if log:
                log.write(line)
                log.flush()
        stream.close()
        if log:
            log.close()

    def poll(self, timeout=0.0):
        """The events that arrived since the last call (waiting up to `timeout` seconds for the
        first one); progress events also update `stage`, `fraction` and `message`."""
        events = []
        try:
            events.append(self._events.get(timeout=timeout) if timeout > 0
                          else self._events.get_nowait())
            while True:
                events.append(self._events.get_nowait())
        except queue.Empty:
            pass
        for event in events:
            if event["event"] == "progress":
                self.stage = event.get("stage", "")
                self.fraction = float(event.get("fraction", 0.0))
                self.message = event.get("message", "")
            else:
                self._outcome = event
        return events

    @property
    def finished(self):
        """True once the child has exited and all of its output has been read."""
        return (self._process is not None and self._process.poll() is not None
                and not any(reader.is_alive() for reader in self._readers)
                and self._events.empty())

    def outputs(self):
        """The `outputs` of the done event of a finished run; a `JobError` carrying the core's
        message and hint when it failed, or what went wrong when it failed without saying."""
        code = self._process.wait()
        if self._outcome and self._outcome["event"] == "done" and code == protocol.EXIT_OK:
            return self._outcome.get("outputs", {})
        if self._outcome and self._outcome["event"] == "error":
            hint = self._outcome.get("hint", "")
            if code == protocol.EXIT_INTERNAL and self.log_path:
                hint = f"{hint} (the core's log: {self.log_path})".strip()
            raise JobError(self._outcome.get("message", "the core failed"), hint)
        last_lines = [line for line in self._stderr_tail if line.strip()][-3:]
        detail = " | ".join(last_lines) or f"exit code {code}"
        if self.log_path:
            detail += f" (its log: {self.log_path})"
        raise JobError(f"The core failed without a report: {detail}",
                       f"'Check Environment' in the add-on preferences tests {self.command[0]}; "
                       + PREFERENCES_HINT)

    def cancel(self):
        """Kill the child and everything it started, and wait for it."""
        if self._process is None or self._process.poll() is not None:
            return
        try:
            if os.name == "posix":
                os.killpg(self._process.pid, signal.SIGKILL)
            else:
                self._process.kill()
        except (ProcessLookupError, PermissionError):
            pass
        self._process.wait()
        for reader in self._readers:
            reader.join(timeout=5)

