"""What the supervisor publishes to the GCS every tick, as data (the GCS link of DESIGN §4). Pure.

* DEBUG_FLOAT_ARRAY ``mf_state`` every tick: per follower [f̂ ENU x, y, z, ‖z‖, trigger fired, detected,
  in its funnel (ACTIVE: not joining, out or lost)],
  :data:`STATE_FIELDS` floats each, :data:`FOLLOWERS_PER_CHUNK` followers per message (``array_id`` = chunk),
  ``time_usec`` = formation time t in µs. The tlog reader (:func:`mavform.supervisor.tlog.read_runlog`) rebuilds f̂,
  residuals and trigger instants from it.
* DEBUG_FLOAT_ARRAY ``mf_funnel`` when a follower's funnel changes (opened at the start or an entry, restarted by
  the guard, its decay frozen while saturated): ``array_id`` = follower index (0-based), ``data`` = [t0, ρ0 (6)],
  ``time_usec`` = t. With ρ∞, l and M (``mf_fspec``) the reader rebuilds every follower's bound M ρ_i(t).
* DEBUG_FLOAT_ARRAY ``mf_fspec`` once at each formation start: ``data`` = [ρ∞ (6), l (6), M (6)] of the funnels
  the supervisor flies (an attitude output's are the envelope design's, not the scenario file's), so that a
  reader given the file still draws and counts against the right bound.
* NAMED_VALUE_FLOAT ``err<i>``, ``fhat<i>``, ``trig<i>`` per follower i at ``gcs_rate_hz``, spread over the ticks.

Every packet here is packed from the message's own struct and framed by
:meth:`mavform.link.wire.Framer.packet` (the same bytes as pymavlink's ``msg.pack``, signed or not: a test):
pymavlink's ``pack`` is ~20-25 µs of Python per message, and at 250 followers a tick can carry hundreds of them
(``mf_funnel`` for every follower whose funnel is frozen or restarted, NAMED_VALUE_FLOAT). A NAMED_VALUE_FLOAT's
name is fixed per follower and key.
"""

from __future__ import annotations

import numpy as np

from mavform.link.codec import mavlink

STATE_NAME = "mf_state"
FUNNEL_NAME = "mf_funnel"
FUNNEL_SPEC_NAME = "mf_fspec"
STATE_FIELDS = 7                       # f̂ (3), residual, trigger, detected, in its funnel
CHUNK_FLOATS = 58                      # DEBUG_FLOAT_ARRAY.data holds 58 floats
FOLLOWERS_PER_CHUNK = CHUNK_FLOATS // STATE_FIELDS   # 8

# mf_state packed without a message object (pymavlink's msg.pack is ~25 µs of Python for 58 floats, every tick):
# the message's own struct (time_usec, array_id, name[10], data[58]), framed by Framer.packet
_DFA = mavlink.MAVLink_debug_float_array_message.unpacker
_DFA_ID = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY
_STATE_RAW = STATE_NAME.encode()
_FUNNEL_RAW = FUNNEL_NAME.encode()
_ZEROS = [0.0] * CHUNK_FLOATS
_FUNNEL_PAD = [0.0] * (CHUNK_FLOATS - 7)
_FUNNEL_SPEC_RAW = FUNNEL_SPEC_NAME.encode()
# NAMED_VALUE_FLOAT the same way (time_boot_ms, value, name[10]): 3 per follower every ``every`` ticks
_NVF = mavlink.MAVLink_named_value_float_message.unpacker
_NVF_ID = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT


