"""The method's switches (phone_app.method): the paper profile uses none, and each switch changes what it names.

Each behaviour test runs the same input through the paper profile with and without one switch, so it fails if
the switch stops reaching the code it claims to control (or if the paper profile quietly gains it)."""

import dataclasses
import math
import types

import numpy as np
import pytest

from phone_app import method
from phone_app.app import PhoneApp, PhoneConfig
from phone_app.behaviour import Command
from phone_app.faces import Face
from phone_app.localization import PARTICLES, FilterParams, ParticleFilter, Sighting
from phone_app.ranges import MAX_SENSOR_RANGE_MM
from phone_app.recency_map import RecencyMap
from phone_app.team import TeamNode, decode
from phone_app.vision import Detection, Vision, VisionParams, VisionResult
from world import render as R

KINDS = ("forward", "back", "side_left", "side_right", "turn_left", "turn_right", "crawl", "stand", "getup_front",
         "getup_back")
START = (375, 375, 16384)  # mm, mm, bau: facing north near the south-west corner


def base_cfg(**kw) -> PhoneConfig:
    """The default method's PhoneConfig, as sim.assembly builds it for the first of two robots."""
    values = dict(robot_id=0, name="t", rows=16, cols=16, cell_mm=250, start_pose=START,
                  commands={k: i + 1 for i, k in enumerate(KINDS)}, clear_start_mm=400)
    values.update(kw)
    return PhoneConfig(**values)


def paper(*with_):
    return frozenset(with_)


class FakeLink:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def messages(self):
        return []

    def send(self, data: bytes) -> None:
        self.sent.append(data)


def app_for(features, **kw) -> PhoneApp:
    return PhoneApp(method.apply(base_cfg(**kw), features), FakeLink(), None, None)


# -- the profiles -----------------------------------------------------------------------------------------------

def test_the_default_method_is_every_switch_and_changes_nothing():
    cfg = base_cfg()
    assert method.profile("maslam") == frozenset(method.LADDER)
    assert method.apply(cfg, method.profile("maslam")) == cfg
    assert method.vision_params(method.profile("maslam")) == VisionParams()


def test_the_paper_profile_uses_no_switch():
    assert method.profile("paper") == frozenset()
    cfg = method.apply(base_cfg(), method.profile("paper"))
    fp = cfg.filter_params
    # the paper's pipeline: 100 particles, its weighting, select-with-replacement, the weighted-mean estimate
    assert cfg.particles == PARTICLES == 100 and cfg.resampler == "select"
    assert (fp.weighting, fp.estimator, fp.recovery_permille) == ("paper", "mean", 0)
    assert (fp.use_border, fp.use_faces, fp.use_face_offsets) == (False, False, False)
    assert (cfg.map_max_spread_mm, cfg.map_min_agreement_q8) == (0, 0)
    assert cfg.recency.clear_before_hits is False and cfg.recency.max_crossings_per_frame == 0
    # one maximum sensor range for vision, mapping and the target rule
    assert cfg.recency.max_range_mm == cfg.explore_range_mm == MAX_SENSOR_RANGE_MM
    assert method.vision_params(frozenset()).max_range_mm == MAX_SENSOR_RANGE_MM
    assert (cfg.share_min_recency, cfg.crowded_teammates) == (1, 0)
    assert cfg.stop_and_look is False and cfg.look_us == 0 and cfg.clear_start_mm == 0
    assert cfg.team_seen_bytes == 0 and cfg.policy == "paper"


def _differ(a: dict, b: dict) -> set:
    """The settings two overrides give different values (an absent key = the parameter set's default)."""
    absent = object()
    return {k for k in set(a) | set(b) if a.get(k, absent) != b.get(k, absent)}


@pytest.mark.parametrize("name", method.NAMES)
def test_each_switch_owns_its_settings_only(name):
    """paper + X differs from the paper in X's settings and nowhere else; every switch but X from every switch
    likewise (a switch off by default writes its on values, so it is compared by value, not by key)."""
    paper_ = method.settings(frozenset()).__dict__
    alone = method.settings(frozenset({name})).__dict__
    every = method.settings(frozenset(method.NAMES)).__dict__
    all_but = method.settings(frozenset(method.NAMES) - {name}).__dict__
    for part in ("phone", "filter", "recency", "vision"):
        assert _differ(paper_[part], alone[part]) == _differ(every[part], all_but[part]), part
    assert any(_differ(every[part], all_but[part]) for part in every), f"{name} switches nothing"


