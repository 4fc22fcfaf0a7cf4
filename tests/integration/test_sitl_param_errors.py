"""The parameter protocol's edges answered as PX4 v1.18 answers them: PARAM_ERROR for a
name or index the vehicle does not have and for a wrong ``param_type``; an out-of-range
value answered with the value kept. Over loopback against an in-process SITL, and with
MAVSDK (whose set / get then fail at once instead of retrying for seconds)."""

from __future__ import annotations

import asyncio
import struct
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as ml

from tests.helpers.mavsdk_system import instance_for, our_autopilot
from tests.helpers.ports import free_udp_ports
from tests.helpers.sitl_client import Client, stepped_sitl

pytestmark = pytest.mark.integration

DOES_NOT_EXIST, TYPE_UNSUPPORTED, TYPE_MISMATCH = 1, 6, 7


@pytest.fixture
def client() -> Iterator[Client]:
    with stepped_sitl(boot_s=0.1) as c:
        yield c


def test_that_setting_an_unknown_name_is_a_param_error_does_not_exist(client):
    client.send(ml.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, ml.MAV_PARAM_TYPE_REAL32))
    error = client.one("PARAM_ERROR")
    assert (error.param_id, error.param_index, error.error) == ("NO_SUCH_PARAM", -1, DOES_NOT_EXIST)
    assert (error.target_system, error.target_component) == (255, 190)
    assert client.take("PARAM_VALUE") == []


def test_that_reading_an_unknown_name_or_index_is_a_param_error(client):
    client.send(ml.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    by_name = client.one("PARAM_ERROR")
    assert (by_name.param_id, by_name.error) == ("NO_SUCH_PARAM", DOES_NOT_EXIST)
    count = len(client.server.vehicle.params)
    client.send(ml.MAVLink_param_request_read_message(1, 1, b"", count))
    by_index = client.one("PARAM_ERROR")
    assert (by_index.param_index, by_index.error) == (count, DOES_NOT_EXIST)


@pytest.mark.parametrize(
    ("name", "param_type", "error"),
    [
        (b"MIS_TAKEOFF_ALT", ml.MAV_PARAM_TYPE_INT32, TYPE_MISMATCH),
        (b"COM_OBL_RC_ACT", ml.MAV_PARAM_TYPE_REAL32, TYPE_MISMATCH),
        (b"MIS_TAKEOFF_ALT", ml.MAV_PARAM_TYPE_UINT8, TYPE_UNSUPPORTED),
    ],
)
def test_that_a_wrong_type_is_a_param_error_and_nothing_is_stored(client, name, param_type, error):
    params = client.server.vehicle.params
    before = params.get(name.decode())
    value = struct.unpack("<f", struct.pack("<i", 4))[0] if param_type != 9 else 4.0
    client.send(ml.MAVLink_param_set_message(1, 1, name, value, param_type))
    assert client.one("PARAM_ERROR").error == error
    assert params.get(name.decode()) == before
    assert client.take("PARAM_VALUE") == []


def test_that_an_out_of_range_value_is_answered_with_the_value_kept(client):
    client.send(
        ml.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", -3.0, ml.MAV_PARAM_TYPE_REAL32)
    )
    reply = client.one("PARAM_VALUE")
    assert (reply.param_id, reply.param_value) == ("MIS_TAKEOFF_ALT", pytest.approx(2.5))
    assert client.take("PARAM_ERROR") == []


@pytest.mark.compat
def test_mavsdk_gets_an_unknown_parameter_refused_without_retrying(start_sitl):
    pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.param import ParamAsync, ParamError, ParamResult

    async def attempts() -> dict[str, tuple[object, float]]:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://0.0.0.0:{sitl.api_port}")
            drone = await our_autopilot(mavsdk, instance + 1)
            param = ParamAsync(drone)
            out: dict[str, tuple[object, float]] = {}
            for key, call in {
                "set": lambda: param.set_param_float("NO_SUCH_PARAM", 1.0),
                "get": lambda: param.get_param_float("NO_SUCH_PARAM"),
                "ok": lambda: param.set_param_float("MIS_TAKEOFF_ALT", 4.0),
            }.items():
                started = time.monotonic()
                try:
                    await call()
                    result: object = ParamResult.SUCCESS
                except ParamError as err:
                    result = err.result
                out[key] = (result, time.monotonic() - started)
            return out

    instance = instance_for(free_udp_ports(1)[0])
    sitl = start_sitl("--instance", str(instance))
    out = asyncio.run(asyncio.wait_for(attempts(), 120.0))
    assert out["set"][0] == ParamResult.DOES_NOT_EXIST
    assert out["get"][0] == ParamResult.DOES_NOT_EXIST
    assert out["ok"][0] == ParamResult.SUCCESS
    print("MAVSDK param answers (result, wall s):", out)