class Publisher:
    """Per-tick GCS packets of ``n`` followers sampled every ``dt_s``; queued on an
    :class:`~mavform.supervisor.outbox.Outbox`."""

    def __init__(self, n: int, dt_s: float, gcs_rate_hz: float):
        self.n = n
        self.every = max(1, int(round(1.0 / (gcs_rate_hz * dt_s))))
        self.chunks = (n + FOLLOWERS_PER_CHUNK - 1) // FOLLOWERS_PER_CHUNK
        self.err = np.zeros(n)                   # ‖position error‖ of the last tick, m
        self.fhat_norm = np.zeros(n)
        self.trig_rate = np.zeros(n)             # fraction of samples with a trigger event (last window)
        self.detected_reported = np.zeros(n, dtype=bool)
        self._trig_window = np.zeros(n)
        self._funnel_sent: tuple | None = None       # (t0, ρ0) last published, and their bytes
        self._value_names = [tuple(f"{key}{i + 1}".encode() for key in ("err", "fhat", "trig")) for i in range(n)]

    def state(self, outbox, t_s: float, res, detected: np.ndarray, in_funnel: np.ndarray) -> None:
        """The ``mf_state`` chunks of one core tick at formation time ``t_s``."""
        n = self.n
        trig = np.zeros(n)
        for ev in res.triggers:
            trig[ev.uav - 1] = 1.0
        block = np.column_stack([res.f_hat, res.residual, trig, detected.astype(float), in_funnel.astype(float)])
        flat = block.ravel().tolist()
        t_us = int(round(t_s * 1e6))
        per = FOLLOWERS_PER_CHUNK * STATE_FIELDS
        packet, struct_pack = outbox.framer.packet, _DFA.pack
        for c in range(self.chunks):         # the bytes pymavlink packs from the message (time_usec, array_id)
            row = flat[c * per:(c + 1) * per]
            row += _ZEROS[:CHUNK_FLOATS - len(row)]
            outbox.queue_gcs(packet(_DFA_ID, struct_pack(t_us, c, _STATE_RAW, *row)))
        self._trig_window += trig

    def funnels(self, outbox, t_s: float, funnels) -> None:
        """``mf_funnel`` for every follower whose funnel (t0, ρ0) changed since the last call."""
        t0, rho0 = funnels.t0, funnels.rho0
        sent = self._funnel_sent
        if sent is not None and t0.tobytes() == sent[2] and rho0.tobytes() == sent[3]:
            total = t0.sum() + rho0.sum()
            if total == total:          # the same bytes and no NaN (NaN != NaN: the general test below says so)
                return
        changed = (np.ones(self.n, dtype=bool) if sent is None
                   else (t0 != sent[0]).any(axis=1) | (rho0 != sent[1]).any(axis=1))
        if not changed.any():
            return
        t_us = int(round(t_s * 1e6))
        packet, struct_pack = outbox.framer.packet, _DFA.pack
        t0_first = t0[:, 0].tolist()
        for i in np.flatnonzero(changed).tolist():     # the bytes pymavlink packs from _funnel_msg (a test)
            outbox.queue_gcs(packet(_DFA_ID, struct_pack(t_us, i, _FUNNEL_RAW, t0_first[i], *rho0[i].tolist(),
                                                          *_FUNNEL_PAD)))
        self._funnel_sent = (t0.copy(), rho0.copy(), t0.tobytes(), rho0.tobytes())

    def funnel_spec(self, outbox, spec) -> None:
        """``mf_fspec``: ρ∞, l and M of the funnels flown (a :class:`~mavform.core.ppc.FunnelSpec`)."""
        values = np.concatenate([spec.rho_inf, spec.decay, spec.M]).tolist()
        outbox.queue_gcs(outbox.framer.packet(_DFA_ID, _DFA.pack(0, 0, _FUNNEL_SPEC_RAW, *values,
                                                                  *_ZEROS[:CHUNK_FLOATS - len(values)])))

    def summarise(self, res) -> None:
        """Errors and estimate norms of the tick just computed."""
        h, f = res.h[:, :3], res.f_hat           # np.linalg.norm(., axis=1)'s own operations, without its checks
        self.err = np.sqrt(np.add.reduce(h * h, axis=1))
        self.fhat_norm = np.sqrt(np.add.reduce(f * f, axis=1))

    def values(self, outbox, T: int, tick: int) -> None:
        """NAMED_VALUE_FLOAT of this tick (telemetry time ``T`` ms, tick count ``tick``): each follower every
        :attr:`every` ticks."""
        every = self.every
        phase = tick % every
        if phase == 0:
            self.trig_rate = self._trig_window / every
            self._trig_window[:] = 0.0
        t_ms = T & 0xFFFFFFFF
        packet, struct_pack, names = outbox.framer.packet, _NVF.pack, self._value_names
        err, fhat, trig = self.err, self.fhat_norm, self.trig_rate
        for i in range(phase, self.n, every):       # the bytes pymavlink packs from a message per name (a test)
            for name, value in zip(names[i], (err[i], fhat[i], trig[i])):
                outbox.queue_gcs(packet(_NVF_ID, struct_pack(t_ms, float(value), name)))