def test_resolve_labels_and_command_lines_round_trip():
    feats = method.resolve("paper", ["faces", "border"])
    assert feats == {"faces", "border"}
    assert method.resolve("maslam", without=["faces"]) == frozenset(method.LADDER) - {"faces"}
    assert method.label(feats) == "paper+border+faces"
    assert method.label(frozenset(method.LADDER) - {"faces"}) == "maslam-faces"
    for _, rung in method.ladder():
        args = method.cli_args(rung).split()
        name = args[1]
        with_ = [args[i + 1] for i, a in enumerate(args) if a == "--with"]
        without = [args[i + 1] for i, a in enumerate(args) if a == "--without"]
        assert method.resolve(name, with_, without) == rung
    with pytest.raises(ValueError, match="unknown feature"):
        method.resolve("paper", ["telepathy"])
    assert len(method.ladder()) == len(method.LADDER) + 1 and method.ladder()[-1][1] == method.profile("maslam")


def test_a_switch_off_by_default_is_named_and_selected_from_the_default_method():
    """`teammate-sightings` was screened and not adopted: present, off in "maslam" (whose PhoneConfig has it off),
    and `--with` it gives a label and a command line that select exactly it."""
    assert "teammate-sightings" in method.OFF_BY_DEFAULT and "teammate-sightings" not in method.LADDER
    assert "teammate-sightings" in method.NAMES and not base_cfg().teammate_sightings
    on = method.resolve("maslam", ["teammate-sightings"])
    assert on == method.profile("maslam") | {"teammate-sightings"}
    assert method.label(on) == "maslam+teammate-sightings"
    assert method.cli_args(on) == "--method maslam --with teammate-sightings"
    assert method.apply(base_cfg(), on).teammate_sightings
    assert method.label(on - {"faces"}) == "maslam-faces+teammate-sightings"
    args = method.cli_args(on - {"faces"}).split()
    assert method.resolve(args[1], [args[i + 1] for i, a in enumerate(args) if a == "--with"],
                          [args[i + 1] for i, a in enumerate(args) if a == "--without"]) == on - {"faces"}


# -- one behaviour test per switch ------------------------------------------------------------------------------

def _filter(features) -> ParticleFilter:
    params = method.apply(base_cfg(), features).filter_params
    return ParticleFilter(100, (2000, 2000, 3000), seed=5, params=params, start_sd_mm=80, start_sd_bau=900)


def _moved(pf: ParticleFilter, result: VisionResult) -> bool:
    before = (pf.x.copy(), pf.y.copy(), pf.th.copy(), pf.w.copy())
    pf.update(result, RecencyMap(16, 16, 250))
    return not all(np.array_equal(a, b) for a, b in zip(before, (pf.x, pf.y, pf.th, pf.w), strict=True))


def test_switch_border_weighs_border_contacts():
    result = VisionResult(border_rays=[(0, 1500, 200), (2000, 1600, 200)])
    assert not _moved(_filter(paper()), result)
    assert _moved(_filter(paper("border")), result)


FACE = Face(angle_bau=1200, sd_bau=364, points=30, length_mm=600, range_mm=800, lateral_mm=90)


def test_switch_faces_weighs_the_faces_direction():
    far = dataclasses.replace(FACE, range_mm=1400)  # beyond the position cue's 1 m: only the heading cue sees it
    assert not _moved(_filter(paper()), VisionResult(faces=[far]))
    assert _moved(_filter(paper("faces")), VisionResult(faces=[far]))
    assert not _moved(_filter(paper("face-offsets")), VisionResult(faces=[far]))


def test_switch_face_offsets_weighs_the_faces_position_on_its_own():
    assert not _moved(_filter(paper()), VisionResult(faces=[FACE]))
    assert _moved(_filter(paper("face-offsets")), VisionResult(faces=[FACE]))


def test_switch_step_calibration_learns_the_step_length_from_the_evidence():
    for features, learns in ((paper(), False), (paper("step-calibration"), True)):
        pf = _filter(features)
        for _ in range(20):
            pf.predict("forward", 4)
            pf.x = pf.x - 40  # the evidence keeps showing the walk a fifth short of the model's
            pf.th = pf.th * 0 + 3000
        assert (pf.step_scale_q10 < 1024) is learns and (pf.step_scale_q10 == 1024) is not learns


