"""What a SITL vehicle answers a ground station besides modes and setpoints: parameters, missions, the protocol
version and message intervals; pure.

A mixin of :class:`sitl.vehicle.Vehicle` (its handlers table names these methods), as ``vehicle_attitude.py`` is:

* PARAM_REQUEST_LIST sends every parameter; at most :data:`PARAM_LISTS_PER_WINDOW` lists per link in
  :data:`PARAM_LIST_WINDOW_S` of simulation time (PX4 paces its parameter stream), so a flood of requests from
  a spoofable address is not amplified twentyfold onto the link and the vehicle's step (the rest are counted,
  ``params_lists_paced``). PARAM_REQUEST_READ answers one parameter (an unknown name or index: nothing, as PX4);
  PARAM_SET answers the value in force and, after a change, broadcasts it on every link.
* The mission protocol as a vehicle with no uploadable mission (the leader flies the scenario's reference path):
  MISSION_REQUEST_LIST → MISSION_COUNT 0; an upload (MISSION_COUNT, or a MISSION_ITEM(_INT) out of one) →
  MISSION_ACK ``MAV_MISSION_UNSUPPORTED`` and one STATUSTEXT saying why; a request for an item →
  ``MAV_MISSION_INVALID_SEQUENCE`` (there is none); MISSION_CLEAR_ALL → ``MAV_MISSION_ACCEPTED`` (nothing to clear).
  A ground station never waits for a reply that does not come.
* MAV_CMD_REQUEST_PROTOCOL_VERSION (and REQUEST_MESSAGE of PROTOCOL_VERSION): PROTOCOL_VERSION, MAVLink 2 only
  (QGroundControl drops to MAVLink 1 when this is not ACCEPTED); MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL
  with the stream's interval on the link it was asked on (0 for a message that is not streamed).
"""

from __future__ import annotations

import collections
import math
import struct

from mavform.link import wire
from mavform.link.codec import mavlink
from sitl.telemetry import Link, Outgoing

PARAM_LIST_WINDOW_S = 1.0
PARAM_LISTS_PER_WINDOW = 4
MISSION_UNSUPPORTED_TEXT = "mission upload refused: this SITL flies the scenario's reference path, not missions"
#: PROTOCOL_VERSION: MAVLink 2 only (version, min, max ×100)
PROTOCOL_VERSIONS = (200, 200, 200)

_MISSION_ITEMS = ("MISSION_ITEM", "MISSION_ITEM_INT")
_MISSION_REQUESTS = ("MISSION_REQUEST", "MISSION_REQUEST_INT")


class GroundEndpoint:
    """The ground-station protocol handlers of :class:`sitl.vehicle.Vehicle` (module docstring)."""

    def _init_ground(self) -> None:
        self._param_lists = {link: collections.deque() for link in Link}

    # -- parameters --------------------------------------------------------------------------------------
    def _on_param_list(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        recent = self._param_lists[link]
        while recent and now - recent[0] >= PARAM_LIST_WINDOW_S - 1e-9:
            recent.popleft()
        if len(recent) >= PARAM_LISTS_PER_WINDOW:
            self.counters.params_lists_paced += 1
            return
        recent.append(now)
        for spec in self.parameters.specs:
            self._send(out, link, self.parameters.value_message(spec.name), addr)

    def _on_param_read(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        name = self.parameters.name_at(msg.param_index) if msg.param_index >= 0 else msg.param_id
        if name is not None and name in self.parameters:
            self._send(out, link, self.parameters.value_message(name), addr)
        else:
            self.counters.params_unknown += 1

    def _on_param_set(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        name = msg.param_id
        if name not in self.parameters:
            self.counters.params_unknown += 1
            self._refusal(out, now, "unknown parameter", f"unknown parameter {name}", link, addr)
            return
        value = self.parameters.decode(name, float(msg.param_value))
        ok = self.set_param(name, value, now)
        if not ok:
            spec = self.parameters.spec(name)
            how = "" if value == msg.param_value or math.isnan(value) else \
                f" (param_value {msg.param_value:g} read as this vehicle encodes integers)"
            self._refusal(out, now, ("param refused", name),
                          f"{name}: {value:.10g} refused [{spec.minimum:g}, {spec.maximum:g}]{how}", link, addr)
        reply = self.parameters.value_message(name)
        self._send(out, link, reply, addr)           # the answer, to the requester
        if ok:                                        # a change: on every link, as ArduPilot broadcasts it
            for lk in Link:
                self._send(out, lk, reply)

    # -- missions ----------------------------------------------------------------------------------------
    def _on_mission(self, msg, link, addr, now, out):
        if not self._for_me(msg):
            return
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", 0)
        if kind == "MISSION_REQUEST_LIST":
            self._send(out, link, mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, mission_type), addr)
            return
        if kind == "MISSION_CLEAR_ALL":
            result = mavlink.MAV_MISSION_ACCEPTED
        elif kind in _MISSION_REQUESTS:
            result = mavlink.MAV_MISSION_INVALID_SEQUENCE
        else:                                   # MISSION_COUNT, MISSION_ITEM(_INT): an upload
            result = mavlink.MAV_MISSION_UNSUPPORTED
            self._refusal(out, now, "mission upload", MISSION_UNSUPPORTED_TEXT, link, addr)
        self._send(out, link, mavlink.MAVLink_mission_ack_message(
            msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type), addr)

    # -- protocol version, message intervals --------------------------------------------------------------
    def _protocol_version(self, out, link, addr) -> int:
        payload = struct.pack("<3H8s8s", *PROTOCOL_VERSIONS, bytes(8), bytes(8))
        out.append(Outgoing(link, self._enc[link].encode_payload(wire.ID_PROTOCOL_VERSION, payload), addr))
        return mavlink.MAV_RESULT_ACCEPTED

    def _message_interval(self, mid: int, out, link, addr) -> int:
        stream = self.tele.streams[link].get(mid)
        interval_us = 0 if stream is None else (-1 if stream.interval_ms is None else
                                                int(round(stream.interval_ms * 1000)))
        self._send(out, link, mavlink.MAVLink_message_interval_message(mid, interval_us), addr)
        return mavlink.MAV_RESULT_ACCEPTED


MISSION_HANDLERS = {name: GroundEndpoint._on_mission for name in (
    "MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_CLEAR_ALL", *_MISSION_ITEMS, *_MISSION_REQUESTS)}
