"""The SITL nodes: plant, brake ECU, scenario injector and logger, each its own process.

Each node has its own MAVLink system/component id and its own UDP socket,
runs alone from the command line (`abs-sitl plant --help` ...) or under the
launcher, handles SIGINT/SIGTERM by finishing cleanly, and waits on nothing
without a deadline.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .. import messages as m
from ..codec import Codec
from ..control import build_controller
from ..errors import InputError, NetworkError
from ..events import Event
from ..friction import burckhardt_mu, optimal_slip_and_rate
from ..scenario import Scenario, load_scenario
from ..stepper import FrameStepper
from ..wire import (
    command_to_wire,
    event_from_wire,
    event_to_wire,
    measurement_from_wire,
    measurement_to_wire,
    truth_to_wire,
)
from .pacing import Pacer
from .transport import Address, Endpoint, parse_address

__all__ = ["IDS", "ecu_main", "inject_main", "log_main", "plant_main"]

log = logging.getLogger(__name__)

# MAVLink identities (system, component). The plant is the vehicle (autopilot
# component); the ECU is a component of the same vehicle; injector, logger
# and launcher are ground-side systems of their own.
IDS = {
    "plant": (1, 1),  # MAV_COMP_ID_AUTOPILOT1
    "ecu": (1, 25),  # MAV_COMP_ID_USER1
    "inject": (250, 190),  # MAV_COMP_ID_MISSIONPLANNER
    "log": (251, 1),
    "launcher": (252, 1),
}
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_GENERIC = 0
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6

HEARTBEAT_PERIOD_S = 1.0
TELEMETRY_PERIOD_S = 0.05  # 20 Hz of wall time to the ground station
IDLE_EXIT_S = 30.0  # a node that hears nothing this long gives up
# Waking a sleeping process costs ~40 µs here, more than a frame's compute, so
# the lockstep peers poll briefly before they sleep (--spin-us).
DEFAULT_SPIN_US = 2000.0
# The ECU spins only while frames come back to back (unpaced runs): in a paced
# run it sleeps between frames, where a wake-up costs nothing that matters.
ECU_SPIN_GAP_S = 0.0005
# The plant hands the logger its packets in batches: at most this many, held at
# most this long (wall time), so that waking the logger does not cost every frame.
BATCH_PACKETS = 30
BATCH_MAX_AGE_S = 0.005


class Stop:
    """Set by SIGINT/SIGTERM; loops poll it between bounded waits."""

    def __init__(self) -> None:
        self.requested = False

    def install(self) -> None:
        def handler(signum, frame):  # noqa: ARG001
            self.requested = True

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)


def die_with_parent() -> None:
    """Linux: have the kernel SIGTERM this process when its parent (the launcher) dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM)
    except OSError:
        pass


def _stats_message(node: m.Node, time_us: int, codec: Codec, *, frames_sent: int = 0,
                   frames_resent: int = 0, link_lost: int = 0, overruns: int = 0,
                   worst_late_us: int = 0) -> m.NodeStats:
    s = codec.stats
    return m.NodeStats(node, time_us, frames_sent, frames_resent, link_lost, overruns,
                       min(worst_late_us, 0xFFFFFFFF), s.not_mavlink, s.truncated, s.bad_crc,
                       s.unknown_id, s.bad_sysid)


def _endpoint(args: argparse.Namespace) -> Endpoint:
    if args.fd is not None:
        return Endpoint.from_fd(args.fd)
    return Endpoint.bind(args.host, args.port)


def _common_args(p: argparse.ArgumentParser, port_default: int) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: %(default)s)")
    p.add_argument("--port", type=int, default=port_default,
                   help="UDP port to bind; 0 lets the system choose (default: %(default)s)")
    p.add_argument("--fd", type=int, help=argparse.SUPPRESS)  # a socket the launcher bound
    p.add_argument("--gcs", default="none", metavar="HOST:PORT",
                   help="send HEARTBEAT and telemetry here, or 'none' (default: %(default)s)")