def test_switch_tight_face_offsets_weighs_a_face_off_the_grid_line_less():
    faces = [FACE]
    loose = _filter(paper("face-offsets"))
    tight = _filter(paper("face-offsets", "tight-face-offsets"))
    assert np.array_equal(loose.x, tight.x) and np.array_equal(loose.th, tight.th)  # the same particles
    s_loose = loose._face_offset_scores(faces, 250)[:, 0]
    s_tight = tight._face_offset_scores(faces, 250)[:, 0]
    assert (s_tight <= s_loose).all() and int(s_tight.sum()) < int(s_loose.sum()) * 3 // 4
    assert not _moved(_filter(paper("tight-face-offsets")), VisionResult(faces=faces))  # it sharpens, not adds


def test_switch_more_particles_runs_300_and_the_paper_100():
    assert app_for(paper()).pf.n == PARTICLES == 100
    assert app_for(paper("more-particles")).pf.n == 300 == app_for(method.profile("maslam")).pf.n
    assert (method.particle_count(paper()), method.particle_count(method.profile("maslam"))) == (100, 300)
    assert method.particle_count(method.profile("maslam"), 40) == 40 == method.particle_count(paper(), 40)


def test_switch_sharper_likelihood_doubles_the_log_weight_ratio():
    from phone_app.localization import _product_update

    score = np.array([[256] * 4, [128] * 4, [32] * 4], dtype=np.int64)  # particles matching well, so-so, poorly
    cert = np.full(4, 200, dtype=np.int64)
    w = np.full(3, 1000, dtype=np.int64)
    none = np.zeros(3, dtype=np.int64)
    ratios = {}
    for f in (paper(), paper("sharper-likelihood")):
        params = method.apply(base_cfg(), f).filter_params
        out = _product_update(w, score, cert, none, params)
        ratios[f] = math.log2(int(out[0]) / int(out[2]))
    assert ratios[paper()] > 1.0
    assert ratios[paper("sharper-likelihood")] == pytest.approx(2 * ratios[paper()], rel=0.05)


def _spread(app: PhoneApp, mm: int) -> None:
    rng = np.random.default_rng(0)
    app.pf.x = app.pf.x + rng.integers(-mm, mm + 1, app.pf.n)
    app.pf.y = app.pf.y + rng.integers(-mm, mm + 1, app.pf.n)


def test_switch_spread_gate_maps_only_from_a_tight_cloud():
    loose_paper, loose_gated = app_for(paper()), app_for(paper("spread-gate"))
    assert loose_paper.may_map() and loose_gated.may_map()  # the start cloud is tight
    _spread(loose_paper, 600)
    _spread(loose_gated, 600)
    assert loose_paper.may_map()
    assert not loose_gated.may_map()


def test_switch_agreement_drops_detections_the_cloud_puts_in_different_cells():
    result = VisionResult(detections=[Detection(1100, 0, "wall", 200)], free_rays=[])
    plain, agreeing = app_for(paper()), app_for(paper("agreement"))
    for app in (plain, agreeing):
        _spread(app, 400)
    assert plain._agreed(result) is result
    kept = agreeing._agreed(result)
    assert kept.landmarks() == [] and len(kept.free_rays) == 1


def _recency(features) -> RecencyMap:
    return RecencyMap(16, 16, 250, method.apply(base_cfg(), features).recency)


def test_switch_clear_before_hits_clears_the_floor_in_front_of_a_detection():
    pose = (1000, 2125, 0)  # facing east along the centre line of row 7
    frame = VisionResult(detections=[Detection(1000, 0, "wall", 200)], free_rays=[])
    maps = {f: _recency(f) for f in (paper(), paper("clear-before-hits"))}
    for m in maps.values():
        m.grid[7, 5] = 128  # a false landmark between the robot and the wall at 2 m
        m.observe(pose, frame)
    assert maps[paper()].grid[7, 5] == 128
    assert maps[paper("clear-before-hits")].grid[7, 5] < 128


