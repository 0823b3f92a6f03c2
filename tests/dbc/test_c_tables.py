"""The DBC becomes C tables only through a generator that checks what it reads: numbers, each
checked, none of the file's text; a message the tables cannot hold stays with the Python path."""

from __future__ import annotations

import copy
import math

import pytest
from cantools.database.conversion import BaseConversion
from etv_hil.dbc import ContractError, load_database
from etv_hil.dbc.c_tables import CTableError, com_tables, compilable


@pytest.fixture
def database():
    return copy.deepcopy(load_database())


def test_the_tables_hold_the_control_loops_messages_and_no_text_of_the_dbc(database):
    text, compiled = com_tables(database)
    assert {"TB_Sensors", "TB_Truth", "ECU_Command", "ECU_Status", "Bench_Setpoint"} <= set(compiled)
    # the 64-bit payloads of XCP and UDS do not fit a double exactly: Python packs them
    assert not {"XCP_Command", "Diag_PhysicalRequest"} & set(compiled)
    for message in database.messages:
        assert message.name not in text
        for signal in message.signals:
            assert signal.name not in text
    sensors = compiled["TB_Sensors"]
    assert sensors.protected and sensors.signals[:2] == ("CRC", "AliveCounter")
    assert sensors.integer == (True, True, True, True, False, False)  # MotorCurrent, SupplyVoltage scale


@pytest.mark.parametrize(
    "change",
    [
        lambda s: setattr(s, "byte_order", "big_endian"),
        lambda s: setattr(s, "is_float", True),
        lambda s: setattr(s, "length", 54),
    ],
    ids=["big-endian", "float", "beyond-53-bits"],
)
def test_a_message_the_tables_cannot_hold_stays_with_python(database, change):
    message = database.get_message_by_name("ECU_Estimates")
    change(message.get_signal_by_name("EstSpeed"))
    assert not compilable(message)
    assert "ECU_Estimates" not in com_tables(database)[1]


def test_an_e2e_header_elsewhere_than_autosar_e2e_protects_it_stays_with_python(database):
    message = database.get_message_by_name("TB_Sensors")
    message.get_signal_by_name("AliveCounter").start = 12
    message.get_signal_by_name("TPS1_Raw").start = 8
    assert not compilable(message)


@pytest.mark.parametrize("scale", [math.nan, math.inf, 0.0])
def test_a_scale_the_c_cannot_take_is_one_line_naming_message_and_signal(database, scale):
    signal = database.get_message_by_name("TB_Truth").get_signal_by_name("TrueAngle")
    signal.conversion = BaseConversion.factory(scale=scale, offset=0, is_float=False)
    with pytest.raises(CTableError, match="DBC message TB_Truth, signal TrueAngle") as raised:
        com_tables(database)
    assert isinstance(raised.value, ContractError)  # bad input: one line, exit status 2
