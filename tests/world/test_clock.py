"""The virtual clock's periodic events keep the order a `schedule_in` re-arm gives them."""

from __future__ import annotations

import random

from world.clock import VirtualClock


def test_periodic_events_run_in_the_order_of_a_schedule_in_rearm() -> None:
    """`every` re-arms its own event in place; a twin clock re-arming with `schedule_in` (the general path) and
    the same one-off events (same instants, some at a periodic event's time, some scheduled from inside a callback)
    runs every callback in the same order at the same times."""
    logs: list[list] = [[], []]
    clocks = [VirtualClock(), VirtualClock()]
    for which, clock in enumerate(clocks):
        log = logs[which]
        rng = random.Random(3)

        def periodic(name, period, clock=clock, log=log, which=which):  # noqa: ANN001, ANN202
            def run() -> None:
                log.append((clock.now_us, name))
                if name == "tick" and clock.now_us % 40_000 == 0:
                    clock.schedule_in(0, lambda: log.append((clock.now_us, "same-instant")))

            if which == 0:
                clock.every(period, run, start_us=period // 2 if name == "accel" else None)
            else:
                def rearm() -> None:
                    run()
                    clock.schedule_in(period, rearm)

                clock.schedule_at(period // 2 if name == "accel" else clock.now_us, rearm)

        periodic("tick", 8_000)
        periodic("accel", 10_000)
        periodic("frame", 66_666)
        for k in range(200):
            at = rng.choice([rng.randrange(0, 2_000_000), 8_000 * rng.randrange(250)])
            clock.schedule_at(at, lambda k=k, clock=clock, log=log: log.append((clock.now_us, f"once{k}")))
        for end in range(40_000, 2_000_001, 40_000):
            clock.run_before(end)
    assert logs[0] == logs[1]
    assert len(logs[0]) > 600 and any(name == "same-instant" for _, name in logs[0])
