import io
import json
import os
import subprocess
import sys
import threading
import time


from meshformer_core.shared import protocol

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_jsonl_reporter_writes_one_event_per_line():
    out, err = io.StringIO(), io.StringIO()
    reporter = protocol.Reporter("jsonl", stream_out=out, stream_err=err)
    reporter.progress("coarse", 0.5, "carving")
    reporter.done({"glb": "/x/mesh.glb"})
    events = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [e["event"] for e in events] == ["progress", "done"]
    assert events[0]["stage"] == "coarse" and events[0]["message"] == "carving"
    # halfway through the second stage: all of "load" plus half of "coarse"
    shares = dict(protocol.RECONSTRUCT_STAGES)
    assert abs(events[0]["fraction"] - (shares["load"] + 0.5 * shares["coarse"])) < 1e-3
    assert events[1]["outputs"] == {"glb": "/x/mesh.glb"}


def test_error_event_carries_message_and_hint_and_tells_stderr():
    out, err = io.StringIO(), io.StringIO()
    protocol.Reporter("jsonl", stream_out=out, stream_err=err).error("bad mask", "fix it")
    assert protocol.parse_event(out.getvalue()) == {"event": "error", "message": "bad mask",
                                                     "hint": "fix it"}
    assert "bad mask" in err.getvalue()


def test_overall_fraction_is_monotonic_over_the_stages():
    values = [protocol.overall_fraction(stage, f) for stage, _ in protocol.RECONSTRUCT_STAGES
              for f in (0.0, 0.5, 1.0)]
    assert values == sorted(values)
    assert values[0] == 0.0 and abs(values[-1] - 1.0) < 1e-9


def test_parse_event_ignores_stray_output():
    assert protocol.parse_event("Warning: something\n") is None
    assert protocol.parse_event('{"not": "an event"}') is None
    assert protocol.parse_event("{broken") is None
    assert protocol.parse_event('{"event": "progress", "stage": "uv", "fraction": 0.1}')["stage"] == "uv"


def test_bar_mode_keeps_stdout_clean():
    out, err = io.StringIO(), io.StringIO()
    reporter = protocol.Reporter("bar", stream_out=out, stream_err=err)
    reporter.progress("fine", 1.0, "fitting")
    reporter.done({})
    assert out.getvalue() == "" and "fine" in err.getvalue()


def _sleeper():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def test_pid_alive_follows_a_process():
    sleeper = _sleeper()
    assert protocol.pid_alive(sleeper.pid)
    sleeper.kill()
    sleeper.wait()
    assert not protocol.pid_alive(sleeper.pid)


def test_the_parent_watch_fires_once_the_watched_process_is_gone():
    sleeper = _sleeper()
    fired = threading.Event()
    protocol.exit_when_parent_dies(sleeper.pid, poll_seconds=0.05, on_exit=fired.set)
    assert not fired.wait(0.3)
    sleeper.kill()
    sleeper.wait()
    assert fired.wait(5.0)


def test_the_core_exits_when_its_parent_pid_dies(tmp_path):
    """`--parent-pid`: a core whose Blender died stops within a poll or two, output unwritten."""
    from meshformer_core import render
    from meshformer_core.demo import striped_torus
    from meshformer_core.formats import viewset as views_io
    from meshformer_core.geometry.cameras import standard_rig

    views = tmp_path / "views"
    views_io.write_view_set(render.render_view_set(striped_torus(rings=32, sides=16),
                                                   standard_rig(96)), str(views))
    parent = _sleeper()
    core = subprocess.Popen([sys.executable, "-m", "meshformer_core", "--parent-pid",
                             str(parent.pid), "reconstruct", str(views), "-o",
                             str(tmp_path / "out"), "--preset", "high", "--progress", "jsonl"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert protocol.parse_event(core.stdout.readline())["stage"] == "load"
    parent.kill()
    parent.wait()
    started = time.monotonic()
    assert core.wait(timeout=30) == protocol.EXIT_PARENT_GONE
    assert time.monotonic() - started < 5 * protocol.PARENT_POLL_SECONDS
    assert not (tmp_path / "out").exists()
