import io
import json

from meshformer_core import protocol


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
