"""Each shared constant has one home that the others import: a second definition anywhere in the code fails here.

A copy of a constant drifts (the body once read servo angles at 0.29 degree per unit while the servo moved at
300/1023); importing it from its home cannot.
"""

from __future__ import annotations

import ast
import io
import tokenize

import pytest

from helpers import REPO

PACKAGES = ("bridge", "firmware_emu", "phone_app", "world", "sim", "host", "tools", "motions", "benchmarks")

# name -> the one module that may assign it
HOMES = {
    "BAU_PER_TURN": "phone_app/fixedpoint.py",
    "PHONE_MHZ": "phone_app/budget.py",
    "PARTICLES": "phone_app/localization.py",
    "DEFAULT_TICK_US": "firmware_emu/motion/playback.py",
    "BITS_PER_BYTE": "bridge/uart.py",
    "DEG_PER_UNIT": "firmware_emu/control_table.py",
    "DEFAULT_MTU": "bridge/l2cap/constants.py",
    "MIN_MTU": "bridge/l2cap/constants.py",
    "DEFAULT_XBOFS": "bridge/irda/sir.py",
    "TABLE_SIZE": "firmware_emu/control_table.py",
    "ERR_OVERLOAD": "bridge/dynamixel.py",
    "ROBOT_NAMES": "sim/assembly.py",
    "MAX_SENSOR_RANGE_MM": "phone_app/ranges.py",  # vision, mapping and the target rule read the paper's one range
    "LONG_VISION_RANGE_MM": "phone_app/ranges.py",
    "NEAR_MAPPING_RANGE_MM": "phone_app/ranges.py",
}
# the same figures written as bare numbers (number tokens, not prose) where a name should be imported
LITERALS = {"65536": "BAU_PER_TURN", "235": "PHONE_MHZ", "235.0": "PHONE_MHZ", "672": "DEFAULT_MTU"}


def _sources():
    for package in PACKAGES:
        for path in sorted((REPO / package).rglob("*.py")):
            yield path.relative_to(REPO).as_posix(), path.read_text(encoding="utf-8")


def _assigned_names(source: str) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(source)):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, ast.AnnAssign) else []
        for target in targets:
            for leaf in ast.walk(target):
                if isinstance(leaf, ast.Name):
                    names.add(leaf.id)
    return names


@pytest.mark.parametrize("name", sorted(HOMES))
def test_the_constant_is_defined_in_its_home_only(name):
    homes = [path for path, source in _sources() if name in _assigned_names(source)]
    assert homes == [HOMES[name]], f"{name} is defined in {homes}; import it from {HOMES[name]}"


@pytest.mark.parametrize("literal", sorted(LITERALS))
def test_the_figure_is_not_written_out_again(literal):
    home = HOMES[LITERALS[literal]]
    found = [f"{path}:{tok.start[0]}: {tok.line.strip()}" for path, source in _sources() if path != home
             for tok in tokenize.generate_tokens(io.StringIO(source).readline)
             if tok.type == tokenize.NUMBER and tok.string == literal]
    assert not found, f"use {LITERALS[literal]} from {home}:\n" + "\n".join(found)
