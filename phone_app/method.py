"""Which method a phone runs: the paper's pipeline, or the paper plus named beyond-paper features.

Every addition maslam makes to the paper's method is one `Feature` here: a name, a one-line description, and how
switching it *off* maps onto the phone's settings (`PhoneConfig`, `FilterParams`, `RecencyParams`,
`VisionParams`). The default method ("maslam") is every feature on, which is exactly `PhoneConfig()`'s defaults,
so the default's behaviour is the one the rest of the documentation measures. The paper ("paper") is every feature
off: 100 particles, the motion model, the paper's weight update and select-with-replacement resampling, the
weighted-mean "best particle", the recency grid with its rules, blurred frames used with a certainty factor, every
landmark of the local map shared, the target rule with one maximum sensor range (`phone_app.ranges`).

Why switches rather than a second code path: a reader can then ask what one addition buys, on its own
(`paper + X`) or by its absence (`maslam - X`), and the ablation ladder (`LADDER`) adds them one at a time.
What the paper states only as a rule (the recency increment and decrement, the certainty factor, the sensor range)
is chosen once and shared by both methods (docs/perception.md, "The paper profile").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from phone_app.localization import MORE_PARTICLES, PARTICLES, FilterParams
from phone_app.ranges import MAX_SENSOR_RANGE_MM
from phone_app.vision import VisionParams

PAPER, MASLAM = "paper", "maslam"
METHODS = (PAPER, MASLAM)


@dataclass
class Settings:
    """What a method decides, as keyword overrides of the four parameter sets (empty = their defaults)."""

    phone: dict = dataclasses.field(default_factory=dict)
    filter: dict = dataclasses.field(default_factory=dict)
    recency: dict = dataclasses.field(default_factory=dict)
    vision: dict = dataclasses.field(default_factory=dict)


@dataclass(frozen=True)
class Feature:
    name: str
    description: str
    maps_onto: str  # the settings it owns, as the switch table shows them
    off: Callable[[Settings], None]  # write the paper's values into the settings
    # A feature measured not to win is kept but off in the default method (`OFF_BY_DEFAULT`): PhoneConfig()'s
    # defaults then have it off too, so `on` writes the values `--with` it needs (None: the defaults are "on").
    on: Callable[[Settings], None] | None = None


def _set(part: str, **values) -> Callable[[Settings], None]:
    def off(s: Settings) -> None:
        getattr(s, part).update(values)
    return off


def _no_share_threshold(s: Settings) -> None:
    s.phone.update(share_min_recency=1, share_min_recency_crowded=1, crowded_teammates=0)


def _no_stop_and_look(s: Settings) -> None:
    s.phone.update(stop_and_look=False, look_us=0)


# In ladder order (`LADDER`): first what keeps the pose right (a map is only as good as the pose it is written
# from), then what decides which detections go on the map, then what is shared, then deployment.
FEATURES: tuple[Feature, ...] = (
    Feature("stop-and-look", "stand still after each motion and use only sharp frames, not blurred ones",
            "PhoneConfig.stop_and_look, look_us 300 ms (paper: frames while walking, certainty x 5/8)",
            _no_stop_and_look),
    Feature("border", "weigh border contacts against the known arena outline in the filter",
            "FilterParams.use_border", _set("filter", use_border=False)),
    Feature("faces", "weigh straight faces' direction: the heading modulo a quarter turn",
            "FilterParams.use_faces", _set("filter", use_faces=False)),
    Feature("face-offsets", "weigh straight faces' position: the position across a face modulo a cell",
            "FilterParams.use_face_offsets", _set("filter", use_face_offsets=False)),
    Feature("step-calibration", "learn the robot's own step length from how the evidence moves the estimate",
            "FilterParams.step_calibration (paper: the motion model's fixed step)",
            _set("filter", step_calibration=False)),
    Feature("spread-gate", "map a frame only when the particle cloud is tight (120 mm, 10 deg)",
            "PhoneConfig.map_max_spread_mm 120 (paper: 0, no gate)", _set("phone", map_max_spread_mm=0)),
    Feature("agreement", "map a detection only when 200/256 of the particles put it in the same cell",
            "PhoneConfig.map_min_agreement_q8 200 (paper: 0)", _set("phone", map_min_agreement_q8=0)),
    Feature("clear-before-hits", "the floor seen in front of a detection is an empty ray too",
            "RecencyParams.clear_before_hits", _set("recency", clear_before_hits=False)),
    Feature("near-mapping", "map only contacts within 1.2 m, not the whole sensor range",
            "RecencyParams.max_range_mm 1200 (paper: MAX_SENSOR_RANGE_MM)",
            _set("recency", max_range_mm=MAX_SENSOR_RANGE_MM)),
    Feature("long-vision", "the vision reports contacts and empty rays out to 2 m, beyond the sensor range",
            "VisionParams.max_range_mm 2000 (paper: MAX_SENSOR_RANGE_MM)",
            _set("vision", max_range_mm=MAX_SENSOR_RANGE_MM)),
    Feature("share-threshold", "share only landmarks seen twice (four times with two or more teammates)",
            "PhoneConfig.share_min_recency 144 / _crowded 176 (paper: 1, every landmark)", _no_share_threshold),
    Feature("clear-start", "a robot another follows first walks 40 cm out of the start cell",
            "PhoneConfig.clear_start_mm 400 (paper: 0, explore at once)", _set("phone", clear_start_mm=0)),
    # Added after the ladder above was measured in full, so at its end: its rungs stay the missions measured.
    Feature("tight-face-offsets", "weigh a face's position at sd 25 mm + 3 % of its range, not 50 mm + 6 %",
            "FilterParams.face_offset_sigma_mm 25, face_offset_permille 30 (before: 50, 60)",
            _set("filter", face_offset_sigma_mm=50, face_offset_permille=60)),
    Feature("more-particles", "300 particles a robot, not the paper's 100 (an explicit --particles N wins)",
            "PhoneConfig.particles 300 (paper: 100)", _set("phone", particles=PARTICLES)),
    Feature("sharper-likelihood", "temper the filter's log-likelihood by 1/2, not the paper amount's 1/4",
            "FilterParams.temper_q8 128 (paper: 64)", _set("filter", temper_q8=64)),
    Feature("teammate-sightings", "send our cloud's spread with our pose; weigh sightings of sure teammates",
            "PhoneConfig.teammate_sightings (off: no spread byte sent, sightings unused)",
            _set("phone", teammate_sightings=False), _set("phone", teammate_sightings=True)),
    Feature("confirmed-map", "report only landmarks seen three times (recency 160); the working map keeps all",
            "PhoneConfig.report_min_recency 160 (paper: 1, every landmark)",
            _set("phone", report_min_recency=1), _set("phone", report_min_recency=160)),
)
BY_NAME = {f.name: f for f in FEATURES}
NAMES: tuple[str, ...] = tuple(f.name for f in FEATURES)  # every switch, in table order
# Switches present but off in the default method: screened and not adopted (docs/perception.md, issue 15 item 5).
OFF_BY_DEFAULT: frozenset[str] = frozenset({"teammate-sightings", "confirmed-map"})
LADDER: tuple[str, ...] = tuple(n for n in NAMES if n not in OFF_BY_DEFAULT)  # paper, +1st, ... = maslam


def profile(method: str) -> frozenset[str]:
    """The features a named method has on."""
    if method == PAPER:
        return frozenset()
    if method == MASLAM:
        return frozenset(LADDER)
    raise ValueError(f"unknown method {method!r} (one of {', '.join(METHODS)})")


def particle_count(features: Iterable[str], explicit: int | None = None) -> int:
    """A robot's particles: an explicit count wins; otherwise the method's, read from the switches' own settings
    (`more-particles` off writes the paper's count; on, PhoneConfig's default stands). A sweep records the count it
    ran, so a saved run is found again whatever the default."""
    if explicit is not None:
        return int(explicit)
    return settings(frozenset(check_names(features))).phone.get("particles", MORE_PARTICLES)


def check_names(names: Iterable[str]) -> list[str]:
    names = list(names)
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise ValueError(f"unknown feature(s) {', '.join(unknown)} (one of {', '.join(NAMES)})")
    return names


def resolve(method: str = MASLAM, with_: Iterable[str] = (), without: Iterable[str] = ()) -> frozenset[str]:
    """`--method M --with X --without Y`: the method's features, plus X, less Y."""
    return (profile(method) | set(check_names(with_))) - set(check_names(without))


