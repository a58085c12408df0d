"""The safety gate settles, on the real nodes, in every controller mode: one bad frame changes
nothing, a stop or an engagement request re-engages within hold + 2 periods, repeated faults
latch the gate off until the engage service, a law input that never arrives and sensors that
contradict the observer's model each give one clear state with its reason.

The bus is played by a fake tractor (by_wire_tools.FakeTractor) in the test process, a
separate process from the nodes, which run with config/by_wire.yaml and the mode under test.
Its tractor drives straight at 7 km/h (driver's angle 0, the lateral specific force 0 where
published): a motion every law's model agrees with, so the observer's sensors are consistent
and nothing but what a test injects can move the gate. One graph per mode serves every test
of the module (each test starts by making sure the gate is ENGAGED). Transitions are
counted on /diagnostics, which the controller publishes at once on every change of state.

Deadlines are the controller's bound (``ByWireController.recovery_bound_s`` of the cause) on
the gate's own clock (the ``t_s`` of its status, the same CLOCK_MONOTONIC as this process's
``time.monotonic()``) from the first frame the fake tractor published with the change, plus
what the machine adds, measured in the same run: a bus period, the largest command delivery
latency (it bounds an input's) and the largest lateness of the controller's period.
"""

from __future__ import annotations

import time

import pytest

pytest.importorskip('rclpy')

from by_wire_tools import GOOD, FakeTractor, jitter_of  # noqa: E402
from graph_tools import assert_no_orphans, graph_env, start_node, stop  # noqa: E402

from tractor_hosm_ros.core.by_wire import ByWireController  # noqa: E402
from tractor_hosm_ros.core.control import Controller  # noqa: E402
from tractor_hosm_ros.core.params import load_config, with_overrides  # noqa: E402
from tractor_hosm_ros.core.plant import PlantModel  # noqa: E402
from tractor_hosm_ros.core.reference import ReferenceModel  # noqa: E402
from tractor_hosm_ros.core.resources import config_path  # noqa: E402
from tractor_hosm_ros.core.tick import predictive_law  # noqa: E402

pytestmark = pytest.mark.slow

CONFIG = config_path('by_wire.yaml')
MODES = ('none', 'pi', 'sampled', 'hosm', 'predictive')
CFG = load_config(CONFIG)
P = CFG.safety
PERIOD_S = CFG.controller.period_s
V_X = GOOD['tractor_twist'][0]
STOP_MPS = 0.5
BUS_INPUTS = {'tractor_twist', 'implement_twist', 'hitch_angle', 'road_wheel_angle'}


def controller_of(mode: str) -> ByWireController:
    cfg = with_overrides(CFG, {'controller.mode': mode})
    v_x = cfg.scenario.v_x_mps
    law = Controller(
        cfg.controller,
        PlantModel(cfg.vehicle, v_x),
        ReferenceModel(cfg.vehicle, cfg.reference, v_x),
        predictive=predictive_law(cfg),
    )
    return ByWireController(cfg, law)


class Graph:
    """The by-wire nodes of one mode and the fake tractor that plays their bus."""

    def __init__(self, mode: str, tmp_path) -> None:
        self.mode = mode
        self.env = graph_env()
        self.ctl = controller_of(mode)
        names = (
            ['reference_node']
            + (['estimator_node'] if self.ctl.estimated else [])
            + ['controller_node']
        )
        args = ('--params-file', str(CONFIG), '-p', f'controller.mode:={mode}')
        self.logs = {n: tmp_path / f'{mode}_{n}.log' for n in names}
        self.nodes = [start_node(n, *args, env=self.env, log=self.logs[n]) for n in names]
        self.bus = FakeTractor(int(self.env['ROS_DOMAIN_ID']), road_wheel_rad=0.0, accel=True)
        self.bus.accel_on = False  # the first test: a law input that never arrived
        self.t_start = time.monotonic()

    def close(self) -> None:
        self.bus.close()
        stop(*self.nodes)
        assert_no_orphans(self.env)

    # --- what the gate said -----------------------------------------------------------

    def statuses(self, since: float) -> list[dict[str, str]]:
        return [d[3] for d in self.bus.diagnostics_since(since)]

    def states(self, since: float) -> list[str]:
        """The gate's states from ``since`` on (the state it was in then first), each change
        once; a status with every bus input stale (the machine stalled the fake tractor, not
        what a test did) is left out."""
        with self.bus.lock:
            before = [d[3] for d in self.bus.bus.diagnostics if d[0] < since][-1:]
        out: list[str] = []
        for st in before + self.statuses(since):
            if BUS_INPUTS <= set(st['stale_channels'].split(', ')):
                continue  # every bus input stale at once: a stall of the shared machine
            if not out or out[-1] != st['state']:
                out.append(st['state'])
        return out

    def wait_state(
        self, state: str, since: float, timeout_s: float = 30.0, also=lambda st: True
    ) -> dict[str, str]:
        """The first status in ``state`` (and ``also``) published after ``since``."""

        def found():
            return next(
                (st for st in self.statuses(since) if st['state'] == state and also(st)), None
            )

        self.bus.wait_for(found, timeout_s, f'{self.mode}: gate {state}')
        return found()

    def operate(self, seconds: float) -> None:
        """Wait until the controller has issued commands ``seconds`` past now (its clock)."""
        t = time.monotonic() + seconds
        self.bus.wait_for(
            lambda: self.bus.stamped_since(t),
            seconds + 10.0,
            f'{self.mode}: commands {seconds:g} s on',
        )

    def ready(self) -> float:
        """Every input good, the gate ENGAGED (re-engaged if a test left it latched)."""
        bus = self.bus
        bus.accel_on = True
        bus.v_x_mps = V_X
        bus.road_wheel_rad = 0.0
        bus.yaw_rate_noise_rps = 0.0
        for ch in bus.mode:
            bus.mode[ch] = 'good'
        if bus.state() != 'ENGAGED':
            bus.request_engaged(True)
        now = time.monotonic()
        self.wait_state('ENGAGED', now - 0.05)
        return time.monotonic()

    def slack_s(self, since: float, input_lag_s: float = 0.0) -> float:
        """A bus period, the largest command latency and lateness since ``since``, and the
        input lag measured by the test (how long an earlier change took to reach the gate)."""
        jit = jitter_of(self.bus.stamped_since(since), PERIOD_S)
        return PERIOD_S + jit.latency_max_s + jit.lateness_max_s + input_lag_s

    def restarts_logged(self) -> bool:
        return any(
            'restarted on its own' in log.read_text(encoding='utf-8', errors='replace')
            for log in self.logs.values()
        )


