"""Deploy engines: a motion set + controller configuration into a controller's flash, and EEPROM settings onto a
bare Dynamixel bus. The CLI (`tools/deploy_cmd.py`) only parses arguments and prints.

Why the flash deploy is safe to interrupt anywhere: blocks go to the controller's staging area, never to the
active image; the active image changes only at COMMIT, which the controller performs atomically into its
inactive A/B slot after checking the CRC-32 of the whole staged image. A deploy killed before COMMIT leaves the old
set active (plus some staged blocks that the next deploy checks by CRC and keeps or rewrites); a deploy killed
after COMMIT has already switched. Read-back after REBOOT proves what the controller actually boots.

Why servo EEPROM writes go one servo at a time with read-back: a wrong ID or angle limit on a real servo is hard
to find again on a shared bus, so every value is read back before the next servo is touched, and a bus that does
not hold exactly the servos the configuration expects is refused before anything is written.
"""

from __future__ import annotations

import json
import logging
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bridge import phonelink as pl
from bridge.controller_client import ClientError, NoReply, PhonelinkClient, Refused
from bridge.errors import FileFormatError
from bridge.phonelink import MsgType
from firmware_emu import control_table as ct
from firmware_emu import flash as fl
from firmware_emu.motion.model import MotionSet
from host.devices import START_EMULATOR_HINT, DeployError, DeviceLost, NoDevice, WrongDevice

log = logging.getLogger(__name__)

SECTION_CONFIG = "controller_config"
EXPECTED_NAME_PREFIX = "maslam-"
WRITE_MAX = pl.MAX_PAYLOAD - 4  # FLASH_WRITE carries a u32 offset
READ_MAX = 512  # FLASH_READ limit (docs/phonelink.md)
DEFAULT_BLOCK = 512



# ---------------------------------------------------------------------------------------------- image building


