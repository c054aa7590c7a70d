"""The core's Python environment: checking it (`meshformer doctor`) and creating one (a venv with
the core's packages). No bpy here: plain subprocess work the preferences' buttons call."""

import os
import subprocess
import sys

# The core's run-time packages: pyproject.toml's `dependencies` (a test keeps the two equal).
CORE_REQUIREMENTS = ("torch==2.13.0", "numpy<2", "scipy>=1.11", "pillow>=10", "trimesh>=4.0",
                     "xatlas>=0.0.9")

EXTENSION_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def venv_python(folder):
    """The interpreter inside the venv at `folder` (which need not exist)."""
    if sys.platform == "win32":
        return os.path.join(folder, "Scripts", "python.exe")
    return os.path.join(folder, "bin", "python")


def core_environment():
    """The environment of a core process: the shipped `meshformer_core` first on the path, so the
    core that runs is the one this add-on was built with."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (EXTENSION_ROOT, env.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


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


def create_commands(base_python, folder):
    """The commands that make a venv at `folder` from `base_python` and install the core's
    packages into it."""
    return [
        [base_python, "-m", "venv", folder],
        [venv_python(folder), "-m", "pip", "install", "--disable-pip-version-check",
         *CORE_REQUIREMENTS],
    ]