@pytest.fixture(scope='module', params=MODES)
def graph(request, tmp_path_factory):
    g = Graph(request.param, tmp_path_factory.mktemp(request.param))
    try:
        yield g
    finally:
        g.close()


def test_a_law_input_that_never_arrives_is_named_in_one_state(graph) -> None:
    """Predictive without tractor/accel: FAULT naming it, and nothing else, until it comes;
    the other laws do not need it and engage without it."""
    bus = graph.bus
    if graph.mode != 'predictive':
        graph.wait_state('ENGAGED', graph.t_start)
        assert 'tractor_accel' not in graph.statuses(graph.t_start)[-1]['stale_channels']
        return
    # (the start-up status may be published before this process hears the controller)
    first = graph.wait_state(
        'FAULT', graph.t_start, also=lambda st: st['stale_channels'] == 'tractor_accel'
    )
    t0 = time.monotonic()
    graph.operate(1.5)
    later = graph.statuses(t0)
    assert later and all(
        st['state'] == 'FAULT' and st['stale_channels'] == 'tractor_accel' for st in later
    ), later[-1]
    assert 'tractor_accel (no valid sample yet: the law needs it)' in first['message']
    assert all(st['counted_faults'] == '0' for st in later)
    t_on = time.monotonic()
    bus.accel_on = True
    st = graph.wait_state('ENGAGED', t_on)
    t_on = bus.first_frame_since(t_on)
    assert float(st['t_s']) - t_on <= graph.ctl.recovery_bound_s('sensor') + graph.slack_s(t0)
    assert graph.states(t_on) == ['FAULT', 'ARMING', 'ENGAGED'][-len(graph.states(t_on)) :]


def test_one_rejected_frame_changes_nothing(graph) -> None:
    bus = graph.ready()
    t0 = time.monotonic()

    def rejected() -> bool:
        return any(st['tractor_twist.rejected.out_of_range'] != '0' for st in graph.statuses(t0))

    for _ in range(5):  # the bus is best effort: a frame the controller never got is lost
        graph.bus.inject_once('tractor_twist', (V_X, 1e9, 0.0))
        try:
            graph.bus.wait_for(rejected, 2.0, 'the rejection')
            break
        except AssertionError:
            continue
    assert rejected(), 'no corrupted frame reached the controller in five tries'
    graph.operate(1.5)
    assert graph.states(t0) == ['ENGAGED'], graph.states(t0)
    last = graph.statuses(t0)[-1]
    assert last['counted_faults'] == '0' and last['level'] == 'OK', last
    assert not graph.restarts_logged(), 'an estimator or observer restarted'
    del bus