def test_switch_near_mapping_maps_only_contacts_within_1_2_m():
    frame = VisionResult(detections=[Detection(1350, 0, "wall", 200)], free_rays=[])
    maps = {f: _recency(f) for f in (paper(), paper("near-mapping"))}
    for m in maps.values():
        m.observe((1000, 2125, 0), frame)
    assert int((maps[paper()].grid > 0).sum()) == 1
    assert int((maps[paper("near-mapping")].grid > 0).sum()) == 0


def test_switch_long_vision_reports_walls_and_empty_rays_beyond_the_sensor_range():
    g = np.zeros((16, 16), np.uint8)
    g[2:14, 10] = R.WALL  # a wall face at x = 2.5 m
    arena = types.SimpleNamespace(grid=g, cell_m=0.25)
    frame = R.render(arena, (2.5 - 1.8, 2.0, 0.32, 0.0, math.radians(20), 0.0), [], None)
    results = {f: Vision(R.DEFAULT_CAMERA, method.vision_params(f)).process(frame)
               for f in (paper(), paper("long-vision"))}
    far = [d for d in results[paper("long-vision")].landmarks() if d.range_mm > MAX_SENSOR_RANGE_MM]
    assert far, "the wall at 1.8 m is not reported with long-vision"
    assert all(d.range_mm <= MAX_SENSOR_RANGE_MM for d in results[paper()].landmarks())
    empty = g.copy()
    empty[:] = 0
    open_frame = R.render(types.SimpleNamespace(grid=empty, cell_m=0.25), (2.0, 0.5, 0.32, math.pi / 2,
                                                                           math.radians(20), 0.0), [], None)
    rays = {f: Vision(R.DEFAULT_CAMERA, method.vision_params(f)).process(open_frame).free_rays
            for f in (paper(), paper("long-vision"))}
    assert max(r for _, r in rays[paper()]) == MAX_SENSOR_RANGE_MM
    assert max(r for _, r in rays[paper("long-vision")]) == 2000


def test_switch_share_threshold_keeps_landmarks_seen_once_at_home():
    grid = np.zeros((16, 16), np.uint8)
    grid[4, 4], grid[9, 9] = 128, 176  # seen once; seen four times
    sent = {}
    for f in (paper(), paper("share-threshold")):
        cfg = method.apply(base_cfg(), f)
        node = TeamNode(0, 16, 16, cell_mm=250, share_min_recency=cfg.share_min_recency)
        msg = decode(node.make_message(grid, START, None, now_us=0))
        sent[f] = {c: v for c, v in zip(msg.cells, msg.values, strict=True) if v}
    assert sent[paper()] == {4 * 16 + 4: 128, 9 * 16 + 9: 176}
    assert sent[paper("share-threshold")] == {9 * 16 + 9: 176}


def test_switch_stop_and_look_skips_frames_taken_while_walking():
    walking = {f: app_for(f) for f in (paper(), paper("stop-and-look"))}
    for app in walking.values():
        app._in_flight = Command("forward", 2, "test")
    assert walking[paper()].ready_for_frame(1_000_000)
    assert not walking[paper("stop-and-look")].ready_for_frame(1_000_000)
    # the paper's frame taken in a motion is held until the motion's steps are predicted, then applied
    app = walking[paper()]
    app._pending = (0, VisionResult())
    app.tick(10_000)
    assert app.stats.frames_processed == 0
    app._in_flight = None
    app.tick(20_000)
    assert app.stats.frames_processed == 1
    assert method.apply(base_cfg(), paper()).look_us == 0 < method.apply(base_cfg(), paper("stop-and-look")).look_us


def test_switch_clear_start_walks_out_of_the_start_cell_first():
    plain, clearing = app_for(paper()), app_for(paper("clear-start"))
    assert not plain._clearing_start
    cmd = clearing._clear_start_command(START)
    assert cmd is not None and cmd.kind == "forward" and cmd.reason == "clear_start"


def test_filter_params_from_the_method_keep_the_missions_resampler():
    cfg = method.apply(base_cfg(resampler="systematic"), paper())
    app = PhoneApp(cfg, FakeLink(), None, None)
    assert app.pf.params.resampler == "systematic" and app.pf.params.use_faces is False
    assert FilterParams().use_faces  # the defaults stay the default method's


