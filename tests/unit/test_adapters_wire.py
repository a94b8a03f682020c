"""What each output adapter puts on the wire, read back by a real pymavlink peer (``MAVLink.parse_buffer``):
message ids, masks, frames, units, COMMAND_INT fields, rates. ArduPlane never receives mask 7 or 0."""

import ast
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from mavform.adapters import OUTPUTS, make_adapter
from mavform.adapters.attitude import accel_to_attitude, quaternion_to_euler
from mavform.adapters.base import FollowerStates, GeodeticOrigin
from mavform.frames import G_MPS2
from mavform.link import signing, wire
from sitl.attitude_inputs import ArduPlaneInputs

ROOT = Path(__file__).resolve().parents[2]
SUPERVISOR = (1, 190)


def peer():
    return apm.MAVLink(None)


def decode(packets):
    """[(row, msg)] decoded by one pymavlink peer (every packet must be exactly one good message)."""
    p, out = peer(), []
    for row, data in packets:
        msgs = p.parse_buffer(data)
        assert msgs is not None and len(msgs) == 1, data
        out.append((row, msgs[0]))
    return out


def fleet(n=4, t_s=0.0):
    """n followers on a circle-ish flight at 100 m, 20 m/s, with slots 5 m ahead of them."""
    heading = np.linspace(0.0, 2.0, n) + 0.1 * t_s
    v = 20.0 * np.column_stack([np.cos(heading), np.sin(heading), np.zeros(n)])
    p = np.column_stack([30.0 * np.arange(n) + 20.0 * t_s, 10.0 * np.arange(n), np.full(n, -100.0)])
    return FollowerStates(np.arange(2, n + 2), p, v, slot_ned=p + [5.0, 0.0, 0.0])


def commands(n=4, scale=1.0):
    rng = np.random.default_rng(7)
    return scale * rng.uniform(-3.0, 3.0, (n, 3))


def test_every_output_has_an_adapter_and_unknown_names_are_refused():
    assert set(OUTPUTS) == {"accel", "px4-attitude", "ardupilot-attitude", "ardupilot-slew"}
    for name in OUTPUTS:
        assert make_adapter(name, wire.Framer(*SUPERVISOR)).name == name
    with pytest.raises(ValueError, match="output"):
        make_adapter("ros2", wire.Framer(*SUPERVISOR))


@pytest.mark.parametrize("signed", [False, True])
def test_accel_is_byte_identical_to_framer_setpoint(signed):
    key = bytes(range(32))
    f_a = wire.Framer(*SUPERVISOR, signing.SigningState(key, 1, 100) if signed else None)
    f_b = wire.Framer(*SUPERVISOR, signing.SigningState(key, 1, 100) if signed else None)
    ad = make_adapter("accel", f_a)
    st, a = fleet(), commands()
    for t_ms in (0, 20, 40):
        got = ad.encode(a, st, t_ms)
        want = [(i, f_b.setpoint(int(st.system_ids[i]), t_ms, *a[i].tolist())) for i in range(4)]
        assert got == want
    assert f_a.seq == f_b.seq and not ad.report.saturated.any()
    msgs = decode(ad.encode(a, st, 60, mask=np.array([False, True, False, True])))
    assert [r for r, _ in msgs] == [1, 3]
    for row, m in msgs:
        assert (m.get_msgId(), m.type_mask, m.coordinate_frame) == (84, 3135, 1)
        assert np.allclose([m.afx, m.afy, m.afz], a[row], atol=1e-6)