@pytest.mark.parametrize('cause', ['speed', 'request'])
def test_no_sensor_fault_re_engages_within_hold_and_two_periods(graph, cause) -> None:
    graph.ready()
    bus, t0 = graph.bus, time.monotonic()
    if cause == 'speed':
        bus.v_x_mps = STOP_MPS
    else:
        bus.request_engaged(False)
    off = graph.wait_state('DISENGAGED', t0)
    # the input path, measured on the way down: from the change on the bus to the gate
    t_change = bus.first_frame_since(t0, v_x_mps=STOP_MPS) if cause == 'speed' else t0
    lag = max(0.0, float(off['t_s']) - t_change)
    graph.operate(0.5)
    t_end = time.monotonic()
    if cause == 'speed':
        bus.v_x_mps = V_X
    else:  # the request reaches the gate at most the call's round trip after it was sent
        bus.request_engaged(True)
        lag = max(lag, time.monotonic() - t_end)
    st = graph.wait_state('ENGAGED', t_end)
    if cause == 'speed':  # from the first frame at speed, as the fake tractor published it
        t_end = bus.first_frame_since(t_end, v_x_mps=V_X)
    took = float(st['t_s']) - t_end
    bound = graph.ctl.recovery_bound_s(cause)
    assert bound == pytest.approx(P.hold_s + 2 * PERIOD_S)
    slack = graph.slack_s(t0, lag)
    print(
        f'[figure] {graph.mode} {cause}: ENGAGED {took * 1e3:.0f} ms after the cause ended '
        f'(bound {bound * 1e3:.0f} ms + measured slack {slack * 1e3:.0f} ms, of which '
        f'{lag * 1e3:.0f} ms the change reaching the gate)',
        flush=True,
    )
    assert took <= bound + slack
    assert graph.states(t0) == ['ENGAGED', 'DISENGAGED', 'ARMING', 'ENGAGED']
    assert all(s['counted_faults'] == '0' for s in graph.statuses(t0))


def test_repeated_faults_latch_until_the_engage_service(graph) -> None:
    """Bursts of implausible tractor frames: one FAULT and one recovery per burst, and the
    latch_faults-th burst leaves the gate DISENGAGED and latched, naming the cause."""
    graph.ready()
    bus, t0 = graph.bus, time.monotonic()
    for i in range(P.latch_faults):
        t_burst = time.monotonic()
        bus.mode['tractor_twist'] = 'absurd'
        graph.wait_state('FAULT', t_burst)
        graph.operate(0.1)
        t_good = time.monotonic()
        bus.mode['tractor_twist'] = 'good'
        if i < P.latch_faults - 1:
            graph.wait_state('ENGAGED', t_good)
    t_last = time.monotonic()
    st = graph.wait_state('DISENGAGED', t_last)
    assert st['latched'] == 'true' and st['level'] == 'WARN', st
    assert 'implausible input: tractor_twist' in st['message']
    graph.operate(1.5)  # good inputs: it stays off
    states = graph.states(t0)
    assert states == ['ENGAGED'] + ['FAULT', 'ARMING', 'ENGAGED'] * (P.latch_faults - 1) + [
        'FAULT',
        'DISENGAGED',
    ], states
    t_req = time.monotonic()
    assert 'latch is released' in bus.request_engaged(True)
    round_trip = time.monotonic() - t_req  # the request reached the gate within it
    st = graph.wait_state('ENGAGED', t_req)
    assert float(st['t_s']) - t_req <= graph.ctl.recovery_bound_s('request') + graph.slack_s(
        t0, round_trip
    ), [(x['state'], round(float(x['t_s']) - t_req, 3)) for x in graph.statuses(t_req - 0.5)]
    assert st['latched'] == 'false' and st['counted_faults'] == '0'


def test_sensors_inconsistent_with_the_model_give_one_fault_naming_them(graph) -> None:
    """Predictive: a gyro ten times noisier than the observer's model says. One FAULT naming
    the inconsistency, held without flipping; ENGAGED again once the sensors agree."""
    if graph.mode != 'predictive':
        pytest.skip('only the predictive law judges its sensors against a model')
    graph.ready()
    bus, t0 = graph.bus, time.monotonic()
    bus.yaw_rate_noise_rps = 10.0 * CFG.sensors.tractor_yaw_rate.noise_std
    st = graph.wait_state('FAULT', t0, also=lambda st: 'inconsistent' in st['fault_causes'])
    assert 'inconsistent' in st['fault_causes'] and 'observer degraded' in st['message'], st
    assert st['consistent'] == 'false' and st['stale_channels'] == ''
    graph.operate(2.0)
    assert graph.states(t0) == ['ENGAGED', 'FAULT'], graph.states(t0)
    t_good = time.monotonic()
    bus.yaw_rate_noise_rps = 0.0
    st = graph.wait_state('ENGAGED', t_good, timeout_s=60.0)
    took = float(st['t_s']) - bus.first_frame_since(t_good)
    bound = graph.ctl.recovery_bound_s('inconsistent')
    print(
        f'[figure] predictive inconsistent: ENGAGED {took:.2f} s after the sensors agreed '
        f'again (bound {bound:.2f} s)',
        flush=True,
    )
    assert took <= bound + graph.slack_s(t0)
    assert graph.states(t0) == ['ENGAGED', 'FAULT', 'ARMING', 'ENGAGED'], graph.states(t0)
    assert graph.statuses(t_good)[-1]['counted_faults'] == '1'