def ladder() -> list[tuple[str, frozenset[str]]]:
    """The ablation ladder's rungs: (label, features), from the paper to the default method."""
    rungs = [(PAPER, frozenset())]
    for i, name in enumerate(LADDER):
        rungs.append((f"+{name}", frozenset(LADDER[:i + 1])))
    return rungs


def label(features: frozenset[str]) -> str:
    """A short name: "paper", "maslam", or the nearer of the two with the difference (+x, -y)."""
    features = frozenset(check_names(features))
    if not features:
        return PAPER
    if features == profile(MASLAM):
        return MASLAM
    default = profile(MASLAM)
    missing = [n for n in LADDER if n not in features]
    if len(features) <= len(missing):
        return PAPER + "".join(f"+{n}" for n in NAMES if n in features)
    return MASLAM + "".join(f"-{n}" for n in missing) + "".join(f"+{n}" for n in NAMES
                                                                 if n in features and n not in default)


def cli_args(features: frozenset[str]) -> str:
    """The `--method ... --with/--without ...` arguments that select these features (shortest form)."""
    features = frozenset(check_names(features))
    on = [n for n in NAMES if n in features]
    off = [n for n in LADDER if n not in features]
    if len(on) <= len(off):
        return " ".join(["--method paper"] + [f"--with {n}" for n in on])
    extra = [n for n in NAMES if n in features and n in OFF_BY_DEFAULT]
    return " ".join(["--method maslam"] + [f"--without {n}" for n in off] + [f"--with {n}" for n in extra])


def settings(features: frozenset[str]) -> Settings:
    s = Settings()
    for f in FEATURES:
        if f.name not in features:
            f.off(s)
        elif f.on is not None:
            f.on(s)
    return s


def apply(cfg, features: frozenset[str]):
    """`cfg` (a PhoneConfig with the default method's values) turned into the one for these features."""
    s = settings(frozenset(check_names(features)))
    changes = dict(s.phone)
    if s.filter:
        changes["filter_params"] = dataclasses.replace(cfg.filter_params or FilterParams(), **s.filter)
    if s.recency:
        changes["recency"] = dataclasses.replace(cfg.recency, **s.recency)
    return dataclasses.replace(cfg, **changes)


def vision_params(features: frozenset[str], base: VisionParams | None = None) -> VisionParams:
    s = settings(frozenset(check_names(features)))
    return dataclasses.replace(base or VisionParams(), **s.vision)


def table_markdown() -> str:
    """The switch table (docs/perception.md), generated so it cannot drift from the code."""
    lines = ["| # | switch | what it does | maps onto |", "|---|---|---|---|"]
    lines += [f"| {i} | `{f.name}` | {f.description} | {f.maps_onto} |" for i, f in enumerate(FEATURES, 1)]
    return "\n".join(lines)
