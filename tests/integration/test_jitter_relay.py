"""Link jitter over real sockets: 10 % loss and 0-50 ms of varying delay, each way, between fleet and supervisor.

The fleet runs in real time here (not lockstep): in lockstep it would wait for every late setpoint, and a late
setpoint, flown one or two steps after it was meant, is exactly what this test is about. What makes it
deterministic enough on a loaded 2-core machine is SCHED_FIFO for the loop (as the fleet's ``--rt-priority``;
ignored where not permitted) and the design it checks: a sample or an echo later than the
estimator's lag (80 ms) is treated as missing, never as a fault, so the only assertions that depend on timing
are margins (the error bound) that the peer-pair version (``tests/unit/test_lagged.py``, simulated time) shows
are met with room. Bounded by ``asyncio.timeout``.
"""

from __future__ import annotations

import asyncio
import dataclasses
import random

import numpy as np

from conftest import LOCALHOST, UdpRelay
from mavform.core.gains import hand_gains
from mavform.scenario import load_scenario
from mavform.supervisor import Supervisor, SupervisorOptions
from sitl.fleet import Fleet, FleetOptions

LOSS = 0.10
DELAY_S = (0.0, 0.050)


class JitterRelay(UdpRelay):
    """UDP relay between the fleet and the supervisor: each datagram, either way, is lost with probability
    ``loss`` or delayed by U(DELAY_S) (so they also overtake each other). Seeded."""

    def __init__(self, loss: float, delay_s: tuple[float, float], seed: int):
        super().__init__()
        self.loss, self.delay_s, self.rng = loss, delay_s, random.Random(seed)
        self.dropped = self.delayed = 0

    def _pass(self, transport, data: bytes, addr) -> None:
        if self.rng.random() < self.loss:
            self.dropped += 1
            return
        self.delayed += 1
        asyncio.get_running_loop().call_later(self.rng.uniform(*self.delay_s), self._send, transport, data, addr)

    @staticmethod
    def _send(transport, data, addr) -> None:
        if not transport.is_closing():
            transport.sendto(data, addr)

    def to_supervisor(self, k: int, data: bytes, out) -> None:
        self._pass(out, data, self.sup_addr)

    def to_vehicle(self, k: int, data: bytes, vehicle) -> None:
        self._pass(self.inbound, data, vehicle)


async def test_jitter_and_loss_between_fleet_and_supervisor_are_not_faults(tmp_path):
    scn = dataclasses.replace(load_scenario(), duration_s=16.0)
    relay = JitterRelay(LOSS, DELAY_S, seed=5)
    relay_port = await relay.open()
    opts = SupervisorOptions(base_port=0, shared_port=True, gcs_addr=(LOCALHOST, 9), estimator_lag_ms=80.0)
    worst = np.zeros(scn.n_followers)
    try:
        async with asyncio.timeout(90):
            async with Supervisor(scn, hand_gains(), opts, tlog_path=tmp_path / "sup.tlog",
                                  duration_s=scn.duration_s) as sup:
                # SCHED_FIFO for the loop's thread (the fleet, the supervisor and the relay share it) where the
                # system allows it, as a real-time autopilot would run: on 2 cores shared with other work the
                # default scheduler deschedules the loop for 50-100 ms, and a 50 Hz loop with that much extra
                # delay is no longer the link this test is about
                fopts = FleetOptions(gcs_addr=(LOCALHOST, 9), gcs_base_port=0, sup_base_port=0,
                                     sup_target_base_port=relay_port, sup_single_port=True, rt_priority=10)
                async with Fleet(scn, fopts) as fleet:
                    await relay.connect(fleet.sup_ports, (LOCALHOST, sup.ports[0]))
                    run = asyncio.ensure_future(sup.run())
                    last = None
                    while not run.done():                      # the formation error as the supervisor saw it
                        await asyncio.sleep(0.01)
                        m = sup.machine
                        res = m.last_result
                        if res is not None and res is not last and m.t_s is not None and m.t_s > 5.0:
                            last = res
                            worst = np.maximum(worst, np.linalg.norm(res.h[:, :3], axis=1))
                    await run
    finally:
        relay.close()
    m = sup.machine
    c = m.counters
    assert relay.dropped > 500 and relay.delayed > 5000
    assert c.errors == 0
    assert c.samples_late > 200 and c.echo_mismatch > 200        # samples missed ticks, setpoints missed steps
    onset = {f.uav: f.onset_s for f in reversed(scn.faults)}
    detect = m.core.detector.detect_time
    false_alarms = [i + 1 for i in range(scn.n_followers)
                    if np.isfinite(detect[i]) and detect[i] < onset.get(i + 1, np.inf)]
    assert false_alarms == []
    assert m.core.funnels.violations == []
    assert worst.max() <= 0.1, worst
    assert np.isfinite(detect[0]) and onset[1] <= detect[0] <= onset[1] + 1.0    # UAV 1's fault at 10 s is found
