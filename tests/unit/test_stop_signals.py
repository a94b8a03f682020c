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


def test_the_loops_handlers_are_handed_back_before_the_loop_closes():
    """After the run's coroutine, still inside the loop: no wakeup fd (the loop's self-pipe, which its close shuts
    before it removes its handlers: a repeated signal there printed 'Exception ignored ... Bad file descriptor'),
    our handlers installed, the stop signals not left blocked."""
    import asyncio

    from mavform.cli.live import STOP_SIGNALS, StopSignals

    stop = StopSignals("test")
    seen = {}

    async def main():
        loop = asyncio.get_running_loop()
        for sig in STOP_SIGNALS:
            loop.add_signal_handler(sig, lambda: None)

    async def run():
        await stop._handing_back(main())
        seen["wakeup"] = signal.set_wakeup_fd(-1)
        seen["handlers"] = [signal.getsignal(sig) for sig in STOP_SIGNALS]
        seen["blocked"] = signal.pthread_sigmask(signal.SIG_BLOCK, [])

    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        asyncio.run(run())
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
    assert seen["wakeup"] == -1
    assert seen["handlers"] == [stop._outside] * len(STOP_SIGNALS)
    assert not set(STOP_SIGNALS) & set(seen["blocked"])
