"""Hardware in the loop: the service drives the emulated CAN base (two CiA 402 drives and a range
ring, ``nfdrive.sim.emulators.can_devices``) through the paper's arena over a CAN bus, in real time.

The robot runs at 15 units/s (the shipped config: 5) to keep the test near 25 s; the arena is the
paper's, unchanged. It runs on python-can's ``virtual`` bus always, and on ``vcan0`` too when
``NFDRIVE_TEST_CAN_CHANNEL=vcan0``.
"""

from __future__ import annotations

import dataclasses
import math
import time

import pytest

from nfdrive.drivers import DriverState
from nfdrive.io.messages import EventRecord
from nfdrive.runtime.clock import MonotonicClock
from nfdrive.runtime.service import Outcome, Service
from nfdrive.sim.emulators.can_devices import BaseTruth

from .can_helpers import (  # noqa: F401 - fixtures
    BUSES,
    TIME_SCALE,
    base_config,
    fast,
    no_leaked_buses,
    rig,
    wait_until,
)


@pytest.mark.slow
@pytest.mark.timeout(90 * TIME_SCALE)
@pytest.mark.parametrize("interface", BUSES)
def test_service_drives_the_emulated_base_through_the_paper_arena(interface: str) -> None:
    # The stale-data limit is 50 ticks, not the config's 25 (as in the arm's fig. 8 test): this
    # test is about the run and the odometry, and a loaded machine held the emulated one for
    # 2.4 s once (a stale-pose fault, right but not this test's subject; tested apart).
    config = fast(base_config())
    config = dataclasses.replace(
        config,
        service=dataclasses.replace(
            config.service, max_observation_age_s=50 / config.service.rate_hz
        ),
    )
    with rig(config, interface) as r:
        # The truth when the goal is reached, its speed, and how old the odometry of that tick
        # is (the wheels' positions of its SYNC: a loaded machine's late tick reads an older
        # one, and the robot ran on meanwhile; in the VM that was 6-16 m at 15 m/s).
        at_goal: list[tuple[BaseTruth, float, float]] = []

        def on_event(event: EventRecord) -> None:
            if event.kind == "outcome_reached":
                left, right = r.base.wheel_speeds_counts()
                ul, ur = r.options.left.units(), r.options.right.units()
                wheel_m = 0.5 * r.options.wheel_radius_m
                speed = (left * ul.rad_per_count + right * ur.rad_per_count) * wheel_m
                age_s = (time.monotonic_ns() - r.driver._odo_sync_ns) / 1e9
                at_goal.append((r.base.truth(), abs(speed), age_s))

        service = Service(r.config, MonotonicClock(), driver=r.driver, on_event=on_event)
        result = service.run(duration_s=60.0, hold_at_goal=False)
        stopped = r.base.truth()
        # After the run the driver has stopped and disabled the drives: the wheels stand.
        wait_until("wheels at rest", lambda: r.base.wheel_speeds_counts() == (0.0, 0.0), 1.0)
        wait_until(  # a shutdown completes at the drive's next step, once it stands
            "both drives disabled",
            lambda: all(d.state == "READY TO SWITCH ON" for d in r.base.drives),
            1.0,
        )
        counters = r.driver.counters
        assert r.driver.state is DriverState.CLOSED
        power_off = [v for drive in r.base.drives for _, v in drive.power_off]
        standstill_counts = r.options.standstill_mps / (
            abs(r.options.right.units().rad_per_count) * r.options.wheel_radius_m
        )
    assert result.outcome is Outcome.REACHED, result
    assert result.fault is None
    assert at_goal, "no outcome event"
    truth, speed_mps, age_s = at_goal[0]
    assert not stopped.collided
    goal = config.goal
    assert goal is not None
    # The true pose is at the goal too: odometry from the wheel encoders did not drift away.
    # Integrated once a tick, it drifts with the tick: 0.4-0.5 m over these 280 m at 100 Hz
    # (1 m allowed), 0.9-1.5 m at an eighth of the rate, in an emulated machine (2 m allowed).
    # (At a dilated tick of 80 ms and full speed each tick is 1.2 m of arc: beside heavy other
    # work the VM's uneven ticks made that 6-9 m twice. Running the robot slower by the time
    # scale instead broke the braking bound below: left as it is, named in the closing note.)
    drift_m = 1.0 if interface == "virtual" else max(1.0, TIME_SCALE / 4)
    odometry_error_m = math.hypot(
        result.final_x_m - truth.pose.x_m, result.final_y_m - truth.pose.y_m
    )
    seen = (odometry_error_m, age_s, speed_mps, truth, result, counters)
    ran_since_m = speed_mps * age_s
    assert odometry_error_m < drift_m + ran_since_m, seen
    assert (
        math.hypot(truth.pose.x_m - goal.x_m, truth.pose.y_m - goal.y_m)
        < 2 * goal.tolerance_m + ran_since_m
    ), seen
    assert result.min_clearance_m > 0.0
    # Disabled only at standstill, never while it rolled...
    assert power_off, "never disabled"
    assert max(power_off) <= standstill_counts
    # ... after braking at the deceleration limit: from speed v at a, v^2 / 2a, plus up to a
    # tick at v before the first step. Not harder (a jump to zero stops it in a tick) and not
    # coasting (the emulated base rolls v^2 / 2 * 0.5 m/s^2, 30 times as far): between half and
    # twice that, as a loop stalled by a loaded machine only lengthens the ramp (no write brakes
    # more than MAX_BRAKE_STEP_S' worth, so the limit holds whatever the stall).
    decel = r.driver.stop_decel_mps2
    braking_m = speed_mps**2 / (2 * decel) + speed_mps * r.config.service.period_ns / 1e9
    ran_on_m = math.hypot(stopped.pose.x_m - truth.pose.x_m, stopped.pose.y_m - truth.pose.y_m)
    assert 0.5 * braking_m <= ran_on_m <= 2 * braking_m, (ran_on_m, braking_m, speed_mps)
    # One SYNC per tick, answered by both drives; no frame was malformed or unexpected.
    assert counters.syncs >= result.ticks
    assert counters.tpdo_left >= 0.95 * result.ticks
    assert counters.tpdo_right >= 0.95 * result.ticks
    assert counters.gate.unknown_id == 0
    assert counters.gate.wrong_length == 0