def prepare_image(motions: str, config_path: str | None, block_size: int) -> tuple[MotionSet, dict, bytes, str]:
    """(motion set, sections, image, one-line summary) for a motion file and an optional controller configuration;
    a bad file is a ValueError (MotionFormatError or FileFormatError) that names it."""
    from firmware_emu.motion.loader import load_motion_file

    motion_set, warnings = load_motion_file(motions)
    for w in warnings:
        log.warning("%s: %s", motions, w)
    config = load_config(config_path) if config_path else None
    sections = image_sections(motion_set, config)
    image = build_image(sections)
    blocks = -(-len(image) // block_size)
    summary = (f"{motions}: motion set {motion_set.name!r}, {len(motion_set.pages)} pages"
               f"{', with controller config' if config is not None else ''}: image {len(image)} bytes, "
               f"{blocks} blocks of {block_size}")
    return motion_set, sections, image, summary

CONFIG_KEYS = {"name": str, "alarm_policy": str, "tick_us": int, "offsets": dict}


def check_config(doc: object, source: str) -> dict:
    """Controller configuration (JSON object); unknown keys and wrong types are refused, naming the key."""
    if not isinstance(doc, dict):
        raise FileFormatError(f"{source}: controller configuration must be a JSON object")
    for key, value in doc.items():
        if key not in CONFIG_KEYS:
            raise FileFormatError(f"{source}: unknown key {key!r} (known: {', '.join(sorted(CONFIG_KEYS))})")
        want = CONFIG_KEYS[key]
        if not isinstance(value, want) or isinstance(value, bool):
            raise FileFormatError(f"{source}: {key!r} must be {want.__name__}, got {type(value).__name__}")
    if doc.get("alarm_policy", "torque_off") not in ("torque_off", "reduced"):
        raise FileFormatError(f"{source}: alarm_policy must be 'torque_off' or 'reduced'")
    for joint, offset in doc.get("offsets", {}).items():
        if not str(joint).isdigit() or not 1 <= int(joint) <= 253 or not isinstance(offset, int) \
                or not -1023 <= offset <= 1023:
            raise FileFormatError(f"{source}: offsets[{joint!r}] = {offset!r}: want servo id 1..253 -> int -1023..1023")
    return doc


def load_json(path: str | Path) -> object:
    """A JSON file, or a FileFormatError (a ValueError) naming the file (and line:column) and what is wrong:
    missing, a directory, too big, binary, or beyond `bridge.limits` (huge integers, NaN, deep nesting)."""
    from bridge.limits import MAX_JSON_BYTES, loads_json, read_input

    return loads_json(read_input(path, "a JSON configuration", MAX_JSON_BYTES), str(path))


def load_config(path: str | Path) -> dict:
    return check_config(load_json(path), str(path))


def image_sections(motion_set: MotionSet, config: dict | None = None) -> dict[str, bytes]:
    """The flash sections this deploy owns (the controller keeps the others, e.g. servo EEPROM images)."""
    from firmware_emu.motion.project_format import to_document

    motion_set.validate()
    if motion_set.position_max != 1023:
        raise ValueError(f"motion set {motion_set.name!r} uses positions 0..{motion_set.position_max} (an MX/DARwIn "
                         "file); the project format and an AX-12 controller take 0..1023")
    text = json.dumps(to_document(motion_set), separators=(",", ":"))
    sections = {fl.SECTION_MOTION: zlib.compress(text.encode("utf-8"), 9)}  # flash.motion_text reads it back
    if config is not None:
        sections[SECTION_CONFIG] = json.dumps(config, separators=(",", ":"), sort_keys=True).encode("utf-8")
    return sections


def build_image(sections: dict[str, bytes]) -> bytes:
    """Generation 0: the controller renumbers the image so that it wins over whatever it holds."""
    return fl.encode_image(sections, 0)


# ---------------------------------------------------------------------------------------------- flash deploy
@dataclass
class Plan:
    identity: pl.Identity | None
    image_size: int
    block_size: int
    blocks: int
    staged_ok: list[bool] = field(default_factory=list)  # per block: already staged with the right CRC
    erase: bool = True

    @property
    def to_write(self) -> int:
        return self.blocks - sum(self.staged_ok)


@dataclass
class DeployResult:
    plan: Plan
    written: int = 0
    skipped: int = 0
    rewritten: int = 0  # blocks found bad at verification and written again
    committed: bool = False
    rebooted: bool = False
    verified: bool = False


Progress = Callable[[int], None]  # called with the number of blocks just handled


class FlashDeployer:
    """HELLO → survey what is staged → (ERASE) → FLASH_WRITE blocks → VERIFY → COMMIT → REBOOT → read back."""

    def __init__(self, client: PhonelinkClient, image: bytes, sections: dict[str, bytes], *,
                 expect_name: str | None = None, block_size: int = DEFAULT_BLOCK, port_name: str = "the port",
                 progress: Progress | None = None, joints: list[int] | None = None) -> None:
        if not 1 <= block_size <= WRITE_MAX:
            raise ValueError(f"block size {block_size}: must be 1..{WRITE_MAX}")
        self.client = client
        self.image = image
        self.sections = sections
        self.expect_name = expect_name
        self.block_size = block_size
        self.port_name = port_name
        self.progress = progress or (lambda n: None)
        self.joints = joints or []

    # ------------------------------------------------------------------------------------------ steps
    def blocks(self) -> list[tuple[int, bytes]]:
        b = self.block_size
        return [(off, self.image[off : off + b]) for off in range(0, len(self.image), b)]

    def handshake(self) -> pl.Identity:
        try:
            ident = self.client.hello()
        except NoReply as exc:
            if self._answers_dynamixel_ping():
                raise WrongDevice(f"{self.port_name}: a Dynamixel servo answers but no controller answered HELLO: "
                                  "this is a bare servo bus (use --servo-config FILE for servo settings)") from None
            raise NoDevice(f"{self.port_name}: no controller answered HELLO ({exc}). To test without a board, "
                           f"{START_EMULATOR_HINT}") from None
        except (ClientError, pl.PayloadError) as exc:
            raise WrongDevice(f"{self.port_name}: unexpected answer to HELLO: {exc}") from None
        log.info("identity: %s firmware %d.%d, flash page %d B, slot %d B x %d, %d joints", ident.name,
                 *ident.firmware, ident.flash_page_size, ident.flash_slot_size, ident.flash_slots, ident.joints)
        if self.expect_name is not None and ident.name != self.expect_name:
            raise WrongDevice(f"{self.port_name}: device is {ident.name!r}, expected {self.expect_name!r}")
        if self.expect_name is None and not ident.name.startswith(EXPECTED_NAME_PREFIX):
            raise WrongDevice(f"{self.port_name}: device {ident.name!r} is not a maslam controller "
                              f"(name should start with {EXPECTED_NAME_PREFIX!r}; --expect NAME to accept it)")
        if ident.flash_slots < 2:
            raise WrongDevice(f"{self.port_name}: device has {ident.flash_slots} flash slot(s); an atomic deploy "
                              "needs two (A/B)")
        if len(self.image) > ident.flash_slot_size:
            raise WrongDevice(f"{self.port_name}: image of {len(self.image)} bytes does not fit the device's "
                              f"{ident.flash_slot_size}-byte flash slot")
        beyond = [j for j in self.joints if not 1 <= j <= ident.joints]
        if beyond:
            raise WrongDevice(f"{self.port_name}: motion set drives joint(s) {beyond}; the device has joints "
                              f"1..{ident.joints}")
        return ident

    def _answers_dynamixel_ping(self, servo_id: int = 1, wait_s: float = 0.1) -> bool:
        """Tell a bare servo bus from a dead port: PING servo 1 (the factory id) and look for a status header."""
        import time

        from bridge import dynamixel as dx

        port = self.client.port
        ping = dx.instruction(servo_id, dx.PING)
        try:
            port.write(ping)
            deadline, got = time.monotonic() + wait_s, b""
            while time.monotonic() < deadline and b"\xff\xff" not in got.replace(ping, b""):
                got += port.read(port.in_waiting) if port.in_waiting else b""
                time.sleep(0.001)
        except OSError:
            return False
        return b"\xff\xff" in got.replace(ping, b"")  # our own PING echoed (a loopback) is not a servo

    def _range_crc(self, offset: int, length: int) -> tuple[int, int]:
        reply = self.client.request(MsgType.FLASH_VERIFY, struct.pack("<II", offset, length))
        return pl.decode_verify(self.client.expect(reply, MsgType.VERIFY_REPLY, "FLASH_VERIFY"))

    def survey(self, ident: pl.Identity | None) -> Plan:
        """Which blocks are already staged intact (an interrupted deploy of the same image)?"""
        blocks = self.blocks()
        plan = Plan(ident, len(self.image), self.block_size, len(blocks), [False] * len(blocks), True)
        reply = self.client.request(MsgType.FLASH_VERIFY)
        staged_len, staged_crc = pl.decode_verify(self.client.expect(reply, MsgType.VERIFY_REPLY, "FLASH_VERIFY"))
        if staged_len == len(self.image) and staged_crc == zlib.crc32(self.image):
            plan.staged_ok = [True] * len(blocks)
            plan.erase = False
            return plan
        if staged_len == 0 or staged_len > len(self.image):
            return plan
        try:
            for i, (offset, data) in enumerate(blocks):
                if offset + len(data) > staged_len:
                    break
                plan.staged_ok[i] = self._range_crc(offset, len(data)) == (len(data), zlib.crc32(data))
        except Refused as exc:  # a controller without range VERIFY: start over
            log.info("controller cannot verify a range (%s): erasing", exc)
            plan.staged_ok = [False] * len(blocks)
            return plan
        plan.erase = False
        return plan

    def plan(self) -> Plan:
        return self.survey(self.handshake())

    def run(self) -> DeployResult:
        """The whole deploy. A port that vanishes (OSError from the serial layer) or a controller that stops
        answering mid-way is `DeviceLost` (exit 3) naming the last acknowledged step: the A/B flash keeps the old
        image active until COMMIT, and a rerun resumes from the blocks already staged."""
        self.stage = "the handshake"
        try:
            return self._run()
        except (OSError, NoReply) as exc:
            reason = (getattr(exc, "strerror", None) or str(exc) or type(exc).__name__).split("\n")[0][:100]
            raise DeviceLost(f"{self.port_name}: device lost at {self.stage} ({reason}); run the same command again "
                             "to resume") from None

    def _run(self) -> DeployResult:
        plan = self.plan()
        result = DeployResult(plan)
        if plan.erase:
            self.client.ack(MsgType.FLASH_ERASE)
            log.info("erased staging")
        else:
            log.info("resuming: %d of %d blocks already staged", sum(plan.staged_ok), plan.blocks)
        blocks = self.blocks()
        for i, (offset, data) in enumerate(blocks):
            self.stage = f"block {i + 1}/{len(blocks)}"
            if plan.staged_ok[i]:
                result.skipped += 1
                log.info("kept block %d/%d (already staged, CRC matches)", i + 1, len(blocks))
            else:
                self.client.ack(MsgType.FLASH_WRITE, struct.pack("<I", offset) + data)
                result.written += 1
                log.info("wrote block %d/%d", i + 1, len(blocks))
            self.progress(1)
        self.stage = "the verification"
        self._verify_staged(result, blocks)
        self.stage = "the commit"
        self._commit(result)
        self.stage = "the reboot"
        self._reboot_and_read_back(result)
        return result

    def _verify_staged(self, result: DeployResult, blocks: list[tuple[int, bytes]]) -> None:
        want = (len(self.image), zlib.crc32(self.image))
        for _attempt in range(3):
            reply = self.client.request(MsgType.FLASH_VERIFY)
            got = pl.decode_verify(self.client.expect(reply, MsgType.VERIFY_REPLY, "FLASH_VERIFY"))
            if got == want:
                log.info("verified staged image: %d bytes, CRC-32 %08x", *want)
                return
            log.warning("staged image is %d bytes CRC %08x, expected %d bytes CRC %08x: checking blocks",
                        *got, *want)
            if got[0] > want[0]:  # something wrote past our image: only a fresh start helps
                self.client.ack(MsgType.FLASH_ERASE)
                bad = list(range(len(blocks)))
            else:
                bad = [i for i, (off, data) in enumerate(blocks)
                       if self._range_crc(off, len(data)) != (len(data), zlib.crc32(data))]
            for i in bad:
                offset, data = blocks[i]
                self.client.ack(MsgType.FLASH_WRITE, struct.pack("<I", offset) + data)
                result.rewritten += 1
                log.info("rewrote block %d/%d", i + 1, len(blocks))
        raise DeployError(f"{self.port_name}: staged image still differs after rewriting bad blocks "
                          f"(length/CRC {got} != {want}); the active image is unchanged")

    def _commit(self, result: DeployResult) -> None:
        try:
            self.client.ack(MsgType.FLASH_COMMIT, struct.pack("<I", zlib.crc32(self.image)), retries=0,
                            timeout_s=max(self.client.timeout_s, 2.0))
        except NoReply:
            log.warning("no ACK to FLASH_COMMIT: the read-back after reboot decides whether it happened")
        except Refused as exc:
            raise DeployError(f"{self.port_name}: {exc}; the active image is unchanged") from None
        else:
            result.committed = True
            log.info("committed")

    def read_active(self) -> bytes:
        out = bytearray()
        while True:
            reply = self.client.request(MsgType.FLASH_READ, struct.pack("<IH", len(out), READ_MAX))
            offset, data = pl.decode_flash_data(self.client.expect(reply, MsgType.FLASH_DATA, "FLASH_READ"))
            if offset != len(out):
                raise DeployError(f"{self.port_name}: FLASH_READ at {len(out)} answered for offset {offset}")
            out += data
            if len(data) < READ_MAX or len(out) >= fl.MAX_IMAGE:
                return bytes(out)

    def _reboot_and_read_back(self, result: DeployResult) -> None:
        try:
            self.client.ack(MsgType.REBOOT, retries=0, timeout_s=max(self.client.timeout_s, 2.0))
        except NoReply:
            log.warning("no ACK to REBOOT; checking with HELLO")
        self.client.hello()  # answers once the controller is up again
        result.rebooted = True
        log.info("rebooted")
        active = self.read_active()
        try:
            _generation, sections = fl.decode_image(active, "active image")
        except fl.FlashError as exc:
            raise DeployError(f"{self.port_name}: read-back after reboot: {exc}") from None
        for name, data in self.sections.items():
            if sections.get(name) != data:
                state = "missing" if name not in sections else "different"
                raise DeployError(f"{self.port_name}: read-back after reboot: section {name!r} is {state}; "
                                  "the controller runs its previous image")
        result.committed = True
        result.verified = True
        log.info("read back %d bytes: the new image is active", len(active))


# ---------------------------------------------------------------------------------------------- servo config
SERVO_CONFIG_FORMAT = "maslam-servo-config"
SETTINGS = {  # name -> (address, size, lo, hi)
    "cw_limit": (ct.CW_LIMIT, 2, 0, 1023),
    "ccw_limit": (ct.CCW_LIMIT, 2, 0, 1023),
    "return_delay": (ct.RETURN_DELAY, 1, 0, 254),
    "status_return_level": (ct.STATUS_RETURN_LEVEL, 1, 1, 2),  # 0 would make every later read-back impossible
    "new_id": (ct.ID, 1, 0, 253),
}
ADDR_MODEL, ADDR_ID, ADDR_SRL, ADDR_LOCK = ct.MODEL, ct.ID, ct.STATUS_RETURN_LEVEL, ct.LOCK


@dataclass
class ServoSpec:
    id: int
    model: int = 12
    settings: dict[str, int] = field(default_factory=dict)


@dataclass
class ServoConfig:
    servos: list[ServoSpec]
    source: str = ""

    def ids(self) -> list[int]:
        return [s.id for s in self.servos]


def parse_servo_config(doc: object, source: str = "<config>") -> ServoConfig:
    """The JSON document (docs/tools.md) → ServoConfig; ValueError naming the servo entry and key otherwise."""
    if not isinstance(doc, dict):
        raise FileFormatError(f"{source}: servo configuration must be a JSON object")
    unknown = set(doc) - {"format", "version", "defaults", "servos"}
    if unknown:
        raise FileFormatError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    if doc.get("format") != SERVO_CONFIG_FORMAT or doc.get("version") != 1:
        raise FileFormatError(f"{source}: expected \"format\": \"{SERVO_CONFIG_FORMAT}\" and \"version\": 1")
    defaults = doc.get("defaults", {})
    raw_servos = doc.get("servos")
    if not isinstance(defaults, dict):
        raise FileFormatError(f"{source}: \"defaults\" must be an object")
    if not isinstance(raw_servos, list) or not raw_servos:
        raise FileFormatError(f"{source}: \"servos\" must be a non-empty list")
    servos: list[ServoSpec] = []
    for index, raw in enumerate(raw_servos):
        where = f"{source}: servos[{index}]"
        if not isinstance(raw, dict) or "id" not in raw:
            raise FileFormatError(f"{where}: must be an object with an \"id\"")
        merged = {**defaults, **raw}
        spec = ServoSpec(_int(merged.pop("id"), 0, 253, f"{where}.id"), _int(merged.pop("model", 12), 0, 65535,
                                                                                f"{where}.model"))
        for key, value in merged.items():
            if key not in SETTINGS:
                raise FileFormatError(f"{where}: unknown setting {key!r} (known: {', '.join(SETTINGS)})")
            _addr, _size, lo, hi = SETTINGS[key]
            spec.settings[key] = _int(value, lo, hi, f"{where}.{key}")
        cw, ccw = spec.settings.get("cw_limit"), spec.settings.get("ccw_limit")
        if cw is not None and ccw is not None and cw > ccw:
            raise FileFormatError(f"{where}: cw_limit {cw} is above ccw_limit {ccw}")
        servos.append(spec)
    ids = [s.id for s in servos]
    if len(set(ids)) != len(ids):
        raise FileFormatError(f"{source}: servo id listed twice in {ids}")
    finals = [s.settings.get("new_id", s.id) for s in servos]
    if len(set(finals)) != len(finals):
        raise FileFormatError(f"{source}: two servos would end with the same id ({finals})")
    return ServoConfig(servos, source)


def _int(value: object, lo: int, hi: int, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise FileFormatError(f"{where}: {value!r} is not an integer {lo}..{hi}")
    return value


def load_servo_config(path: str | Path) -> ServoConfig:
    return parse_servo_config(load_json(path), str(path))


@dataclass
class BusScan:
    found: dict[int, int]  # id -> model number
    missing: list[int]
    unexpected: list[int]
    wrong_model: dict[int, int]
    collisions: list[int]  # new ids already taken by a servo that keeps its id
    renamed: dict[int, int] = field(default_factory=dict)  # config id -> new id already in effect

    @property
    def matches(self) -> bool:
        return not (self.missing or self.unexpected or self.wrong_model)


@dataclass
class ServoResult:
    id: int
    final_id: int
    written: dict[str, int] = field(default_factory=dict)
    skipped: str = ""


class ServoConfigurator:
    """EEPROM settings through the official dynamixel_sdk (PacketHandler 1.0) on any port."""

    def __init__(self, port: object, config: ServoConfig, scan_ids: list[int], port_name: str = "the port",
                 retries: int = 2) -> None:
        from dynamixel_sdk import PacketHandler

        self.port = port
        self.ph = PacketHandler(1.0)
        self.retries = retries  # READ/WRITE/PING of a configured servo are idempotent: resend on a timeout
        self.config = config
        self.scan_ids = sorted(set(scan_ids) | set(config.ids()))
        self.port_name = port_name

    def _sdk(self, op: Callable[..., tuple], *args: object, retries: int | None = None) -> tuple:
        from dynamixel_sdk import COMM_RX_TIMEOUT

        for _attempt in range((self.retries if retries is None else retries) + 1):
            self.port.is_using = False
            out = op(self.port, *args)
            if out[0 if len(out) == 2 else 1] != COMM_RX_TIMEOUT:
                break
        return out

    def scan(self) -> BusScan:
        from dynamixel_sdk import COMM_SUCCESS

        found: dict[int, int] = {}
        configured = set(self.config.ids()) | {s.settings["new_id"] for s in self.config.servos
                                               if "new_id" in s.settings}
        for servo_id in self.scan_ids:  # only the ids the config names are worth a second try
            model, result, _error = self._sdk(self.ph.ping, servo_id, retries=None if servo_id in configured else 0)
            if result == COMM_SUCCESS:
                found[servo_id] = model
        log.info("scan of %d ids: found %s", len(self.scan_ids), sorted(found))
        # A servo whose old id is silent while its new id answers was renamed by an earlier run: so a deploy can
        # be repeated (or resumed after an interruption) with the same file.
        renamed = {s.id: s.settings["new_id"] for s in self.config.servos if "new_id" in s.settings
                   and s.id not in found and s.settings["new_id"] in found}
        at = {s.id: renamed.get(s.id, s.id) for s in self.config.servos}  # spec id -> id on the bus now
        specs = {s.id: s for s in self.config.servos}
        present = set(at.values())
        keeps = {s.id for s in self.config.servos if "new_id" not in s.settings}
        collisions = [s.settings["new_id"] for s in self.config.servos if "new_id" in s.settings
                      and s.id not in renamed and s.settings["new_id"] != s.id
                      and (s.settings["new_id"] in keeps or (s.settings["new_id"] in found
                                                            and s.settings["new_id"] not in present))]
        return BusScan(found, sorted(i for i in specs if at[i] not in found), sorted(set(found) - present),
                       {i: found[at[i]] for i in specs if at[i] in found and found[at[i]] != specs[i].model},
                       collisions, renamed)

    def check(self, scan: BusScan, force: bool) -> None:
        if scan.collisions:
            raise WrongDevice(f"{self.port_name}: new id(s) {scan.collisions} already belong to servos on the bus; "
                              "two servos with one id cannot be told apart (refused even with --force)")
        if scan.matches or force:
            return
        problems = []
        if scan.missing:
            problems.append(f"expected servo(s) {scan.missing} do not answer")
        if scan.unexpected:
            where = self.config.source or "the config"
            problems.append(f"servo(s) {scan.unexpected} are on the bus but not in {where}")
        if scan.wrong_model:
            problems.append("wrong model: " + ", ".join(f"id {i} is model {m}" for i, m in scan.wrong_model.items()))
        raise WrongDevice(f"{self.port_name}: bus does not match the configuration: {'; '.join(problems)}. "
                          "Nothing was written (--force writes to the servos that are there)")

    def apply(self, scan: BusScan, progress: Progress | None = None) -> list[ServoResult]:
        results = []
        for spec in self.config.servos:
            if spec.id in scan.renamed:
                settings = {k: v for k, v in spec.settings.items() if k != "new_id"}
                results.append(self._configure(ServoSpec(scan.renamed[spec.id], spec.model, settings)))
                results[-1].id = spec.id
            elif spec.id not in scan.found:
                results.append(ServoResult(spec.id, spec.id, skipped="not on the bus"))
            else:
                results.append(self._configure(spec))
            if progress:
                progress(1)
        return results

    def _fail(self, servo_id: int, what: str, result: int, error: int) -> DeployError:
        from dynamixel_sdk import COMM_SUCCESS

        if result != COMM_SUCCESS:
            why = self.ph.getTxRxResult(result)
        else:
            why = self.ph.getRxPacketError(error)
        if error & 0x08:
            why += " (EEPROM locked? Lock, address 47, holds until a power cycle)"
        return DeployError(f"{self.port_name}: servo {servo_id}: {what}: {why}")

    def _read(self, servo_id: int, addr: int, size: int) -> int:
        from dynamixel_sdk import COMM_SUCCESS

        op = self.ph.read1ByteTxRx if size == 1 else self.ph.read2ByteTxRx
        value, result, error = self._sdk(op, servo_id, addr)
        if result != COMM_SUCCESS or error & ~0x27:  # condition bits (voltage, angle, heat, overload) are not ours
            raise self._fail(servo_id, f"read of address {addr}", result, error)
        return value

    def _write(self, servo_id: int, addr: int, size: int, value: int, level: int) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        if level >= 2:
            op = self.ph.write1ByteTxRx if size == 1 else self.ph.write2ByteTxRx
            result, error = self._sdk(op, servo_id, addr, value)
            if result != COMM_SUCCESS or error & ~0x27:
                raise self._fail(servo_id, f"write of {value} at address {addr}", result, error)
        else:  # level 1: writes are not answered
            op = self.ph.write1ByteTxOnly if size == 1 else self.ph.write2ByteTxOnly
            result = op(self.port, servo_id, addr, value)
            if result != COMM_SUCCESS:
                raise self._fail(servo_id, f"write of {value} at address {addr}", result, 0)

    def _configure(self, spec: ServoSpec) -> ServoResult:
        sid = spec.id
        out = ServoResult(sid, spec.settings.get("new_id", sid))
        level = self._read(sid, ADDR_SRL, 1)
        if self._read(sid, ADDR_LOCK, 1):
            raise DeployError(f"{self.port_name}: servo {sid}: EEPROM is locked (address 47 = 1); power-cycle it")
        order = ["cw_limit", "ccw_limit", "return_delay", "status_return_level"]
        for key in order:
            if key not in spec.settings:
                continue
            addr, size, _lo, _hi = SETTINGS[key]
            value = spec.settings[key]
            if self._read(sid, addr, size) != value:
                self._write(sid, addr, size, value, level)
                out.written[key] = value
            back = self._read(sid, addr, size)
            if back != value:
                raise DeployError(f"{self.port_name}: servo {sid}: {key} reads back {back}, wrote {value}")
            if key == "status_return_level":
                level = value
            log.info("servo %d: %s = %d", sid, key, value)
        new_id = spec.settings.get("new_id", sid)
        if new_id != sid:  # last: after this the servo only answers to its new id
            self.ph.write1ByteTxOnly(self.port, sid, ADDR_ID, new_id)
            from dynamixel_sdk import COMM_SUCCESS

            _model, result, _error = self._sdk(self.ph.ping, new_id)
            if result != COMM_SUCCESS or self._read(new_id, ADDR_ID, 1) != new_id:
                raise DeployError(f"{self.port_name}: servo {sid}: does not answer as id {new_id} after the change")
            _model, result, _error = self._sdk(self.ph.ping, sid, retries=0)
            if result == COMM_SUCCESS:
                raise DeployError(f"{self.port_name}: servo {sid}: still answers at its old id after the change")
            out.written["new_id"] = new_id
            log.info("servo %d: id = %d", sid, new_id)
        return out
