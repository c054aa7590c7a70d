"""The core's Python environment: checking it (`meshformer doctor`) and creating one (a venv with
the core's packages). No bpy here: plain subprocess work the preferences' buttons call."""

import os
import subprocess
import sys
import time

from .runner import JobError, Progress, core_environment

# The core's run-time packages: pyproject.toml's `dependencies` (a test keeps the two equal).
CORE_REQUIREMENTS = ("torch==2.13.0", "numpy<2", "scipy>=1.11", "pillow>=10", "trimesh>=4.0",
                     "xatlas>=0.0.9")

def venv_python(folder):
    """The interpreter inside the venv at `folder` (which need not exist)."""
    if sys.platform == "win32":
        return os.path.join(folder, "Scripts", "python.exe")
    return os.path.join(folder, "bin", "python")


def run(command, timeout):
    """(ok, combined output) of a command; never raises for a missing or failing program."""
    try:
        done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=timeout, env=core_environment())
    except (OSError, subprocess.TimeoutExpired) as error:
        return False, str(error)
    return done.returncode == 0, done.stdout


def doctor(python, timeout=120):
    """(ok, report text) of `meshformer doctor` run with `python`."""
    ok, output = run([python, "-m", "meshformer_core", "doctor"], timeout)
    if not output.strip():
        output = f"{python} gave no answer"
    return ok, output.strip()


def create_steps(base_python, folder, poll_timeout=0.25):
    """Create the environment at `folder`: a step generator (see workflow.run_blocking) that
    yields `Progress` while each command of `create_commands` runs and returns the new
    interpreter. Its output goes to FOLDER.log; closing the generator kills the command."""
    commands = create_commands(base_python, folder)
    log_path = folder + ".log"
    os.makedirs(os.path.dirname(folder), exist_ok=True)

    def steps():
        with open(log_path, "w") as log:
            for index, command in enumerate(commands):
                log.write("$ " + " ".join(command) + "\n")
                log.flush()
                try:
                    process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                               stdin=subprocess.DEVNULL)
                except OSError as error:
                    raise JobError(f"Could not run {command[0]}: {error}",
                                   "Blender's own Python should be able to make a venv") from error
                try:
                    while process.poll() is None:
                        time.sleep(poll_timeout)
                        yield Progress("environment", index / len(commands),
                                       "making the venv" if index == 0 else "installing packages")
                finally:
                    if process.poll() is None:
                        process.kill()
                        process.wait()
                if process.returncode != 0:
                    raise JobError(f"Creating the environment failed at: {' '.join(command)}",
                                   f"the whole output is in {log_path}")
        return venv_python(folder)

    return steps()


def create_commands(base_python, folder):
    """The commands that make a venv at `folder` from `base_python` and install the core's
    packages into it."""
    return [
        [base_python, "-m", "venv", folder],
        [venv_python(folder), "-m", "pip", "install", "--disable-pip-version-check",
         *CORE_REQUIREMENTS],
    ]