@pytest.mark.parametrize("name, mask", [("px4-attitude", 7), ("ardupilot-attitude", 132)])
def test_attitude_target_fields_units_and_sequence(name, mask):
    framer = wire.Framer(*SUPERVISOR)
    ad = make_adapter(name, framer, energy_gain_per_s=0.0)
    st, a = fleet(), commands()
    packets = ad.encode(a, st, 1234)
    att = [(r, m) for r, m in decode(packets) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert [r for r, _ in att] == [0, 1, 2, 3]
    want = accel_to_attitude(a, st.velocity_ned, ad.profile)
    seqs = []
    for row, m in att:
        assert m.get_msgId() == 82 and m.type_mask == mask
        assert (m.target_system, m.target_component, m.time_boot_ms) == (st.system_ids[row], 1, 1234)
        assert (m.get_srcSystem(), m.get_srcComponent()) == SUPERVISOR
        assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == (0.0, 0.0, 0.0)
        roll, pitch, yaw = quaternion_to_euler(np.array(m.q))
        assert roll == pytest.approx(want.roll[row], abs=1e-6)
        assert pitch == pytest.approx(want.pitch[row], abs=1e-6)
        heading = np.arctan2(st.velocity_ned[row, 1], st.velocity_ned[row, 0])
        assert yaw == pytest.approx(heading, abs=1e-6)              # the current heading, in q
        assert 0.0 <= m.thrust <= 1.0 and m.thrust == pytest.approx(want.throttle[row], abs=1e-6)
        seqs.append(m.get_seq())
    assert seqs == sorted(seqs) and framer.sent == len(packets)


def test_ardupilot_never_receives_mask_7_or_0_and_arduplane_forces_roll_pitch_throttle_only():
    ad = make_adapter("ardupilot-attitude", wire.Framer(*SUPERVISOR))
    inputs = ArduPlaneInputs(4)
    masks = set()
    for k in range(200):
        st = fleet(t_s=0.02 * k)
        for row, m in decode(ad.encode(commands(scale=1 + k % 5), st, 20 * k)):
            if m.get_type() == "SET_ATTITUDE_TARGET":
                masks.add(m.type_mask)
                events = inputs.handle_set_attitude_target(row, m.q, m.thrust, m.type_mask, 0.02 * k, True)
                assert (events[0].roll, events[0].pitch, events[0].yaw, events[0].throttle) == (
                    True, True, False, True)
    assert masks == {132}
    assert inputs.rudder_yaw.sum() == 0


def test_attitude_outputs_resend_inside_their_autopilots_timeouts():
    for name, limit_ms, timeout_s in (("px4-attitude", 500, 1.0), ("ardupilot-attitude", 1000, 3.0)):
        with pytest.raises(ValueError, match="interval_ms"):
            make_adapter(name, wire.Framer(*SUPERVISOR), interval_ms=limit_ms + 1)
        for interval in (0, limit_ms):
            ad = make_adapter(name, wire.Framer(*SUPERVISOR), interval_ms=interval)
            sent = {i: [] for i in range(4)}
            for k in range(300):                                   # 6 s at 50 Hz
                for row, m in decode(ad.encode(commands(), fleet(t_s=0.02 * k), 20 * k)):
                    if m.get_type() == "SET_ATTITUDE_TARGET":
                        sent[row].append(20 * k)
            for times in sent.values():
                gaps = np.diff(times)
                assert gaps.max() <= max(interval, 20) and gaps.max() / 1000.0 <= timeout_s / 2


def test_ardupilot_guided_point_is_do_reposition_at_the_slot_every_2_s_staggered():
    origin = GeodeticOrigin()
    ad = make_adapter("ardupilot-attitude", wire.Framer(*SUPERVISOR), origin=origin)
    per_row, per_tick = {i: [] for i in range(4)}, []
    for k in range(500):                                          # 10 s
        st = fleet(t_s=0.02 * k)
        reps = [(r, m) for r, m in decode(ad.encode(commands(), st, 20 * k)) if m.get_type() == "COMMAND_INT"]
        per_tick.append(len(reps))
        lat, lon, up = origin.to_global(st.slot_ned)
        for row, m in reps:
            assert m.command == 192 and m.frame == 6                # DO_REPOSITION, GLOBAL_RELATIVE_ALT_INT
            assert (m.param1, m.param2, m.param3, m.param4) == (-1.0, 0.0, 0.0, 0.0)   # no mode change
            assert (m.x, m.y) == (lat[row], lon[row]) and m.z == pytest.approx(up[row])
            assert (m.current, m.autocontinue, m.target_system) == (0, 0, st.system_ids[row])
            per_row[row].append(20 * k)
    for times in per_row.values():
        assert len(times) == 5 and set(np.diff(times)) == {2000}
    assert max(per_tick) == 1                                     # staggered: never all in one tick


def test_slew_commands_fields_units_deadband_and_rate():
    ad = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR))
    st = fleet()
    a = np.array([[0.0, 3.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -3.0], [0.0, 0.0, 0.0]])
    a[1] = st.velocity_ned[1] / 20.0        # 1 m/s² along the track
    seen, per_axis = [], {}
    for k in range(250):                                         # 5 s, the same command
        packets = ad.encode(a, st, 20 * k)
        # every value sent is the target built on the references the adapter holds now
        heading, speed, alt, rates, cmd, _ = ad.targets(a, st, ad.references)
        for row, m in decode(packets):
            assert m.get_type() == "COMMAND_INT" and (m.current, m.autocontinue) == (0, 0)
            per_axis.setdefault((row, m.command), []).append(20 * k)
            seen.append((row, m.command))
            if m.command == 43002:                               # CHANGE_HEADING
                assert m.param1 == 0 and 0.0 <= m.param2 < 360.0      # course over ground, degrees
                assert m.param2 == pytest.approx(heading[row], abs=1e-4)
                assert m.param3 == pytest.approx(G_MPS2 * np.tan(np.deg2rad(45.0)), rel=1e-6)
            elif m.command == 43000:                             # CHANGE_SPEED
                assert m.param1 == 0 and 9.0 <= m.param2 <= 22.0 and m.param3 > 0
                assert m.param2 == pytest.approx(speed[row], abs=1e-4)
            else:
                assert m.command == 43001 and m.frame == 3       # CHANGE_ALTITUDE, relative to home
                assert m.z not in (0.0, -1.0) and m.z == pytest.approx(alt[row], abs=1e-4) and m.param3 > 0
    for row in range(4):
        first = [c for r, c in seen if r == row][:3]
        assert sorted(first) == [43000, 43001, 43002]            # each axis at once
    for times in per_axis.values():
        assert np.diff(times).min() >= 200                       # ≤ 5 commands/s per axis and vehicle
    # the references: the accelerated row's airspeed reference ran ahead of the measured 20 m/s by its band
    # (1.5 m/s), the climbing row's climb reference reached the 5 m/s limit and its height the 5 m band; the
    # others stay at the measured state
    assert ad.references[1, 0] == pytest.approx(21.5) and ad.references[0, 0] == pytest.approx(20.0)
    assert ad.references[2, 2] == pytest.approx(5.0) and ad.references[2, 1] == pytest.approx(105.0)
    assert ad.references[3] == pytest.approx([20.0, 100.0, 0.0])
    # once the references sit at their bands an unchanged command is only refreshed, each axis every 2 s: in the
    # last 2 s each axis of each follower once
    assert all(len([t for t in ts if t >= 3000]) <= 1 for ts in per_axis.values())
    # the heading makes ArduPlane's guidedHeading PID (P = 5000 cd/rad) ask for the mapping's bank
    course = np.degrees(np.arctan2(st.velocity_ned[0, 1], st.velocity_ned[0, 0]))
    bank_cd = np.degrees(cmd.roll[0]) * 100.0
    assert np.deg2rad(heading[0] - course) * 5000.0 == pytest.approx(bank_cd, rel=1e-9)
    # a changed command is sent at the axis's next free slot, and only beyond its deadband
    ad = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR))
    zero = np.zeros((4, 3))
    assert len(decode(ad.encode(zero, st, 0))) == 12              # every axis of every follower at once
    x_hat = st.velocity_ned[1] / np.linalg.norm(st.velocity_ned[1])
    b = zero.copy()
    b[1] = 0.1 * x_hat                     # speed target + 0.2 m/s (lead 2 s): inside the 0.3 m/s deadband
    assert decode(ad.encode(b, st, 400)) == []
    b[1] = 0.5 * x_hat                     # + 1.0 m/s: beyond it
    assert [(r, m.command) for r, m in decode(ad.encode(b, st, 500))] == [(1, 43000)]
    b[1] = 1.0 * x_hat                     # + 2.0 m/s, 60 ms later: at the next free slot, 200 ms after the last
    assert decode(ad.encode(b, st, 560)) == []
    assert [(r, m.command) for r, m in decode(ad.encode(b, st, 700))] == [(1, 43000)]