class SpinPolicy:
    """How long to poll before sleeping: spin_s, unless spinning has stopped paying.

    On a machine with more runnable processes than cores, a peer that polls
    takes the CPU its partner needs, and the answer it waits for comes late.
    After a wait whose spin ran out, this one sleeps at once for the next
    PAUSE waits, then tries spinning again.
    """

    PAUSE = 200

    def __init__(self, spin_s: float, ep: Endpoint) -> None:
        self.spin_s = spin_s
        self.ep = ep
        self._seen_misses = 0
        self._pause = 0

    def allowance(self) -> float:
        if self.ep.spin_misses != self._seen_misses:
            self._seen_misses = self.ep.spin_misses
            self._pause = self.PAUSE
        if self._pause:
            self._pause -= 1
            return 0.0
        return self.spin_s


def _spin_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--spin-us", type=float, default=DEFAULT_SPIN_US, metavar="US",
                   help="poll the socket this long before sleeping while waiting for the "
                        "lockstep peer; 0 always sleeps (default: %(default)s)")


def _optional_address(text: str, what: str) -> Address | None:
    return None if text == "none" else parse_address(text, what)


@contextlib.contextmanager
def _running(args: argparse.Namespace):
    """A node's life: signals handled, death with the parent, its socket closed at the end."""
    stop = Stop()
    stop.install()
    die_with_parent()
    ep = _endpoint(args)
    # What is alive now (the 1.8 MB generated dialect above all) lives for the whole run:
    # keep the collector from walking it, a pause of several ms, in the middle of a frame.
    gc.collect()
    gc.freeze()
    try:
        yield stop, ep
    finally:
        ep.close()


# -- plant ------------------------------------------------------------------------------


