"""The phone's main loop: what the Nokia 5500 app does between camera frames, controller events and radio.

One `PhoneApp` per robot. It never reaches into the world or the controller: frames come from its camera, motion
results and alarms come as phonelink messages over the IrDA link, team messages come over L2CAP. Its work per frame
costs modelled ARM9 cycles; the result is applied only after cycles / clock has passed in virtual time, and frames
offered while it is still busy are dropped — so a slower phone really sees less.

The cycle of one robot: stand still and look (a sharp frame), update the particle filter and the recency map,
pick a target and the next motion, send PLAY, wait for MOTION_DONE (frames while stepping are blurred: the
accelerometer tells, and they are skipped), predict the particles by the steps done, repeat.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from bridge import phonelink
from bridge.l2cap import SduReceived
from bridge.l2cap.constants import DEFAULT_MTU
from bridge.l2cap.mesh import MeshLinks
from bridge.phonelink import Message, MsgType
from phone_app import budget as budget_mod
from phone_app.behaviour import MOTION_BEARING_BAU, Behaviour, Command, fall_side_from_accel
from phone_app.budget import PHONE_MHZ
from phone_app.explore import Explorer, OtherRobot, unit_vector_1024
from phone_app.fixedpoint import BAU_PER_TURN
from phone_app.localization import MORE_PARTICLES, FilterParams, ParticleFilter, Sighting
from phone_app.ranges import MAX_SENSOR_RANGE_MM, NEAR_MAPPING_RANGE_MM
from phone_app.recency_map import GATE, RecencyMap, RecencyParams
from phone_app.team import TeamNode
from phone_app.vision import Vision

log = logging.getLogger(__name__)

TEAM_PSM = 0x1001
ACCEL_WINDOW = 20  # samples (0.2 s at 100 Hz) to tell stepping from standing
TURN_STEP_BAU = 2731  # a nominal turn step, 15 degrees
FALL_HEADING_SD_BAU = 2731  # after a fall and a getup the heading is uncertain by about one turn step...
FALL_POSITION_SD_MM = 60  # ...and the position by about a step
FALL_SAMPLES = 30  # 0.3 s of lying at 100 Hz
# The app's recency amounts (the default method's; phone_app.method switches some off): see PhoneConfig.recency.
APP_RECENCY = RecencyParams(increment=16, decrement=64, max_range_mm=NEAR_MAPPING_RANGE_MM, clear_before_hits=True)


@dataclass
class PhoneConfig:
    robot_id: int
    name: str
    rows: int
    cols: int
    cell_mm: int
    start_pose: tuple[int, int, int]  # mm, mm, bau — the shared origin of sequential deployment
    commands: dict[str, int]  # motion kind -> controller page
    seed: int = 0
    mhz: float = float(PHONE_MHZ)
    particles: int = MORE_PARTICLES  # the paper: PARTICLES (phone_app.method `more-particles`)
    policy: str = "paper"
    resampler: str = "select"  # the paper's select-with-replacement, or "systematic" (N_eff-gated, low variance)
    team_period_us: int = 1_000_000
    # Map a frame only when the particles agree on the pose (1 sd): a map written from a rotated or shifted pose
    # is one the filter then locks onto. 10 degrees keeps coverage; 6 keeps every run tight but maps far less.
    # map_max_spread_mm 0 = no gate (the paper maps every frame from the best particle).
    map_max_spread_mm: int = 120
    map_max_heading_bau: int = 1820
    # Share a landmark once it has been seen twice (128 + one re-sighting): a single misplaced sighting stays in
    # this robot's map, where its own empty rays can clear it, instead of being copied into every teammate's.
    share_min_recency: int = 144
    # ...and with this many teammates or more (0 = never), only landmarks seen four times (128 + 3 x 16). A
    # landmark a robot mapped one cell off reaches everyone's map through the max merge, so the more robots, the
    # more shifted copies the team map holds: four robots' arena2 map scored 231 with 144 for everyone.
    share_min_recency_crowded: int = 176
    crowded_teammates: int = 2
    # The map a robot reports (`reported_map`, what it is scored on) holds only landmarks of at least this recency;
    # its working map, which the filter matches against and the team shares from, keeps every one. 1 = every
    # landmark (the paper); the `confirmed-map` switch (off by default) sets 160: seen three times (128 + 2 x 16).
    # A contact mapped one cell off from a pose a little off is seldom seen there again, a true face is.
    report_min_recency: int = 1
    # Put a detection on the map only if at least this share (of 256) of the particles, by weight, put it in the
    # same cell as the estimate does; 0 maps every detection (the paper). The others still clear the floor in front.
    map_min_agreement_q8: int = 200
    # Beyond the paper: each team message carries this many bytes of our seen-cells mask, a few rows at a time
    # (0 = off: the paper sends pose, landmarks and target only). Teammates' frontiers then skip floor we saw.
    team_seen_bytes: int = 0
    # Sequential deployment: the next robot enters only once the start cell is empty, so a robot another follows
    # first walks straight out of it, this far along its start heading while the map shows that way free (0 =
    # explore at once, the paper; see clear_start_mm_for). Turning on the spot to look into the corner behind the
    # start kept the entrance blocked 22-27 s.
    clear_start_mm: int = 0
    join_wait_us: int = 3_000_000  # a robot joining a team listens this long at most for its landmarks
    look_us: int = 300_000  # after a motion the robot stands and looks this long (at least one frame) before moving
    frame_period_us: int = 66_667  # the camera offers at most 15 frames/s
    # The paper fixes the rules, not the amounts. A fresh landmark starts at 128; an empty view ray takes 64 off
    # every landmark circle it crosses, so two clear looks erase a false landmark, while each re-sighting adds 16.
    # The floor seen in front of a detected obstacle counts as an empty ray too, or a landmark misplaced in front
    # of a wall would never be cleared. Only contacts within 1.2 m are mapped: farther ones are less precise
    # (one image row is 4 cm of range there) and a heading error moves them more.
    recency: RecencyParams = field(default_factory=lambda: APP_RECENCY)
    # The filter's options (None = FilterParams() with `resampler`); phone_app.method switches some of them off.
    filter_params: FilterParams | None = None
    # Stand still after a motion and use only sharp frames (beyond the paper). False = the paper: frames taken
    # while walking are used too, with the vision's lower certainty for a stepping robot; a frame taken during a
    # motion is held and applied after the motion's steps are predicted ("after an action ... then the weights").
    stop_and_look: bool = True
    # Without stop_and_look, which blurred frames count (the paper does not say): "held" = those taken during a
    # motion, the latest applied once its steps are predicted; "after" = only those taken once the motion is done
    # (no standing still to look: the body is still settling, so they are blurred and count at 5/8).
    walking_frames: str = "held"
    explore_range_mm: int = MAX_SENSOR_RANGE_MM  # the target rule's maximum sensor range
    # Beyond the paper, off by default (`teammate-sightings`, measured not to win: docs/perception.md): send our
    # cloud's spread with our pose, and weigh a teammate seen in a frame (ParticleFilter's sightings) when its pose
    # is recent and its own spread small. `team_hues` is the team's paint, a fixed table a real app would be
    # configured with: OpenCV hue (0..179) by robot id; a detection within `sighting_hue_tolerance` of exactly one
    # teammate's hue is that teammate. A robot's range is only good near: far ones stand on the horizon rows.
    teammate_sightings: bool = False
    team_hues: tuple[int, ...] = ()
    sighting_hue_tolerance: int = 12
    sighting_max_range_mm: int = 2500
    sighting_max_age_us: int = 1_500_000
    sighting_max_spread_mm: int = 120


CLEAR_START_MM = 400


def clear_start_mm_for(index: int, agents: int) -> int:
    """PhoneConfig.clear_start_mm for robot `index` (0-based, in deployment order) of `agents`: every robot but
    the last has another waiting behind it at the start cell."""
    return CLEAR_START_MM if index < agents - 1 else 0


@dataclass
class PhoneStats:
    frames_offered: int = 0
    frames_processed: int = 0
    frames_dropped_busy: int = 0
    frames_skipped_stepping: int = 0
    vision_skipped_degraded: int = 0
    particles: int = 0  # particles in use now (the degrader sheds them under load)
    frames_not_mapped: int = 0  # processed, but the pose was too uncertain to put landmarks on the map
    detections_not_mapped: int = 0  # landmarks the particles did not agree on (map_min_agreement_q8)
    commands_sent: int = 0
    motions_done: int = 0
    alarms: int = 0
    falls_detected: int = 0
    falls_in_motion: int = 0
    team_bytes_sent: int = 0
    team_messages_sent: int = 0
    team_max_message: int = 0
    cycles: dict[str, int] = field(default_factory=dict)


class PhoneApp:
    def __init__(self, cfg: PhoneConfig, link, radio, vision: Vision) -> None:
        self.cfg = cfg
        self.link = link  # bridge.irda.link.PhoneLink
        self.mesh: MeshLinks | None = None  # one channel per teammate
        if radio is not None:
            self.attach_radio(radio)
        self.vision = vision
        self.stats = PhoneStats(particles=cfg.particles)
        self.map = RecencyMap(cfg.rows, cfg.cols, cfg.cell_mm, cfg.recency)
        filter_params = dataclasses.replace(cfg.filter_params or FilterParams(), resampler=cfg.resampler)
        self.pf = ParticleFilter(cfg.particles, cfg.start_pose, seed=cfg.seed, params=filter_params)
        self.team = TeamNode(cfg.robot_id, cfg.rows, cfg.cols, cell_mm=cfg.cell_mm,
                             share_min_recency=cfg.share_min_recency, seen_bytes=cfg.team_seen_bytes)
        self.explorer = Explorer(cfg.rows, cfg.cols, cfg.cell_mm, policy=cfg.policy,
                                 sensor_range_mm=cfg.explore_range_mm)
        self.behaviour = Behaviour(cfg.rows, cfg.cols, cfg.cell_mm)
        self.budget = budget_mod.Budget(cfg.mhz)
        self.degrader = budget_mod.Degrader(nominal_particles=cfg.particles, min_particles=min(25, cfg.particles))
        self.busy_until_us = 0
        self._pending: tuple[int, object] | None = None  # (apply at, vision result)
        self._seq = 0
        self._in_flight: Command | None = None
        self._fresh_frames = 0
        self._still_since_us = 0
        self._started_us: int | None = None
        self._bumped = False
        self._fell_in_motion = False
        self._lying = 0
        self._fallen = False
        self._fall_side = "front"
        self._accel: list[tuple[int, int, int]] = []
        self._next_team_us = 0
        self.target: tuple[int, int, int] | None = None
        self._clearing_start = cfg.clear_start_mm > 0

    def attach_radio(self, radio) -> None:
        """Switch the Bluetooth radio on (a robot's phone joins the team when the robot is deployed)."""
        self.mesh = MeshLinks(radio, psm=TEAM_PSM)

    # -- inputs -------------------------------------------------------------------------------------------------

    def on_accel(self, sample: tuple[int, int, int]) -> None:
        """One LIS302DL sample (8-bit counts, 18 mg/digit)."""
        self._accel.append(sample)
        if len(self._accel) > ACCEL_WINDOW:
            del self._accel[0]
        # lying still for FALL_SAMPLES in a row is a fall; the gait's lateral swings reach 1 g but only briefly
        self._lying = self._lying + 1 if fall_side_from_accel(*sample)[0] else 0
        if self._in_flight is not None and self._lying >= FALL_SAMPLES:
            self._fell_in_motion = True

    def stepping(self) -> bool:
        """Body moving: the spread of the vertical axis over the window (integer, in counts)."""
        if len(self._accel) < 4:
            return False
        zs = [s[2] for s in self._accel]
        return max(zs) - min(zs) > 4

    def ready_for_frame(self, now_us: int) -> bool:
        """Would the next offered frame be processed? (Lets the world skip rendering frames nobody looks at.)"""
        if not self.cfg.stop_and_look and self.cfg.walking_frames == "after":
            return now_us >= self.busy_until_us and self._pending is None and self._in_flight is None \
                and not self._joining(now_us)
        if not self.cfg.stop_and_look:  # the paper: walking or not; a newer frame replaces one held in a motion
            return now_us >= self.busy_until_us and (self._pending is None or self._in_flight is not None) \
                and not self._joining(now_us)
        return now_us >= self.busy_until_us and self._pending is None and self._in_flight is None \
            and not self.stepping() and not self._joining(now_us)

    def _joining(self, now_us: int) -> bool:
        """Just deployed into a team that is already out there (its radios are heard): listen for the team's
        landmarks before the first look, for at most `join_wait_us` — long enough to page, never a real wait."""
        if self._started_us is None:
            self._started_us = now_us
        if self.mesh is None or self.team.counters.received or now_us >= self._started_us + self.cfg.join_wait_us:
            return False
        return bool(self.mesh.device.peers)

    def frame_not_taken(self, now_us: int) -> None:
        """A frame was offered while busy (dropped) or while stepping (skipped: motion blur)."""
        self.stats.frames_offered += 1
        if now_us < self.busy_until_us or self._pending is not None:
            self.stats.frames_dropped_busy += 1
        else:
            self.stats.frames_skipped_stepping += 1

    def on_frame(self, now_us: int, frame: np.ndarray) -> None:
        if not self.ready_for_frame(now_us):
            self.frame_not_taken(now_us)
            return
        self.stats.frames_offered += 1
        if not self.degrader.run_vision_now():  # overloaded: this frame's vision is skipped, not overrun
            self.stats.vision_skipped_degraded += 1
            return
        result = self.vision.process(frame, stepping=self.stepping())
        cycles = self.budget.frame_cycles(result, self.pf, self.map)
        duration = self.budget.us_for(cycles)
        self.busy_until_us = now_us + duration
        self._pending = (self.busy_until_us, result)
        self.degrader.after_frame(duration, self.cfg.frame_period_us)
        if self.degrader.particles != self.pf.n:  # fewer particles before skipping vision
            self.pf.resize(self.degrader.particles)
            self.stats.particles = self.pf.n

    # -- the loop -----------------------------------------------------------------------------------------------

    def tick(self, now_us: int) -> None:
        for msg in self.link.messages():
            self._on_controller(now_us, msg)
        self._poll_radio(now_us)
        if self._pending is not None and now_us >= self._pending[0] \
                and (self.cfg.stop_and_look or self._in_flight is None):
            _, result = self._pending
            self._pending = None
            self.pf.update(result, self.map, self._sightings(result, now_us) if self.cfg.teammate_sightings else ())
            if self.may_map():
                self.map.observe(self.pf.estimate(), self._agreed(result))
            else:
                self.stats.frames_not_mapped += 1
            self.stats.frames_processed += 1
            self._fresh_frames += 1
        if now_us >= self._next_team_us:
            self._next_team_us = now_us + self.cfg.team_period_us
            self._send_team(now_us)
        if (self._in_flight is None and self._fresh_frames > 0 and self._pending is None
                and now_us >= self._still_since_us + self.cfg.look_us and not self._joining(now_us)):
            self._decide(now_us)

    def _sightings(self, result, now_us: int) -> list[Sighting]:
        """The robots in this frame that are a teammate we can name by its paint, near enough to range, whose pose
        is at most `sighting_max_age_us` old and whose own spread is at most `sighting_max_spread_mm`: only a
        teammate sure of itself may pull our cloud."""
        cfg = self.cfg
        out = []
        for d in result.detections:
            if d.cls != "robot" or d.hue < 0 or d.range_mm > cfg.sighting_max_range_mm:
                continue
            near = [rid for rid, hue in enumerate(cfg.team_hues) if rid != cfg.robot_id
                    and min((d.hue - hue) % 180, (hue - d.hue) % 180) <= cfg.sighting_hue_tolerance]
            if len(near) != 1:  # no teammate has that paint, or two do (more robots than colours)
                continue
            mate = self.team.teammates.get(near[0])
            if (mate is None or mate.spread_mm is None or mate.spread_mm > cfg.sighting_max_spread_mm
                    or now_us - mate.last_heard_us > cfg.sighting_max_age_us):
                continue
            out.append(Sighting(d.range_mm, d.bearing_bau, mate.pose[0], mate.pose[1], mate.spread_mm))
        return out

    def reported_map(self) -> np.ndarray:
        """The map this robot reports: its working map less the landmarks under `report_min_recency` (a copy then;
        the working map itself otherwise)."""
        grid = self.map.grid
        if self.cfg.report_min_recency <= 1:
            return grid
        return np.where(grid >= self.cfg.report_min_recency, grid, 0).astype(grid.dtype)

    def may_map(self) -> bool:
        """May this frame go on the map? The spread gate (beyond the paper) asks for a tight cloud; without it
        (map_max_spread_mm 0) every frame is mapped from the best particle, as in the paper."""
        return self.cfg.map_max_spread_mm <= 0 or self.pf.confident(self.cfg.map_max_spread_mm,
                                                                    self.cfg.map_max_heading_bau)

    def _agreed(self, result):
        """The frame with the landmark detections the particle cloud does not agree on turned into empty rays up to
        them (the floor in front was still seen empty)."""
        if self.cfg.map_min_agreement_q8 <= 0:
            return result
        marks = result.landmarks()
        if not marks:
            return result
        share = self.pf.cell_agreement_q8(marks, self.map)
        self.budget.charge("map_agreement", self.pf.last_cycles)
        dropped = {id(d) for d, q in zip(marks, share.tolist(), strict=True) if q < self.cfg.map_min_agreement_q8}
        if not dropped:
            return result
        self.stats.detections_not_mapped += len(dropped)
        margin = self.map.params.clear_margin_mm
        kept = [d for d in result.detections if id(d) not in dropped]
        empty = [(d.bearing_bau, d.range_mm - margin - (d.range_mm >> 4)) for d in result.detections
                 if id(d) in dropped]
        return dataclasses.replace(result, detections=kept, free_rays=list(result.free_rays) + empty)

    def _decide(self, now_us: int) -> None:
        pose = self.pf.estimate()
        others = [OtherRobot(m.pose, m.target) for m in self.team.live_teammates(now_us)]
        nearest = self.team.nearest(pose[0], pose[1])
        if nearest is not None:
            others = [OtherRobot(nearest.pose, nearest.target)] + [o for o in others if o.pose != nearest.pose]
        self._check_fall()
        if self._clearing_start:
            cmd = self._clear_start_command(pose)
            if cmd is not None:
                self._send_command(cmd)
                return
        plan = self.explorer.update(now_us, self.map.grid, self.map.seen, pose, others,
                                    gates=(self.map.grid > 0) & (self.map.kind == GATE))
        self.target = plan.target_pose
        cmd = self.behaviour.next_command(now_us, pose, plan.path, fallen=self._fallen, fall_side=self._fall_side,
                                          bumped=self._bumped, target_pose=plan.target_pose)
        self._bumped = False
        self._send_command(cmd)

    def _clear_start_command(self, pose: tuple[int, int, int]) -> Command | None:
        """Walk out of the start cell along the start heading; None (and never again) once out, after a bump or
        fall, or when the map shows a landmark in the way."""
        sx, sy, sth = self.cfg.start_pose
        out = math.isqrt((pose[0] - sx) ** 2 + (pose[1] - sy) ** 2)
        if self._fallen or self._bumped or out >= self.cfg.clear_start_mm:
            self._clearing_start = False
            return None
        near = self.cfg.clear_start_mm + self.cfg.cell_mm + self.cfg.cell_mm // 2
        if any((m.pose[0] - sx) ** 2 + (m.pose[1] - sy) ** 2 < near ** 2 for m in self.team.teammates.values()):
            self._clearing_start = False  # the robot before us is still out there: leave it to the explorer
            return None
        ux, uy = unit_vector_1024(sth)
        for reach in range(self.cfg.cell_mm // 2, self.cfg.clear_start_mm + self.cfg.cell_mm, self.cfg.cell_mm // 2):
            r, c = self.explorer.cell_of(sx + ux * reach // 1024, sy + uy * reach // 1024)
            if self.map.grid[r, c] > 0:
                self._clearing_start = False
                return None
        cfg = self.behaviour.config
        left = self.cfg.clear_start_mm - out
        return Command("forward", min(max((left + cfg.step_mm - 1) // cfg.step_mm, 1), cfg.max_forward_steps),
                       "clear_start")

    def _check_fall(self) -> None:
        if not self._accel:
            return
        ax, ay, az = self._accel[-1]
        side = fall_side_from_accel(ax, ay, az)[1]
        fallen = self._lying >= FALL_SAMPLES
        if fallen and not self._fallen:
            self.stats.falls_detected += 1
        self._fallen, self._fall_side = fallen, side

    def _after_fall(self, cmd: Command | None, steps: int) -> None:
        """The robot fell during this motion: some of its steps never happened, and falling and getting up turn
        and shift it by an unknown amount. Predict half the steps and spread the particles to match."""
        self._fell_in_motion = False
        if cmd is not None and cmd.kind in self.pf.params.profile and steps // 2:
            self.budget.charge("filter_predict", self.pf.predict(cmd.kind, steps // 2))
        turn_sd = max(FALL_HEADING_SD_BAU, steps * TURN_STEP_BAU // 2 if cmd and "turn" in cmd.kind else 0)
        pf = self.pf
        pf.x = pf.x + pf.rng.normal(pf.n, FALL_POSITION_SD_MM)
        pf.y = pf.y + pf.rng.normal(pf.n, FALL_POSITION_SD_MM)
        pf.th = (pf.th + pf.rng.normal(pf.n, turn_sd)) % BAU_PER_TURN
        self.stats.falls_in_motion += 1

    def _send_command(self, cmd: Command) -> None:
        page = self.cfg.commands[cmd.kind]
        self._seq = (self._seq + 1) & 0xFF
        self.link.send(phonelink.play(self._seq, page, cmd.count).encode())
        self._in_flight = cmd
        self._fresh_frames = 0
        self.stats.commands_sent += 1

    def _on_controller(self, now_us: int, msg: Message) -> None:
        if msg.type == MsgType.MOTION_DONE:
            page, result, steps = phonelink.struct.unpack("<HBH", msg.payload[:5])
            cmd = self._in_flight
            self._in_flight = None
            self._still_since_us = now_us
            self.stats.motions_done += 1
            if self._fell_in_motion:
                self._after_fall(cmd, steps)
                self.pf.discard_walk()
            elif cmd is not None and steps:
                self.budget.charge("filter_predict", self.pf.predict(cmd.kind, steps))
                if self._bumped:  # blocked steps: the body did not go where the steps say
                    self.pf.discard_walk()
        elif msg.type == MsgType.ALARM:
            self.stats.alarms += 1
            self._bumped = True
            self.explorer.report_bump(now_us, self.pf.estimate(),
                                      MOTION_BEARING_BAU.get(self.behaviour.last_kind or "", 0))
            self._seq = (self._seq + 1) & 0xFF
            self.link.send(Message(MsgType.RECOVER, self._seq).encode())
        elif msg.type == MsgType.ERROR:
            log.warning("%s: controller error reply %s", self.cfg.name, msg.payload.hex())
            self._in_flight = None

    # -- team ---------------------------------------------------------------------------------------------------

    def _poll_radio(self, now_us: int) -> None:
        if self.mesh is None:
            return
        for ev in self.mesh.poll():
            if isinstance(ev, SduReceived):
                self.team.receive(ev.data, now_us, grid=self.map.grid, kind=self.map.kind, seen=self.map.seen)

    def _send_team(self, now_us: int) -> None:
        if self.mesh is None:
            return
        channels = list(self.mesh.open_channels.values())
        if not channels:
            return
        mtu = min(ch.outgoing_mtu or DEFAULT_MTU for ch in channels)
        crowded = 0 < self.cfg.crowded_teammates <= len(channels)
        self.team.share_min_recency = self.cfg.share_min_recency_crowded if crowded else self.cfg.share_min_recency
        data = self.team.make_message(self.map.grid, self.pf.estimate(), self.target, now_us, mtu=mtu,
                                      kind=self.map.kind, seen=self.map.seen,
                                      spread_mm=self.pf.spread_mm() if self.cfg.teammate_sightings else None)
        sent = self.mesh.broadcast(data)
        self.stats.team_bytes_sent += len(data) * sent
        self.stats.team_messages_sent += 1
        self.stats.team_max_message = max(self.stats.team_max_message, len(data))
