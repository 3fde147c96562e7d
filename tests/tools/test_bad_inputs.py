"""Every bad input file gets exit 2 and one line naming the file and the place, never a traceback (issue 18).

The corpus is generated here into tmp_path: each malformed kind the issue measured on main (arenas over 255 cells,
`cell_cm: 1e300`, `heading: 1e308`, a directory as --arena, .mtn step TIME or PAUSE of 1e308, a 5000-digit JSON
integer, a binary --config, a PNG with 1600 bad pixels) plus empty, truncated, binary, huge and wrong-type files
for every loader: text and PNG arenas (`arena check`, `run --arena`), motion files (`motion info`, `deploy`),
controller configs (`deploy --config`) and servo configs (`deploy --servo-config`). The real CLI runs in-process
(`tools.cli.main`, the same code as the `maslam` script) so 130 cases take seconds.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from helpers import MOTIONS
from tools.cli import main

GOOD_ARENA = "name: good\ncell_cm: 25\nheading: 90\nWWWWW\nW...W\nW.S.W\nWWWWW\n"


def _png(path: Path, rgb: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def _white(h: int, w: int, start: bool = True) -> np.ndarray:
    rgb = np.full((h, w, 3), 255, np.uint8)
    rgb[0, :] = 0
    if start:
        rgb[h // 2, w // 2] = (0, 255, 0)
    return rgb


def _mtn(step: str = "0.000 0.296", pages: int = 255, extra_page_lines: str = "", play: str = "0 0 1 1.0 32",
         enable: str | None = None, position: str = "512") -> bytes:
    """A RoboPlus .mtn text: page 1 has one step with PAUSE TIME `step`, the others are empty."""
    enable = enable or "enable=0" + " 1" * 18 + " 0" * 7
    lines = ["type=motion", "version=1.00", enable]
    for n in range(1, pages + 1):
        lines += ["page_begin", f"name={'Bow' if n == 1 else ''}", "compliance=" + " ".join(["5"] * 26),
                  f"play_param={play}"]
        if n == 1:
            lines.append("step=" + " ".join([position] * 26) + " " + step)
            if extra_page_lines:
                lines.append(extra_page_lines)
        lines.append("page_end")
    return ("\n".join(lines) + "\n").encode()


def _servo(doc: object) -> str:
    return json.dumps(doc)


SERVO_OK = {"format": "maslam-servo-config", "version": 1, "servos": [{"id": 1, "cw_limit": 0}]}


def build_corpus(root: Path) -> list[tuple[str, list[str], str]]:
    """(case id, argv, what the error line must name); every file written under `root`."""
    cases: list[tuple[str, list[str], str]] = []

    def file(name: str, data: bytes | str) -> Path:
        p = root / name
        p.write_bytes(data.encode() if isinstance(data, str) else data)
        return p

    def arena(case: str, name: str, data: bytes | str) -> None:
        p = file(name, data)
        cases.append((f"arena-check-{case}", ["arena", "check", str(p)], p.name))
        cases.append((f"run-arena-{case}", ["run", "--arena", str(p), "--no-progress", "--no-video",
                                            "--out", str(root / "out")], p.name))

    # -- text arenas
    text_cases = {
        "empty": "", "only-comments": "; nothing\n; here\n", "whitespace": "   \n\t\n",
        "unknown-header": "size: 5\n" + GOOD_ARENA, "bad-char": GOOD_ARENA.replace("W.S.W", "W.SXW"),
        "tab": GOOD_ARENA.replace("W.S.W", "W.S\tW"), "ragged": GOOD_ARENA.replace("W...W", "W....W"),
        "no-start": GOOD_ARENA.replace("S", "."), "two-starts": GOOD_ARENA.replace("W...W", "W.S.W"),
        "cell-1e300": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: 1e300"),
        "cell-1e-300": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: 1e-300"),
        "cell-zero": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: 0"),
        "cell-negative": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: -5"),
        "cell-nan": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: nan"),
        "cell-inf": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: inf"),
        "cell-word": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: big"),
        "cell-5000-digits": GOOD_ARENA.replace("cell_cm: 25", "cell_cm: " + "9" * 5000),
        "heading-1e308": GOOD_ARENA.replace("heading: 90", "heading: 1e308"),
        "heading-nan": GOOD_ARENA.replace("heading: 90", "heading: nan"),
        "heading-5000-digits": GOOD_ARENA.replace("heading: 90", "heading: " + "1" * 5000),
        "name-traversal": GOOD_ARENA.replace("name: good", "name: ../../etc/passwd"),
        "name-long": GOOD_ARENA.replace("name: good", "name: " + "n" * 1000),
        "wide-256": "S" + "." * 255 + "\n",
        "tall-256": "S\n" + ".\n" * 255,
        "too-far-across": "cell_cm: 1000\n" + "S" + "." * 39 + "\n",
        "truncated": GOOD_ARENA[:-9],
        "header-only": "name: x\ncell_cm: 25\n",
    }
    for case, text in text_cases.items():
        arena(case, f"{case}.txt", text)
    arena("nul-bytes", "nul.txt", GOOD_ARENA.encode() + b"\0\0\0")
    arena("latin1", "latin1.txt", "name: caf\xe9\nS\n".encode("latin-1"))
    arena("binary", "binary.txt", bytes(range(256)) * 4)
    arena("huge-text", "huge.txt", ("." * 3000 + "\n") * 3000)
    (root / "a-directory").mkdir()
    cases.append(("arena-check-directory", ["arena", "check", str(root / "a-directory")], "a-directory"))
    cases.append(("run-arena-directory", ["run", "--arena", str(root / "a-directory"), "--no-progress"],
                  "a-directory"))
    for spec in ("gen:x", "gen:1:2:3", "gen:1:8"):  # a generated arena's spec, malformed or too small
        cases.append((f"run-arena-{spec}", ["run", "--arena", spec, "--no-progress"], spec))
    (root / "dir.png").mkdir()
    cases.append(("arena-check-png-directory", ["arena", "check", str(root / "dir.png")], "dir.png"))
    cases.append(("arena-check-missing", ["arena", "check", str(root / "missing.txt")], "missing.txt"))

    # -- PNG arenas
    good_png = _png(root / "good.png", _white(8, 8)).read_bytes()
    arena("png-empty", "empty.png", b"")
    arena("png-truncated", "truncated.png", good_png[: len(good_png) // 2])
    arena("png-signature-only", "sig.png", good_png[:8])
    arena("png-random", "random.png", np.random.default_rng(1).integers(0, 256, 5000, np.uint8).tobytes())
    arena("png-text", "text.png", GOOD_ARENA)
    bomb = bytearray(good_png)
    bomb[16:24] = (100_000).to_bytes(4, "big") * 2
    arena("png-bomb-header", "bomb.png", bytes(bomb))
    # A picture of any size whose cells are uniform squares is an arena (world/arena_image.py): an odd colour, a
    # missing start mark, a wide or a 16-bit picture are read, not refused. What is still bad about a picture:
    noise = np.random.default_rng(2).integers(0, 256, (64, 64, 3), np.uint8)
    arena("png-no-cells", "noise.png", _png(root / "tmp1.png", noise).read_bytes())
    stripes = _white(10, 300)
    stripes[1:, ::2] = 0  # one-pixel columns: 300 cells a side
    arena("png-300-cells", "stripes300.png", _png(root / "tmp5.png", stripes).read_bytes())
    many = _white(40, 40)
    many[1:, :] = (12, 34, 56)
    many[20, 20] = (0, 255, 0)
    arena("png-1600-bad-pixels", "many.png", _png(root / "tmp2.png", many).read_bytes())
    two = _white(8, 8)
    two[6, 6] = (0, 255, 0)
    arena("png-two-starts", "twostarts.png", _png(root / "tmp4.png", two).read_bytes())

    # -- motion files
    def motion(case: str, name: str, data: bytes | str) -> None:
        p = file(name, data)
        cases.append((f"motion-info-{case}", ["motion", "info", str(p)], p.name))
        cases.append((f"deploy-{case}", ["deploy", str(p), "--dry-run", "--port", "auto", "--no-progress"], p.name))

    motion("mtn-time-1e308", "t1e308.mtn", _mtn("0.000 1e308"))
    motion("mtn-pause-1e308", "p1e308.mtn", _mtn("1e308 0.296"))
    motion("mtn-time-nan", "tnan.mtn", _mtn("0.000 nan"))
    motion("mtn-time-negative", "tneg.mtn", _mtn("0.000 -1"))
    motion("mtn-position-5000-digits", "pos.mtn", _mtn(position="5" * 5000))
    motion("mtn-position-range", "posrange.mtn", _mtn(position="4000"))
    motion("mtn-rate-1e308", "rate.mtn", _mtn(play="0 0 1 1e308 32"))
    motion("mtn-too-few-pages", "few.mtn", _mtn(pages=3))
    motion("mtn-truncated", "trunc.mtn", _mtn()[:5000])
    motion("mtn-header-only", "head.mtn", "type=motion\nversion=1.00\n")
    motion("mtn-bad-step", "badstep.mtn", _mtn("zero one"))
    motion("mtn-binary-after-header", "bin.mtn", b"type=motion\n" + bytes(range(256)) + b"\npage_end\n")
    motion("mtn-garbage-trailer", "trailer.mtn", _mtn() + b"\x00\x01\x02\x03\x04")
    motion("m512-short", "short.bin", bytes(256 * 512 - 1))
    motion("m512-random", "random.bin", np.random.default_rng(2).integers(0, 256, 256 * 512, np.uint8).tobytes())
    motion("m512-ff", "ff.bin", b"\xff" * (256 * 512))
    project = json.loads(MOTIONS.read_text())

    def variant(mutate) -> str:
        doc = json.loads(json.dumps(project))
        mutate(doc)
        return json.dumps(doc)

    project_cases = {
        "json-empty": "", "json-open-brace": "{", "json-array": "[]", "json-string": '"motions"',
        "json-5000-digit-int": '{"format": "maslam-motion", "version": ' + "1" * 5000 + "}",
        "json-deep": "[" * 100_000 + "]" * 100_000,
        "json-nan": variant(lambda d: d["pages"][0]["steps"][0].update(time=float("nan"))),
        "json-infinity": variant(lambda d: d["pages"][0].update(speed_rate=float("inf"))),
        "json-1e400": '{"format": "maslam-motion", "version": 1, "joints": [1], "pages": [{"number": 1, '
                      '"speed_rate": 1e400, "steps": []}]}',
        "json-time-1e308": variant(lambda d: d["pages"][0]["steps"][0].update(time=1e308)),
        "json-pause-1e308": variant(lambda d: d["pages"][0]["steps"][0].update(pause=1e308)),
        "json-pause-negative": variant(lambda d: d["pages"][0]["steps"][0].update(pause=-1)),
        "json-position-string": variant(lambda d: d["pages"][0]["steps"][0]["positions"].update({"1": "512"})),
        "json-position-range": variant(lambda d: d["pages"][0]["steps"][0]["positions"].update({"1": 99999})),
        "json-pages-string": variant(lambda d: d.update(pages="all")),
        "json-unknown-key": variant(lambda d: d["pages"][0].update(pasue=3)),
        "json-page-number-huge": variant(lambda d: d["pages"][0].update(number=10**18)),
        "json-joint-float": variant(lambda d: d.update(joints=[1.5])),
        "json-truncated": MOTIONS.read_text()[:777],
        "json-latin1": b'{"name": "caf\xe9"}',
        "json-binary": bytes(range(256)),
    }
    for case, data in project_cases.items():
        motion(case, f"{case}.json", data)
    motion("huge", "huge.json", b" " * (17 * 1024 * 1024))
    (root / "motion-dir.json").mkdir()
    cases.append(("motion-info-directory", ["motion", "info", str(root / "motion-dir.json")], "motion-dir.json"))
    cases.append(("motion-info-missing", ["motion", "info", str(root / "nope.mtn")], "nope.mtn"))

    # -- controller configuration (deploy --config) next to a good motion set
    def config(case: str, data: bytes | str) -> None:
        p = file(f"config-{case}.json", data)
        cases.append((f"deploy-config-{case}", ["deploy", str(MOTIONS), "--config", str(p), "--dry-run", "--port",
                                                "auto", "--no-progress"], p.name))

    for case, data in {
        "binary": bytes(range(256)) * 3, "empty": "", "not-object": "[1, 2]", "unknown-key": '{"speed": 1}',
        "wrong-type": '{"tick_us": "fast"}', "5000-digits": '{"tick_us": ' + "7" * 5000 + "}",
        "nan": '{"tick_us": NaN}', "offset-range": '{"offsets": {"1": 5000}}', "truncated": '{"name": "a',
        "deep": "{\"a\":" * 5000 + "1" + "}" * 5000,
    }.items():
        config(case, data)
    (root / "config-dir").mkdir()
    cases.append(("deploy-config-directory", ["deploy", str(MOTIONS), "--config", str(root / "config-dir"),
                                              "--dry-run", "--port", "auto"], "config-dir"))

    # -- servo configuration (deploy --servo-config)
    def servo(case: str, data: bytes | str) -> None:
        p = file(f"servo-{case}.json", data)
        cases.append((f"servo-config-{case}", ["deploy", "--servo-config", str(p), "--port", "auto", "--dry-run"],
                      p.name))

    def servo_variant(**changes) -> str:
        doc = json.loads(json.dumps(SERVO_OK))
        doc["servos"][0].update(changes)
        return _servo(doc)

    for case, data in {
        "binary": bytes(range(256)), "empty": "", "array": "[]", "no-format": '{"servos": []}',
        "no-servos": _servo({"format": "maslam-servo-config", "version": 1}),
        "id-range": servo_variant(id=300), "id-string": servo_variant(id="one"),
        "id-5000-digits": _servo(SERVO_OK).replace('"id": 1', '"id": ' + "1" * 5000),
        "setting-float": servo_variant(cw_limit=1.5), "setting-range": servo_variant(cw_limit=5000),
        "setting-unknown": servo_variant(speed=3), "setting-nan": _servo(SERVO_OK).replace('"cw_limit": 0',
                                                                                         '"cw_limit": NaN'),
        "limits-crossed": servo_variant(cw_limit=900, ccw_limit=100), "truncated": _servo(SERVO_OK)[:30],
        "huge": " " * (17 * 1024 * 1024),
    }.items():
        servo(case, data)
    return cases


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> list[tuple[str, list[str], str]]:
    return build_corpus(tmp_path_factory.mktemp("bad"))


def test_the_corpus_is_the_size_the_issue_measured(corpus):
    assert len(corpus) >= 121
    assert len({case for case, _, _ in corpus}) == len(corpus)


def test_the_generators_make_valid_files_when_nothing_is_wrong(tmp_path, capsys):
    """Each mutated kind is a mutation of something that loads: the corpus tests the checks, not the generator."""
    (tmp_path / "good.txt").write_text(GOOD_ARENA)
    _png(tmp_path / "good.png", _white(8, 8))
    (tmp_path / "good.mtn").write_bytes(_mtn())
    (tmp_path / "servo.json").write_text(_servo(SERVO_OK))
    assert main(["arena", "check", str(tmp_path / "good.txt")]) == 0
    assert main(["arena", "check", str(tmp_path / "good.png")]) == 0
    assert main(["motion", "info", str(tmp_path / "good.mtn")]) == 0
    assert main(["motion", "info", str(MOTIONS)]) == 0
    from host.deploy import load_servo_config

    assert load_servo_config(tmp_path / "servo.json").servos[0].id == 1
    capsys.readouterr()


def test_every_bad_file_exits_2_with_one_located_line_and_no_traceback(corpus, capsys, monkeypatch):
    # --port auto must find nothing to talk to: the file is refused before any port is looked at anyway.
    monkeypatch.setenv("MASLAM_RUNTIME_DIR", str(Path(os.environ.get("TMPDIR", "/tmp")) / "maslam-no-emulators"))
    failures = []
    slowest = (0.0, "")
    for case, argv, named in corpus:
        started = time.monotonic()
        try:
            code = main(argv)
        except BaseException as exc:  # noqa: BLE001 - a traceback is the failure this test looks for
            code = f"raised {type(exc).__name__}: {exc}"[:300]
        took = time.monotonic() - started
        slowest = max(slowest, (took, case))
        out = capsys.readouterr()
        lines = [line for line in out.err.splitlines() if line.strip()]
        if code != 2 or len(lines) != 1 or "Traceback" in out.err or named not in lines[0] or len(lines[0]) > 600:
            failures.append((case, code, out.err[-400:]))
    assert not failures, f"{len(failures)} of {len(corpus)} cases: " + "\n".join(map(str, failures))
    assert slowest[0] < 5.0, f"refused before expensive parsing: {slowest[1]} took {slowest[0]:.1f} s"
