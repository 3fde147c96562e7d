"""The team radio of a lockstep run: frames and presence released at window boundaries, wherever the peer runs.

Why: in a lockstep run (`maslam run --procs N`) the robots are spread over processes that meet only at window
boundaries, so a frame sent in one window can reach a robot in another process at the next boundary at the
earliest. For the run to be the same whichever process hosts which robot, every robot pair, in the same process
or not, gets those semantics: each device reports what it did (appeared, sent frame `seq` due at `at`, left) to
this network, the reports of every process are merged in robot order at the boundary, and `apply` schedules the
releases on the local devices' clock, never before the boundary (a radio switched on hears at once who was
present at the last boundary: that is known alike everywhere). The frames themselves still travel on Zenoh
(the receiver waits, bounded, for the physical frame at its release, as in a single-clock run); only the
schedule crosses the window exchange.

A report is a JSON-able list: ["appear", robot, addr, name], ["send", robot, src, dst, seq, at_us] or
["leave", robot, addr, name, loss_at_us, {peer: last_release_us}].
"""

from __future__ import annotations

from collections.abc import Mapping


class WindowedNetwork:
    """One process's view of a lockstep run's radios: its local devices, the whole team's presence."""

    def __init__(self, realm: str, team: Mapping[str, int], window_us: int) -> None:
        if window_us <= 0:
            raise ValueError(f"window must be positive, got {window_us} us")
        self.realm = realm
        self.robot_of = dict(team)  # bdaddr -> robot index, for every robot of the run
        self.team = {(realm, addr) for addr in team}  # what a device files in its inbox, not as a remote arrival
        self.window_us = window_us
        self.local: dict[str, object] = {}  # bdaddr -> BluetoothDevice of this process
        self.present: dict[str, str] = {}  # bdaddr -> name of every device switched on anywhere, in order
        self.outbox: list[list] = []
        self._heard_at_start: dict[str, set[str]] = {}  # local bdaddr -> who it heard when it was switched on

    def earliest_us(self, now_us: int) -> int:
        """The next window boundary after `now_us`: nothing sent now reaches anyone before it."""
        return (now_us // self.window_us + 1) * self.window_us

    # -- reports from local devices (their own thread: the run's)
    def appeared(self, device) -> None:  # noqa: ANN001 - bridge.l2cap.BluetoothDevice
        """A radio switched on: it hears at once who was present at the last boundary (that is known alike in
        every process); they hear it at the next boundary."""
        self.local[device.addr] = device
        self._heard_at_start[device.addr] = set(self.present)
        now = device.timeline.now_us()
        for addr, name in self.present.items():
            device.timeline.call_at(now, lambda d=device, a=addr, n=name: d._release_presence(a, n, True))
        self.outbox.append(["appear", self.robot_of[device.addr], device.addr, device.name])

    def sent(self, device, peer: str, seq: int, at_us: int) -> None:  # noqa: ANN001
        self.outbox.append(["send", self.robot_of[device.addr], device.addr, peer, seq, at_us])

    def left(self, device, loss_at_us: int, last_release_us: dict[str, int]) -> None:  # noqa: ANN001
        self.outbox.append(["leave", self.robot_of[device.addr], device.addr, device.name, loss_at_us,
                            dict(last_release_us)])

    def take_outbox(self) -> list[list]:
        out, self.outbox = self.outbox, []
        return out

    # -- at the boundary: every process's reports, merged
    def apply(self, reports: list[list], boundary_us: int) -> None:
        """Schedule what `reports` (every process's, any order) mean for the local devices, at or after
        `boundary_us`. Reports are taken in robot order, each robot's in the order it made them, so every process
        schedules the same releases in the same order whichever robots it hosts."""
        for report in sorted(reports, key=lambda r: r[1]):
            kind = report[0]
            if kind == "appear":
                _k, _robot, addr, name = report
                new = self.local.get(addr)
                heard = self._heard_at_start.pop(addr, set())
                for other_addr, other_name in self.present.items():
                    other = self.local.get(other_addr)
                    if other is not None:
                        other.timeline.call_at(boundary_us, lambda o=other, a=addr, n=name:
                                               o._release_presence(a, n, True))
                    if new is not None and other_addr not in heard:  # switched on in the same window
                        new.timeline.call_at(boundary_us, lambda d=new, a=other_addr, n=other_name:
                                             d._release_presence(a, n, True))
                self.present[addr] = name
            elif kind == "send":
                _k, _robot, src, dst, seq, at_us = report
                target = self.local.get(dst)
                if target is not None and dst in self.present:
                    target.timeline.call_at(max(at_us, boundary_us), lambda t=target, s=src, q=seq:
                                            t._release(s, q))
            elif kind == "leave":
                _k, _robot, addr, name, loss_at_us, last_release = report
                self.present.pop(addr, None)
                self.local.pop(addr, None)
                for other_addr, other in self.local.items():  # every local radio, heard of the leaver or not
                    at = max(loss_at_us, int(last_release.get(other_addr, 0)), boundary_us)
                    other.timeline.call_at(at, lambda o=other, a=addr, n=name: o._release_presence(a, n, False))
            else:
                raise ValueError(f"radio report of unknown kind {kind!r}")
