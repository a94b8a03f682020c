"""The GCS packets of :class:`mavform.supervisor.publish.Publisher` are packed from the messages' structs: the same
bytes as pymavlink's ``msg.pack`` of the same messages, in the same order, signed and unsigned."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mavform.link.codec import mavlink
from mavform.link.signing import SigningState
from mavform.supervisor.outbox import Outbox
from mavform.core.ppc import FunnelSpec
from mavform.supervisor.publish import CHUNK_FLOATS, FUNNEL_NAME, FUNNEL_SPEC_NAME, Publisher

KEY = bytes(range(32))


def _outbox(signed: bool) -> Outbox:
    signer = SigningState(KEY, 0, 123_456_789) if signed else None
    return Outbox(255, 190, ("127.0.0.1", 14550), signer)


@pytest.mark.parametrize("signed", [False, True])
def test_funnel_spec_funnels_and_values_are_pymavlinks_bytes(signed):
    rng = np.random.default_rng(7)
    n = 13
    pub, ref = Publisher(n, 0.02, 10.0), _outbox(signed)
    box = _outbox(signed)
    spec = FunnelSpec(rng.uniform(5, 9, 6), rng.uniform(0.5, 2, 6), rng.uniform(0.1, 1, 6), rng.uniform(1, 2, 6))
    pub.funnel_spec(box, spec)
    ref.queue_gcs(ref.framer.pack_msg(mavlink.MAVLink_debug_float_array_message(
        0, FUNNEL_SPEC_NAME.encode(), 0,
        spec.rho_inf.tolist() + spec.decay.tolist() + spec.M.tolist() + [0.0] * (CHUNK_FLOATS - 18))))
    for tick in range(12):
        t_s, T = 0.02 * tick + 0.0013, 20 * tick + 7
        t0 = rng.uniform(0, 5, (n, 1))
        rho0 = rng.normal(0, 3, (n, 6))
        if tick % 3 == 2:                   # unchanged: nothing published
            t0, rho0 = last
        last = (t0, rho0)
        before = pub._funnel_sent
        pub.funnels(box, t_s, SimpleNamespace(t0=t0, rho0=rho0))
        changed = (np.ones(n, bool) if before is None
                   else (t0 != before[0]).any(axis=1) | (rho0 != before[1]).any(axis=1))
        for i in np.flatnonzero(changed):
            msg = mavlink.MAVLink_debug_float_array_message(
                int(round(t_s * 1e6)), FUNNEL_NAME.encode(), int(i),
                [float(t0[i, 0])] + rho0[i].tolist() + [0.0] * (CHUNK_FLOATS - 7))
            ref.queue_gcs(ref.framer.pack_msg(msg))
        pub.err, pub.fhat_norm = rng.uniform(0, 9, n), rng.uniform(0, 2, n)
        pub.values(box, T, tick)
        every = pub.every
        for i in range(tick % every, n, every):
            for key, value in zip(("err", "fhat", "trig"), (pub.err[i], pub.fhat_norm[i], pub.trig_rate[i])):
                msg = mavlink.MAVLink_named_value_float_message(T & 0xFFFFFFFF, f"{key}{i + 1}".encode(),
                                                                float(value))
                ref.queue_gcs(ref.framer.pack_msg(msg))
    got, want = box._gcs, ref._gcs
    assert len(got) == len(want) > 0
    assert got == want