def test_slew_references_restart_at_the_measured_state_after_a_gap():
    ad = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR))
    st = fleet(2)
    a = np.tile(st.velocity_ned[0] / 20.0, (2, 1))              # 1 m/s² along row 0's track
    only0 = np.array([True, False])
    for k in range(50):                                          # 1 s: row 0 only
        ad.encode(a, st, 20 * k, mask=only0)
    assert ad.references[0, 0] == pytest.approx(21.0, abs=0.05)
    ad.encode(a, st, 2000)                                       # row 1 first seen; row 0 after a 1 s gap
    assert ad.references[0, 0] == pytest.approx(20.0) and ad.references[1, 0] == pytest.approx(20.0)
    assert ad.references[1, 1] == pytest.approx(100.0)


def test_slew_answers_every_sample_in_lockstep_after_its_commands():
    ad = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR), answer_samples=True)
    st = fleet(2)
    for k in range(20):
        by_row = {}
        for row, data in ad.encode(commands(2), st, 20 * k):
            by_row.setdefault(row, []).extend(apm.MAVLink(None).parse_buffer(data))
        for row in (0, 1):
            msgs = by_row[row]
            assert msgs[-1].get_type() == "SYSTEM_TIME"
            assert (msgs[-1].time_unix_usec, msgs[-1].time_boot_ms) == (0, 20 * k)
            assert all(m.get_type() == "COMMAND_INT" for m in msgs[:-1])
    plain = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR))
    assert all(apm.MAVLink(None).parse_buffer(d)[0].get_type() == "COMMAND_INT"
               for _, d in plain.encode(commands(2), st, 0))


def test_slew_clips_the_airspeed_into_its_limits_and_reports_it():
    ad = make_adapter("ardupilot-slew", wire.Framer(*SUPERVISOR))
    st = fleet(1)
    _, speed, _, _, _, saturated = ad.targets(np.array([[8.0, 0.0, 0.0]]), st)
    assert speed[0] == 22.0 and saturated[0]


NEW_PURE = [*sorted((ROOT / "mavform/adapters").glob("*.py")), ROOT / "mavform/plant/airframe.py",
            ROOT / "sitl/attitude_inputs.py"]
IO = {"asyncio", "socket", "time", "threading", "selectors", "subprocess", "datetime", "os", "pathlib",
      "shutil", "tempfile", "io", "signal"}


@pytest.mark.parametrize("path", NEW_PURE, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_new_modules_are_pure_and_short(path):
    text = path.read_text()
    assert len(text.splitlines()) <= 500
    for node in ast.walk(ast.parse(text)):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
        for name in names:
            assert name.split(".")[0] not in IO, f"{path.name} imports {name}"
            assert not name.startswith("sitl") or path.parts[-2] == "sitl", f"{path.name} imports {name}"
