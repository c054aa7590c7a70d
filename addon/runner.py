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

from ..meshformer_core import protocol


# The extension root: the folder holding `addon/` and `meshformer_core/`.
EXTENSION_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def core_environment():
    """The environment of a core process: the shipped `meshformer_core` first on the path, so the
    core that runs is the one this add-on was built with."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (EXTENSION_ROOT, env.get("PYTHONPATH")) if p)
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


PREFERENCES_HINT = ("set 'Core Python' in Edit > Preferences > Add-ons > MeshFormer to a Python "
                    "3.11 with the core's packages, or click 'Create Environment' there")


def resolve_interpreter(python):
    """The absolute path of the interpreter `python` (a path or a name on PATH)."""
    if not python:
        raise JobError("No Python interpreter is set for the MeshFormer core", PREFERENCES_HINT)
    if os.path.dirname(python):
        if os.path.isfile(python) and os.access(python, os.X_OK):
            return os.path.abspath(python)
    else:
        found = shutil.which(python)
        if found:
            return found
    raise JobError(f"The core's Python interpreter was not found: {python}", PREFERENCES_HINT)


class CoreProcess:
    """One run of `python -m meshformer_core ARGS` with `--progress jsonl`."""

    def __init__(self, python, args):
        self.command = [resolve_interpreter(python), "-m", "meshformer_core", *args]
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
                env=core_environment(), start_new_session=posix,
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
        for line in stream:
            self._stderr_tail.append(line.rstrip("\n"))
        stream.close()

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
            raise JobError(self._outcome.get("message", "the core failed"),
                           self._outcome.get("hint", ""))
        last_lines = [line for line in self._stderr_tail if line.strip()][-3:]
        detail = " | ".join(last_lines) or f"exit code {code}"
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