class PlantNode:
    """Owns simulated time and runs the lockstep: frame out, command back, step.

    The lockstep follows PX4's HIL_SENSOR / HIL_ACTUATOR_CONTROLS contract:
    frame k is sent and the plant waits for the command answering frame k.
    A datagram lost either way is covered by resending frame k after
    resend_s of wall time; after ecu_timeout_s of silence the ECU is declared
    lost and the fallback applies: the pilot's torque (scenario
    fallback.pilot_torque_nm) with no anti-skid, announced in a STATUSTEXT
    and flagged in every truth message, until the ECU answers again.
    """

    def __init__(self, scenario: Scenario, ep: Endpoint, ecu: Address, logger: Address | None,
                 gcs: Address | None, speedup: float, ecu_timeout_s: float, resend_s: float,
                 wait_events: int, startup_timeout_s: float, stop: Stop,
                 spin_s: float = 0.0) -> None:
        self.sc = scenario
        self.spin = SpinPolicy(spin_s, ep)
        self.ep = ep
        self.ecu = ecu
        self.logger = logger
        self.gcs = gcs
        self.speedup = speedup
        self.ecu_timeout_s = ecu_timeout_s
        self.resend_s = resend_s
        self.wait_events = wait_events
        self.startup_timeout_s = startup_timeout_s
        self.stop = stop
        sysid, compid = IDS["plant"]
        self.codec = Codec(sysid, compid, accept_sysids=frozenset({IDS["ecu"][0],
                                                                    IDS["inject"][0]}))
        self.stepper = FrameStepper.from_scenario(scenario)  # events come from the injector
        self.events_seen: set[int] = set()
        self.event_frames: dict[int, int] = {}
        self.frames_sent = 0
        self.frames_resent = 0
        self.link_lost = 0
        self.ecu_lost = False
        self.ecu_alive = False
        self._opt_guess: float | None = None
        self.batch: list[bytes] = []  # packets for the logger, sent in batches
        self._flush_at = 0.0
        self._next_hb = 0.0
        self._next_tel = 0.0
        self._next_stats = 0.0

    # -- sending ----------------------------------------------------------------------
    def _send(self, msg: m.Message, *dests: Address | None) -> bytes:
        """Encode and send; a packet for the logger joins the batch instead."""
        pkt = self.codec.encode(msg)
        for d in dests:
            if d is None:
                continue
            if d is self.logger:
                self.batch.append(pkt)
            else:
                self.ep.send(pkt, d)
        return pkt

    def flush_batch(self) -> None:
        """One datagram to the logger with every packet since the last one, in order."""
        if self.batch and self.logger is not None:
            self.ep.send(b"".join(self.batch), self.logger)
        self.batch.clear()
        self._flush_at = time.monotonic() + BATCH_MAX_AGE_S

    def statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        log.info("plant: %s", text)
        self._send(m.StatusText(severity, text[:50]), self.logger, self.gcs)

    def _periodic(self, now: float, truth: m.PlantTruth | None) -> None:
        if now >= self._next_hb:
            self._next_hb = now + HEARTBEAT_PERIOD_S
            self._send(m.Heartbeat(MAV_TYPE_FIXED_WING, MAV_AUTOPILOT_GENERIC, 0, 0,
                                   MAV_STATE_ACTIVE), self.logger, self.gcs, self.ecu)
        if now >= self._next_stats:
            self._next_stats = now + HEARTBEAT_PERIOD_S
            self._send(self._stats(), self.logger)
        if truth is not None and self.gcs is not None and now >= self._next_tel:
            self._next_tel = now + TELEMETRY_PERIOD_S
            self._telemetry(truth)

    def _telemetry(self, t: m.PlantTruth) -> None:
        """The ground-station stream: VFR_HUD and NAMED_VALUE_FLOAT (time_boot_ms = sim time)."""
        ms = t.time_us // 1000
        tmax = self.stepper.conditions.params.torque_max_nm
        r = self.stepper.conditions.params.wheel_radius_m
        throttle = int(round(100.0 * t.torque_applied_nm / tmax))
        self._send(m.VfrHud(t.wheel_speed_radps * r, t.ground_speed_mps, 0, throttle, 0.0, 0.0),
                   self.gcs)
        for name, value in (("slip", t.slip), ("slip_opt", t.slip_opt), ("mu", t.mu),
                            ("mu_max", t.mu_max), ("torque", t.torque_cmd_nm),
                            ("torque_ap", t.torque_applied_nm), ("wheel", t.wheel_speed_radps),
                            ("dist", t.distance_m)):
            self._send(m.NamedValueFloat(ms, name, value), self.gcs)

    def _stats(self) -> m.NodeStats:
        return _stats_message(m.Node.PLANT, self.stepper.time_us, self.codec,
                              frames_sent=self.frames_sent, frames_resent=self.frames_resent,
                              link_lost=self.link_lost, overruns=self.pacer.overruns,
                              worst_late_us=int(self.pacer.worst_late_s * 1e6))

    # -- receiving --------------------------------------------------------------------
    def _handle(self, data: bytes, addr: Address, frame: int) -> m.BrakeCommand | None:
        """Dispatch one datagram; return the command if it answers `frame`.

        What the plant receives goes to the logger with its next batch, as received,
        unless the codec dropped any of it (bad input is counted, not logged).
        """
        codec = self.codec
        dropped = codec.stats.dropped
        if frame < 0:
            # Between frames (start-up, pacing), where the sender's ids are worth the cost.
            received = codec.decode_packets(data)
            msgs = [rx.message for rx in received]
            for rx in received:
                if isinstance(rx.message, m.Heartbeat) and (rx.sysid, rx.compid) == IDS["ecu"]:
                    self.ecu_alive = True
        else:
            msgs = codec.decode(data)  # senders: the ECU's and the injector's sysids only
        if codec.stats.dropped == dropped:
            self.batch.append(data)
        answer = None
        for msg in msgs:
            if isinstance(msg, m.BrakeCommand):
                if msg.frame == frame:
                    answer = msg
                # else: a stale or duplicate answer, dropped
            elif isinstance(msg, m.ScenarioEvent):
                self._on_event(msg, addr)
        return answer

    def _on_event(self, msg: m.ScenarioEvent, addr: Address) -> None:
        st = self.stepper
        if msg.event_id in self.events_seen:
            result = m.EventResult.ACCEPTED  # a resend of one we have: ack again
        else:
            try:
                # "Now" is the next frame: the current one may have been measured already.
                ev: Event = event_from_wire(msg, st.time_us + st.period_us, self.sc.runways)
            except InputError as exc:
                self.statustext(f"event {msg.event_id} rejected: {exc}"[:50],
                                MAV_SEVERITY_WARNING)
                self._send(m.EventAck(msg.event_id, m.EventResult.REJECTED_INVALID, st.frame,
                                      st.time_us), addr, self.logger)
                return
            if st.schedule(ev):
                self.events_seen.add(msg.event_id)
                self.event_frames[msg.event_id] = -(-ev.time_us // st.period_us)
                result = m.EventResult.ACCEPTED
                self.statustext(f"event {msg.event_id} at {ev.time_s:.3f}s: {ev.describe()}",
                                MAV_SEVERITY_NOTICE)
            else:
                result = m.EventResult.REJECTED_PAST
        # The ack names the first frame whose measurement shows the event.
        frame = self.event_frames.get(msg.event_id, st.frame)
        self._send(m.EventAck(msg.event_id, result, frame, frame * st.period_us), addr,
                   self.logger)

    def _wait_until(self, deadline: float, frame: int) -> m.BrakeCommand | None:
        """Serve datagrams until the deadline; return early with the answer to `frame`."""
        ep = self.ep
        spin = self.spin.allowance() if frame >= 0 else 0.0
        while True:
            got = ep.recv(deadline - time.monotonic(), spin)
            if got is None:
                return None
            cmd = self._handle(got[0], got[1], frame)
            if cmd is not None:
                return cmd
            if self.stop.requested:
                return None

    # -- the run ----------------------------------------------------------------------
    def startup(self) -> None:
        """Wait (bounded) for the ECU's heartbeat and the injector's events before frame 0."""
        deadline = time.monotonic() + self.startup_timeout_s
        self.pacer = Pacer(self.sc.controller.period_s, self.speedup)
        while not self.stop.requested:
            now = time.monotonic()
            if self.ecu_alive and len(self.events_seen) >= self.wait_events:
                return
            if now >= deadline:
                missing = []
                if not self.ecu_alive:
                    missing.append(f"no HEARTBEAT from the ECU at {self.ecu[0]}:{self.ecu[1]}")
                if len(self.events_seen) < self.wait_events:
                    missing.append(f"{len(self.events_seen)} of {self.wait_events} events")
                raise NetworkError(f"plant: start-up timed out after {self.startup_timeout_s:g}"
                                   f" s: {'; '.join(missing)}")
            self._periodic(now, None)
            self.flush_batch()
            self._wait_until(min(deadline, now + 0.05), -1)

    def run(self) -> int:
        self.startup()
        sc = self.sc
        st = self.stepper
        ep = self.ep
        codec = self.codec
        self.pacer = pacer = Pacer(sc.controller.period_s, self.speedup)
        stop_speed = sc.stop_speed_mps
        end_us = round(sc.max_time_s * 1e6)
        pilot = sc.pilot_torque_nm
        ecu, logger = self.ecu, self.logger
        pending_truth: m.PlantTruth | None = None  # built, not yet sent to the logger
        last_truth: m.PlantTruth | None = None
        while not self.stop.requested:
            k = st.frame
            left = pacer.time_left(k)
            if left > 0:
                self._wait_until(time.monotonic() + left, -1)
            pacer.started(k)
            pkt = codec.encode(measurement_to_wire(st.measurement()))
            ep.send(pkt, ecu)
            self.frames_sent += 1
            # Off the critical path, while the ECU computes: the logger's batch with the
            # previous frame's command and truth, then this frame.
            if pending_truth is not None:
                self._send(pending_truth, logger)
                self._periodic(time.monotonic(), pending_truth)
                pending_truth = None
            self.batch.append(pkt)
            if len(self.batch) >= BATCH_PACKETS or time.monotonic() >= self._flush_at:
                self.flush_batch()
            flags = 0
            cmd = None
            if self.ecu_lost:
                cmd = self._wait_until(time.monotonic(), k)  # poll: has the ECU come back?
                if cmd is not None:
                    self.ecu_lost = False
                    self.statustext(f"ECU back at t={st.time_us * 1e-6:.3f}s",
                                    MAV_SEVERITY_NOTICE)
            else:
                silence_end = time.monotonic() + self.ecu_timeout_s
                resend_at = time.monotonic() + self.resend_s
                while cmd is None and not self.stop.requested:
                    cmd = self._wait_until(min(resend_at, silence_end), k)
                    if cmd is not None:
                        break
                    now = time.monotonic()
                    if now >= silence_end:
                        self.ecu_lost = True
                        self.link_lost += 1
                        self.statustext(f"ECU lost at t={st.time_us * 1e-6:.3f}s: pilot torque",
                                        MAV_SEVERITY_WARNING)
                        break
                    ep.send(pkt, ecu)  # the frame or its answer was lost: resend
                    self.batch.append(pkt)
                    self.frames_resent += 1
                    flags |= m.TruthFlags.RESENT
                    resend_at = now + self.resend_s
            if cmd is None:
                if self.stop.requested:
                    break
                torque = pilot
                flags |= m.TruthFlags.ECU_LOST
            else:
                torque = cmd.torque_nm
            row = st.truth(torque)
            rw = st.conditions.runway
            lam_opt, _ = optimal_slip_and_rate(row.speed_mps, *rw.coeffs, guess=self._opt_guess)
            self._opt_guess = lam_opt
            pending_truth = last_truth = truth_to_wire(
                row, lam_opt, burckhardt_mu(lam_opt, row.speed_mps, *rw.coeffs), int(flags))
            if row.speed_mps < stop_speed or row.time_us >= end_us:
                break
            st.advance(torque)
        if pending_truth is not None:
            self._send(pending_truth, logger)
        if last_truth is not None and self.gcs is not None:
            self._telemetry(last_truth)
        stopped = last_truth is not None and last_truth.ground_speed_mps < stop_speed
        if self.stop.requested:
            self.statustext(f"interrupted at t={st.time_us * 1e-6:.3f}s", MAV_SEVERITY_WARNING)
        elif stopped:
            self.statustext(f"stopped: {st.state.distance_m:.1f} m in {st.time_us * 1e-6:.2f} s")
        else:
            self.statustext(f"max_time_s reached at V={st.state.speed_mps:.1f} m/s",
                            MAV_SEVERITY_WARNING)
        self._send(self._stats(), logger)
        self.flush_batch()
        return 0


def plant_main(argv: Sequence[str], env) -> int:
    p = argparse.ArgumentParser(
        prog="abs-sitl plant",
        description="The plant: aircraft ground roll and wheels. Owns simulated time and runs "
                    "the lockstep with the ECU.")
    _common_args(p, 14600)
    p.add_argument("--scenario", required=True, help="scenario name or YAML file")
    p.add_argument("--ecu", required=True, metavar="HOST:PORT", help="the ECU's UDP address")
    p.add_argument("--log", default="none", metavar="HOST:PORT",
                   help="the logger's UDP address, or 'none' (default: %(default)s)")
    from ..cli import speedup_arg

    p.add_argument("--speedup", type=speedup_arg, default=1.0,
                   help="wall-clock pacing factor or 'max' (default: 1)")
    p.add_argument("--ecu-timeout-ms", type=float, default=100.0,
                   help="silence before the ECU is declared lost (default: %(default)s)")
    p.add_argument("--resend-ms", type=float, default=10.0,
                   help="wait before a frame is resent (default: %(default)s)")
    p.add_argument("--wait-events", type=int, default=0,
                   help="events to receive from an injector before frame 0 (default: 0)")
    p.add_argument("--startup-timeout", type=float, default=10.0,
                   help="seconds to wait for the ECU and the events (default: %(default)s)")
    _spin_arg(p)
    args = _parse(p, argv)
    if not args.ecu_timeout_ms > args.resend_ms > 0:
        raise InputError("--ecu-timeout-ms must exceed --resend-ms, and both must be > 0")
    scenario = load_scenario(args.scenario)
    ecu = parse_address(args.ecu, "--ecu")
    logger = _optional_address(args.log, "--log")
    gcs = _optional_address(args.gcs, "--gcs")
    with _running(args) as (stop, ep):
        node = PlantNode(scenario, ep, ecu, logger, gcs, args.speedup,
                         args.ecu_timeout_ms / 1000, args.resend_ms / 1000, args.wait_events,
                         args.startup_timeout, stop, args.spin_us * 1e-6)
        return node.run()


# -- ECU --------------------------------------------------------------------------------


def ecu_main(argv: Sequence[str], env) -> int:
    p = argparse.ArgumentParser(
        prog="abs-sitl ecu",
        description="The brake ECU: answers each sensor frame with a brake command from the "
                    "scenario's controller. Duplicate frames get the same answer again; stale "
                    "frames are ignored.")
    _common_args(p, 14601)
    p.add_argument("--scenario", required=True, help="scenario name or YAML file (its "
                                                     "controller, gains and nominal aircraft)")
    from ..control import CONTROLLERS

    p.add_argument("--controller", choices=sorted(CONTROLLERS), help="override the controller")
    p.add_argument("--plant", metavar="HOST:PORT",
                   help="the plant, for the start-up HEARTBEAT (frames are answered to their "
                        "sender)")
    p.add_argument("--log", default="none", metavar="HOST:PORT",
                   help="the logger's UDP address, or 'none'")
    p.add_argument("--idle-exit", type=float, default=IDLE_EXIT_S,
                   help="exit after this many seconds without a frame (default: %(default)s)")
    _spin_arg(p)
    args = _parse(p, argv)
    scenario = load_scenario(args.scenario, controller_override=args.controller)
    logger = _optional_address(args.log, "--log")
    plant = parse_address(args.plant, "--plant") if args.plant else None
    gcs = _optional_address(args.gcs, "--gcs")
    with _running(args) as (stop, ep):
        return _ecu_loop(scenario, ep, plant, logger, gcs, args.idle_exit, stop,
                         args.spin_us * 1e-6)


def _ecu_loop(sc: Scenario, ep: Endpoint, plant: Address | None, logger: Address | None,
              gcs: Address | None, idle_exit_s: float, stop: Stop, spin_s: float) -> int:
    cfg = sc.controller
    ctrl = build_controller(cfg.name, cfg.gains, cfg.nominal, cfg.period_s)
    sysid, compid = IDS["ecu"]
    codec = Codec(sysid, compid, accept_sysids=frozenset({IDS["plant"][0]}))
    heartbeat = codec.encode(m.Heartbeat(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0,
                                         0, MAV_STATE_ACTIVE))
    for dest in (plant, gcs, logger):
        if dest is not None:
            ep.send(heartbeat, dest)
    state = None
    last_frame = -1
    last_packet = b""
    duplicates = 0
    sock = ep.sock
    last_rx = time.monotonic()
    next_hb = last_rx + HEARTBEAT_PERIOD_S
    time_us = 0
    answered_at = -1.0
    policy = SpinPolicy(spin_s, ep)
    while not stop.requested:
        back_to_back = time.monotonic() - answered_at < ECU_SPIN_GAP_S
        spin = policy.allowance() if back_to_back else 0.0
        got = ep.recv(min(0.2, max(0.0, next_hb - time.monotonic())), spin)
        now = time.monotonic()
        if got is None:
            if now - last_rx > idle_exit_s:
                log.warning("ecu: no frame for %.0f s, exiting", idle_exit_s)
                break
            if now >= next_hb:
                next_hb = now + HEARTBEAT_PERIOD_S
                for dest in (plant, gcs, logger):
                    if dest is not None:
                        ep.send(heartbeat, dest)
            continue
        data, addr = got
        for msg in codec.decode(data):
            if not isinstance(msg, m.SensorFrame):
                continue
            last_rx = now
            if msg.frame == last_frame:
                duplicates += 1  # a resend: answer again without stepping the controller
                ep.send(last_packet, addr)
                continue
            if msg.frame < last_frame:
                continue  # stale
            meas = measurement_from_wire(msg)
            if state is None:
                state = ctrl.initial_state(meas)
            state, cmd = ctrl.update(state, meas)
            last_packet = codec.encode(command_to_wire(cmd))
            last_frame = msg.frame
            time_us = msg.time_us
            answered_at = time.monotonic()
            # To the plant only: the plant passes what it receives on to the logger, which
            # keeps the lockstep at one datagram each way on its critical path.
            try:
                sock.sendto(last_packet, addr)
            except OSError:
                pass
    if logger:
        ep.send(codec.encode(_stats_message(m.Node.ECU, time_us, codec,
                                            frames_resent=duplicates)), logger)
    return 0


# -- injector ---------------------------------------------------------------------------


def send_events(ep: Endpoint, plant: Address, events: Sequence[Event], timeout_s: float,
                resend_s: float = 0.1, first_id: int = 1,
                stop: Stop | None = None) -> dict[int, m.EventResult | None]:
    """Send each event stamped with its apply-at time and collect the plant's acks.

    Unacknowledged events are resent every resend_s until timeout_s. Returns
    event_id -> result (None: never acknowledged).
    """
    sysid, compid = IDS["inject"]
    codec = Codec(sysid, compid, accept_sysids=frozenset({IDS["plant"][0]}))
    ep.send(codec.encode(m.Heartbeat(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)),
            plant)
    packets = {}
    for i, ev in enumerate(events):
        eid = first_id + i
        packets[eid] = codec.encode(event_to_wire(ev, eid, *IDS["plant"]))
    results: dict[int, m.EventResult | None] = {eid: None for eid in packets}
    deadline = time.monotonic() + timeout_s
    while True:
        for eid, pkt in packets.items():
            if results[eid] is None:
                ep.send(pkt, plant)
        resend_at = min(deadline, time.monotonic() + resend_s)
        while time.monotonic() < resend_at:
            got = ep.recv_until(resend_at)
            if got is None:
                break
            for msg in codec.decode(got[0]):
                if isinstance(msg, m.EventAck) and msg.event_id in results:
                    results[msg.event_id] = m.EventResult(int(msg.result))
            if all(r is not None for r in results.values()):
                return results
        if time.monotonic() >= deadline or (stop is not None and stop.requested):
            return results


def _parse_param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise InputError(f"--param: expected NAME=VALUE, got {text!r}")
    try:
        return name, float(value)
    except ValueError:
        raise InputError(f"--param {name}: value must be a number, got {value!r}") from None


def inject_main(argv: Sequence[str], env) -> int:
    p = argparse.ArgumentParser(
        prog="abs-sitl inject",
        description="Send scenario events to a running plant over MAVLink. With --scenario, "
                    "its timeline, each event stamped with its apply-at time; otherwise one "
                    "event now (or --at).")
    p.add_argument("--plant", required=True, metavar="HOST:PORT", help="the plant's UDP address")
    p.add_argument("--scenario", help="send this scenario's events")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--runway", help="switch the runway: dry, wet, snow (or a scenario's own)")
    what.add_argument("--torque-offset", type=float, metavar="NM",
                      help="applied torque offset from now on, N·m (e.g. -200)")
    what.add_argument("--param", metavar="NAME=VALUE",
                      help="change a plant aircraft parameter, e.g. mass_kg=800")
    p.add_argument("--at", type=float, metavar="SECONDS",
                   help="simulated apply-at time (default: the next frame)")
    p.add_argument("--timeout", type=float, default=5.0,
                   help="seconds to wait for the acknowledgements (default: %(default)s)")
    p.add_argument("--fd", type=int, help=argparse.SUPPRESS)
    p.add_argument("--first-id", type=int, default=1, help=argparse.SUPPRESS)
    p.set_defaults(host="127.0.0.1", port=0)  # its own socket: any free loopback port
    args = _parse(p, argv)
    from ..events import PARAM, RUNWAY, TORQUE_OFFSET
    from ..friction import runway_by_name

    plant = parse_address(args.plant, "--plant")
    at_us = round(args.at * 1e6) if args.at is not None else 0
    if args.at is not None and args.at < 0:
        raise InputError(f"--at must be >= 0, got {args.at}")
    custom = {}
    events: list[Event] = []
    if args.scenario:
        sc = load_scenario(args.scenario)
        custom = sc.runways
        events.extend(sc.events)
    if args.runway:
        rw = custom.get(args.runway) or runway_by_name(args.runway)
        events.append(Event(at_us, RUNWAY, runway=rw))
    elif args.torque_offset is not None:
        events.append(Event(at_us, TORQUE_OFFSET, value=args.torque_offset))
    elif args.param:
        name, value = _parse_param(args.param)
        events.append(Event(at_us, PARAM, value=value, name=name))
    if not events:
        raise InputError("nothing to send: give --scenario, --runway, --torque-offset or --param")
    with _running(args) as (stop, ep):
        results = send_events(ep, plant, events, args.timeout, first_id=args.first_id, stop=stop)
    failed = 0
    for (eid, result), ev in zip(results.items(), events, strict=True):
        when = f"{ev.time_s:.3f} s" if ev.time_us else "next frame"
        verdict = "no acknowledgement" if result is None else result.name.lower()
        env.out(f"event {eid} ({ev.describe()} at {when}): {verdict}")
        failed += result not in (m.EventResult.ACCEPTED, m.EventResult.APPLIED)
    return 1 if failed else 0


# -- logger -----------------------------------------------------------------------------


def log_main(argv: Sequence[str], env) -> int:
    p = argparse.ArgumentParser(
        prog="abs-sitl log",
        description="The logger: writes every MAVLink packet it receives to a standard .tlog "
                    "(8-byte big-endian µs timestamp, then the raw packet), flushed as it goes. "
                    "Datagrams that are not valid MAVLink are counted and not written.")
    _common_args(p, 14602)
    p.add_argument("--out", required=True, metavar="FILE.tlog", help="the log to write")
    p.add_argument("--idle-exit", type=float, default=IDLE_EXIT_S,
                   help="exit after this many seconds without a packet (default: %(default)s)")
    args = _parse(p, argv)
    from ..tlog import TlogWriter

    out = Path(args.out)
    if not out.parent.is_dir():
        raise InputError(f"--out {out}: directory {out.parent} does not exist")
    gcs = _optional_address(args.gcs, "--gcs")
    codec = Codec(*IDS["log"])
    with _running(args) as (stop, ep):
        heartbeat = codec.encode(m.Heartbeat(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0,
                                             MAV_STATE_ACTIVE))
        with TlogWriter(out) as tlog:
            last_rx = time.monotonic()
            next_hb = 0.0
            while True:
                if gcs is not None and time.monotonic() >= next_hb:
                    next_hb = time.monotonic() + HEARTBEAT_PERIOD_S
                    ep.send(heartbeat, gcs)
                got = ep.recv(0.1)
                if got is not None:
                    last_rx = time.monotonic()
                    _log_datagram(codec, tlog, got[0])
                    continue
                if stop.requested:
                    break
                if time.monotonic() - last_rx > args.idle_exit:
                    log.warning("log: nothing received for %.0f s, exiting", args.idle_exit)
                    break
            for data, _ in ep.drain():  # what was queued when the stop came
                _log_datagram(codec, tlog, data)
            tlog.write(codec.encode(_stats_message(m.Node.LOGGER, 0, codec)))
    return 0


def _log_datagram(codec: Codec, tlog, data: bytes) -> None:
    """Write each good packet of a datagram as its own record (a plant batch holds several).

    The codec checks each packet's framing and CRC; what fails is counted in
    its stats and not written.
    """
    tlog.write_many(codec.good_packets(data))


def _parse(p: argparse.ArgumentParser, argv: Sequence[str]) -> argparse.Namespace:
    """argparse, with its usage errors as InputError (exit code 2 through the CLI)."""
    err = p.error

    def error(message: str) -> None:
        raise InputError(f"{message} (see {p.prog} --help)")

    p.error = error  # type: ignore[method-assign]
    try:
        return p.parse_args(list(argv))
    finally:
        p.error = err  # type: ignore[method-assign]