def test_paper_walking_frames_after_takes_no_frame_during_a_motion():
    """The unstated choice measured in docs/perception.md: blurred frames held from the motion, or only after it."""
    held = app_for(paper())
    after = PhoneApp(dataclasses.replace(method.apply(base_cfg(), paper()), walking_frames="after"), FakeLink(),
                     None, None)
    for app in (held, after):
        app._in_flight = Command("turn_left", 2, "test")
    assert held.ready_for_frame(1_000_000) and not after.ready_for_frame(1_000_000)
    after._in_flight = None
    after._accel = [(0, 0, 50), (0, 0, 60), (0, 0, 40), (0, 0, 70)]  # still swaying: stepping, but taken
    assert after.stepping() and after.ready_for_frame(1_000_000)


class FakeMesh:
    """The radio as `_send_team` uses it: one open channel, and what is broadcast on it."""

    def __init__(self) -> None:
        self.open_channels = {1: types.SimpleNamespace(outgoing_mtu=672)}
        self.sent: list[bytes] = []

    def broadcast(self, data: bytes) -> int:
        self.sent.append(data)
        return 1

    def poll(self) -> list:
        return []


HUES = (0, 108, 62, 150)  # the four paints' OpenCV hues (sim.embodiment.paint_hue)


def test_switch_teammate_sightings_sends_our_spread_and_names_sure_teammates_by_their_paint():
    plain, seeing = (app_for(f, team_hues=HUES) for f in (paper(), paper("teammate-sightings")))
    for app in (plain, seeing):
        app.mesh = FakeMesh()
        app._send_team(0)
    assert decode(plain.mesh.sent[0]).spread_mm is None
    assert decode(seeing.mesh.sent[0]).spread_mm == -(-seeing.pf.spread_mm() // 8) * 8
    sure, unsure = TeamNode(2, 16, 16), TeamNode(3, 16, 16)
    grid = np.zeros((16, 16), np.uint8)
    seeing.team.receive(sure.make_message(grid, (1000, 1500, 0), now_us=0, spread_mm=40), 1_000_000)
    seeing.team.receive(unsure.make_message(grid, (2500, 1500, 0), now_us=0, spread_mm=400), 1_000_000)
    frame = VisionResult(detections=[
        Detection(900, 100, "robot", 200, 57),  # green within the tolerance: robot 2, sure of itself
        Detection(900, 200, "robot", 200, 151),  # magenta: robot 3, whose cloud is 400 mm wide
        Detection(900, 300, "robot", 200, 108),  # blue: robot 1, never heard
        Detection(900, 400, "robot", 200, 30),  # no paint of ours (a yellow gate's edge)
        Detection(4000, 500, "robot", 200, 62),  # robot 2 again, but too far to range
        Detection(900, 600, "wall", 200),
    ])
    assert seeing._sightings(frame, 2_000_000) == [Sighting(900, 100, 1000, 1500, 40)]
    assert seeing._sightings(frame, 2_600_000) == []  # its pose is 1.6 s old: it may have walked on
    # the filter is handed the sightings only with the switch on
    handed = {}
    for app in (plain, seeing):
        app.pf.update = lambda result, m, sightings=(), app=app: handed.__setitem__(app, list(sightings)) or 0
        app.team.receive(sure.make_message(grid, (1000, 1500, 0), now_us=0, spread_mm=40), 1_900_000)
        app._pending = (0, frame)
        app.tick(2_000_000)
    assert handed[plain] == [] and handed[seeing] == [Sighting(900, 100, 1000, 1500, 40)]


def test_switch_confirmed_map_reports_only_landmarks_seen_three_times_and_keeps_the_working_map():
    plain, confirmed = (app_for(f) for f in (paper(), paper("confirmed-map")))
    for app in (plain, confirmed):
        app.map.grid[2, 2], app.map.grid[3, 3], app.map.grid[4, 4], app.map.grid[5, 5] = 64, 128, 160, 255
    working = confirmed.map.grid.copy()
    assert np.array_equal(plain.reported_map(), plain.map.grid)
    reported = confirmed.reported_map()
    assert [tuple(rc) for rc in np.argwhere(reported)] == [(4, 4), (5, 5)]
    assert reported[4, 4] == 160 and reported[5, 5] == 255
    assert np.array_equal(confirmed.map.grid, working)  # what the filter matches against keeps every landmark
    assert method.apply(base_cfg(), method.profile("maslam")).report_min_recency == 1  # off in the default method
