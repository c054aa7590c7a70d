"""The core's Python environment: checking it (`meshformer doctor`), knowing before a run whether
an engine can run (a cached check), and installing the network engine (PyTorch) beside the
extension. No bpy here: plain subprocess work the preferences and the panel call."""

import collections
import json
import os
import shutil
import subprocess
import threading
import time

from .runner import JobError, Progress, core_environment

# The network engines' packages: pyproject.toml's `network` extra (a test keeps the two equal).
# The fit engine needs none of them: its packages come with the extension as wheels.
NETWORK_REQUIREMENTS = ("torch>=2.4",)

# A PyTorch build the user can pick: its package index (PyTorch's own, as its install guide says)
# and what it costs, shown beside the choice.
NetworkBuild = collections.namedtuple("NetworkBuild", "label index_url size description")
NETWORK_BUILDS = {
    "CPU": NetworkBuild("CPU", "https://download.pytorch.org/whl/cpu",
                        "about 0.2 GB to download, 1 GB on disk",
                        "runs on any machine; the network engine takes minutes per object"),
    "CUDA": NetworkBuild("CUDA (NVIDIA)", "https://download.pytorch.org/whl/cu128",
                         "about 3 GB to download, 7 GB on disk",
                         "for an NVIDIA GPU with a driver for CUDA 12.8 (Linux, Windows)"),
}
# Written into the network folder as its last step: a folder without it is never used.
COMPLETE_MARKER = "MESHFORMER_COMPLETE.json"


def run(command, timeout, paths=()):
    """(ok, combined output) of a command; never raises for a missing or failing program."""
    try:
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=timeout, env=core_environment(paths))
    except (OSError, subprocess.TimeoutExpired) as error:
        return False, str(error)
    return done.returncode == 0, done.stdout


def doctor(python, timeout=120):
    """(ok, report text) of `meshformer doctor` run with `python` (a path or a `CorePython`)."""
    ok, output = run([python, "-m", "meshformer_core", "doctor"], timeout,
                     getattr(python, "paths", ()))
    if not output.strip():
        output = f"{python} gave no answer"
    return ok, output.strip()


def doctor_report(python, timeout=120):
    """(report dict or None, output text) of `meshformer doctor --json` run with `python`."""
    ok, output = run([python, "-m", "meshformer_core", "doctor", "--json"], timeout,
                     getattr(python, "paths", ()))
    try:
        return json.loads(output), output
    except ValueError:
        return None, output


# Whether an engine can run, and if not why (`reason`) and what to do (`fix`).
Availability = collections.namedtuple("Availability", "ok reason fix")


def availability(python, engine, weights, blender_python, preferences_hint):
    """Whether `engine` ("fit", "network" or "network+fit") can run with interpreter `python`
    (a `CorePython`; `blender_python`: it is Blender's own) and checkpoint `weights`. Runs
    `meshformer doctor --json` (a second or two)."""
    if engine != "fit":
        if not weights:
            return Availability(False, "The network engine needs trained weights",
                                "set Network Weights in " + preferences_hint)
        if not os.path.isfile(weights):
            return Availability(False, f"The network weights were not found: {weights}",
                                "set Network Weights in " + preferences_hint)
    report, output = doctor_report(python)
    if report is None:
        last = [line for line in output.splitlines() if line.strip()][-1:] or ["no answer"]
        return Availability(False, f"{python} cannot run the core: {last[0]}",
                            "leave Core Python empty to use Blender's own, in " + preferences_hint)
    if report["missing"]:
        fix = ("reinstall the MeshFormer zip made for your platform (it carries these packages)"
               if blender_python else
               "install them into that Python, or leave Core Python empty to use Blender's own, "
               "in " + preferences_hint)
        return Availability(False, f"{python} lacks {', '.join(report['missing'])}", fix)
    if engine != "fit" and report["network_missing"]:
        fix = ("click Install Network Engine in " + preferences_hint if blender_python else
               "install PyTorch into that Python")
        return Availability(False, f"The network engine needs PyTorch, which {python} lacks", fix)
    return Availability(True, "", "")