def test_a_base_without_a_goal_starts_idle_holds_still_then_drives_to_nfdrive_goal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A hardware config without ``[goal]`` (the CAN base's driver brings none) starts the
    daemon idle: active, mode ``idle``, zero velocity on the drives, ``cmd/resume`` refused;
    the robot stands still until ``nfdrive goal X Y`` sends it off, and it reaches that goal."""
    from nfdrive.cli import main
    from nfdrive.operate import EXIT_OK, EXIT_REFUSED

    from .daemon_helpers import free_port, service_thread, wait_for

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = fast(base_config())
    config = dataclasses.replace(
        config,
        goal=None,
        zenoh=dataclasses.replace(config.zenoh, enabled=True, listen=(endpoint,)),
    )
    idle_ticks = 50
    with rig(config) as r:
        start = r.base.truth().pose
        events: list[EventRecord] = []
        service = Service(
            r.config, MonotonicClock(), driver=r.driver, zenoh=True, on_event=events.append
        )
        robot_id = r.config.service.robot_id
        at = ["--robot", robot_id, "--connect", endpoint, "--timeout", "20"]
        with service_thread(service, endpoint) as (robot, results):
            status = robot.status()
            assert (status["lifecycle"], status["mode"]) == ("active", "idle"), status
            wait_for(
                lambda: service.last is not None and service.last.tick >= idle_ticks,
                30.0,
                f"{idle_ticks} idle ticks",
            )
            status = robot.status()
            assert (status["mode"], status["goal"]) == ("idle", None), status
            assert status["command"] == {"linear_mps": 0.0, "angular_radps": 0.0}, status
            # Standing where it started: had any tick commanded motion, the base would have
            # moved at least half a tick's acceleration over one tick, a * dt^2 / 2.
            period_s = r.config.service.period_ns / 1e9
            least_m = 0.5 * r.config.robot.max_linear_accel_mps2 * period_s**2
            held = r.base.truth().pose
            assert math.hypot(held.x_m - start.x_m, held.y_m - start.y_m) < least_m
            assert r.base.wheel_speeds_counts() == (0.0, 0.0)
            assert main(["resume", *at]) == EXIT_REFUSED
            assert "idle: no goal to resume: send cmd/goal" in capsys.readouterr().err
            # Off to a goal 40 m ahead, given from the shell.
            assert main(["goal", "40", "0", "--tolerance", "2", *at]) == EXIT_OK
            assert "goal (40, 0) m within 2 m: accepted" in capsys.readouterr().out
            # About 3 s at 15 m/s: a no-hang bound for a loaded machine.
            wait_for(lambda: robot.status()["mode"] in ("reached", "fault"), 30.0, "the goal")
            assert robot.status()["mode"] == "reached", robot.status()
        truth = r.base.truth()
    kinds = [event.kind for event in events]
    idle = [event for event in events if event.kind == "idle"]
    assert len(idle) == 1, kinds
    assert idle[0].detail == f"waiting for a goal on nfdrive/{robot_id}/cmd/goal"
    assert kinds.index("idle") < kinds.index("goal") < kinds.index("outcome_reached"), kinds
    assert not truth.collided
    assert math.hypot(truth.pose.x_m - 40.0, truth.pose.y_m) < 2 * 2.0
    assert results[0].reached, results[0]
