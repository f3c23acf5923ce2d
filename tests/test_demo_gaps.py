"""bench/demo_gaps.py's clock: it time-stamps every piece of a command's output
(lines and a progress bar's carriage-return updates) and finds the silent stretches."""

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "demo_gaps.py"


def _bench():
    spec = importlib.util.spec_from_file_location("demo_gaps", BENCH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_gap_clock_sees_lines_bar_updates_and_the_silence_between():
    script = ("import sys, time\n"
              "print('[1/2] one', flush=True)\n"
              "for k in range(3):\n"
              "    sys.stderr.write(f'\\rbar {k}/3'); sys.stderr.flush(); time.sleep(0.1)\n"
              "time.sleep(0.8)\n"
              "print('[2/2] two', flush=True)\n")
    total, events = _bench().run([sys.executable, "-c", script])
    texts = [t for _, t in events]
    assert texts[0] == "[1/2] one" and texts[-1] == "[2/2] two"
    assert [t for t in texts if t.startswith("bar")] == ["bar 0/3", "bar 1/3", "bar 2/3"]  # \r pieces count
    times = [t for t, _ in events]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert max(gaps) >= 0.8 and gaps.index(max(gaps)) == len(gaps) - 1  # the silence before the last line
    assert total >= times[-1]


def test_a_failing_command_is_reported_with_its_last_output():
    with pytest.raises(SystemExit, match="rc 3"):
        _bench().run([sys.executable, "-c", "print('about to fail'); raise SystemExit(3)"])