class AvailabilityCache:
    """The answers of `availability` by key (the interpreter, its paths, the engine, the weights:
    a new key whenever a preference that matters changes), computed on a worker thread so that a
    panel's draw or an operator's poll never waits for the interpreter."""

    def __init__(self):
        self._answers = {}
        self._lock = threading.Lock()

    def get(self, key, compute):
        """The answer for `key`, or None while it is being computed (the first call starts it)."""
        with self._lock:
            if key in self._answers:
                return self._answers[key]
            self._answers[key] = None
        threading.Thread(target=self._compute, args=(key, compute), daemon=True).start()
        return None

    def peek(self, key):
        """(started, answer) for `key`, starting nothing; answer None while pending."""
        with self._lock:
            return key in self._answers, self._answers.get(key)

    def wait(self, key, compute, timeout=180.0):
        """The answer for `key`, computed now if needed (for scripts and tests)."""
        deadline = time.monotonic() + timeout
        while (answer := self.get(key, compute)) is None and time.monotonic() < deadline:
            time.sleep(0.05)
        return answer

    def _compute(self, key, compute):
        try:
            answer = compute()
        except Exception as error:  # a bug in the check must not leave the key pending forever
            answer = Availability(False, f"The engine check failed: {error}", "")
        with self._lock:
            self._answers[key] = answer

    def clear(self):
        with self._lock:
            self._answers.clear()


def network_complete(folder):
    """True when `folder` holds a finished network-engine install (its marker is written last)."""
    return os.path.isfile(os.path.join(folder, COMPLETE_MARKER))


def network_install_command(python, target, build):
    """The pip command that installs the network engine's packages (PyTorch build `build`, a key
    of NETWORK_BUILDS) into folder `target` for interpreter `python`."""
    return [python, "-m", "pip", "install", "--disable-pip-version-check", "--no-input",
            "--progress-bar", "off", "--target", target,
            "--index-url", NETWORK_BUILDS[build].index_url, *NETWORK_REQUIREMENTS]


# pip's output lines that mark its stages, and the fraction of the install each one starts at.
PIP_STAGES = (("Looking in indexes", 0.02, "asking the package index"),
              ("Collecting", 0.05, "resolving"),
              ("Downloading", 0.1, "downloading"),
              ("Installing collected packages", 0.8, "unpacking"),
              ("Successfully installed", 0.98, "finishing"))


def network_install_steps(python, folder, build, command=None, poll_timeout=0.25):
    """Install the network engine into `folder`: a step generator (see workflow.run_blocking)
    that yields `Progress` while pip runs and returns `folder`. pip writes into FOLDER.partial
    (its output into FOLDER.log); only when it succeeds is the marker written and the folder
    moved into place, so a cancelled or failed install never replaces a working one. Closing the
    generator kills pip and removes the partial folder. `command(target)` overrides the pip
    command (tests)."""
    partial = folder + ".partial"
    log_path = folder + ".log"
    command = (command or (lambda target: network_install_command(python, target, build)))(partial)

    def steps():
        shutil.rmtree(partial, ignore_errors=True)
        os.makedirs(partial)
        fraction, stage = 0.0, "starting pip"
        try:
            with open(log_path, "w") as log:
                log.write("$ " + " ".join(command) + "\n")
                log.flush()
                try:
                    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL)
                except OSError as error:
                    raise JobError(f"Could not run {command[0]}: {error}",
                                   "Blender's own Python should be able to run pip") from error
                try:
                    with open(log_path) as reader:
                        while process.poll() is None:
                            time.sleep(poll_timeout)
                            for line in reader.read().splitlines():
                                for prefix, start, name in PIP_STAGES:
                                    if line.strip().startswith(prefix) and start >= fraction:
                                        fraction, stage = start, name
                            yield Progress("network", fraction, stage)
                finally:
                    if process.poll() is None:
                        process.kill()
                        process.wait()
            if process.returncode != 0:
                raise JobError("Installing the network engine failed",
                               f"pip's whole output is in {log_path}")
            with open(os.path.join(partial, COMPLETE_MARKER), "w") as stream:
                json.dump({"build": build, "requirements": list(NETWORK_REQUIREMENTS),
                           "python": str(python)}, stream)
            shutil.rmtree(folder, ignore_errors=True)
            os.replace(partial, folder)
        finally:
            shutil.rmtree(partial, ignore_errors=True)
        return folder

    return steps()
