"""StopSignals after the flight: a stop signal that comes while the run folder is written (the flight ended by
itself) lets it be finished, with the exit status of that signal (0 after SIGTERM, 130 after SIGINT), instead of
a KeyboardInterrupt that cuts the figures short and exits 130 even after SIGTERM."""

import signal
import subprocess
import sys

import pytest

FLIGHT_THEN_SIGNAL = """
import asyncio, os, signal, sys, time
from mavform.cli.live import StopSignals

stop = StopSignals("probe")

async def main():
    stop.install(asyncio.get_running_loop(), None)
    return "flown"                                      # the flight ends by itself

with stop.outside_loop():
    assert stop.run_loop(main()) == "flown"
    os.kill(os.getpid(), signal.{name})                  # while the run folder is written
    time.sleep(0.2)
    print("run folder written", flush=True)
sys.exit(stop.exit_status())
"""


@pytest.mark.parametrize("name, status", [("SIGTERM", 0), ("SIGINT", 130)])
def test_a_stop_signal_while_the_run_folder_is_written_lets_it_finish(name, status):
    res = subprocess.run([sys.executable, "-c", FLIGHT_THEN_SIGNAL.replace("{name}", name)], capture_output=True,
                         text=True, timeout=60)
    assert "run folder written" in res.stdout and "Traceback" not in res.stderr, res.stderr
    assert res.returncode == status, (res.returncode, res.stderr)
    assert f"{signal.Signals[name].name}: writing the run folder first" in res.stderr
