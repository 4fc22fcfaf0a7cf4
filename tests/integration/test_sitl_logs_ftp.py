"""The vehicle's logs over the MAVLink log protocol and MAVLink FTP, message by message
(pymavlink), on an in-process SITL stepped in lockstep: one log per arming, holding the
truth log's rows of that flight byte for byte; every FTP opcode's ACK or NAK as PX4's."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl_plant.mavlink.ftp import MAX_DATA, Err, Op, Packet, px4_crc32
from sitl_plant.onboard_files import LOG_DIR
from tests.helpers.sitl_client import Client, stepped_sitl
from tests.helpers.truth_flights import truth_flights

pytestmark = pytest.mark.integration

SYS = 1


def arm(client: Client, on: bool) -> None:
    force = 21196 if not on else 0  # a landed vehicle disarms at once with force
    client.send(client.mav.command_long_encode(SYS, 1, 400, 0, float(on), force, 0, 0, 0, 0, 0))
    assert client.one("COMMAND_ACK").result == 0


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Client, Path]]:
    """Two armings: 2 s and 1 s armed on the ground."""
    truth = tmp_path_factory.mktemp("logs") / "truth.csv"
    with stepped_sitl(truth_log=truth) as client:
        for armed_s in (2.0, 1.0):
            arm(client, True)
            client.ticks(armed_s)
            arm(client, False)
            client.ticks(0.5)
        client.take("STATUSTEXT", "COMMAND_ACK")
        yield client, truth


def entries(client: Client, start: int = 0, end: int = 0xFFFF) -> list[Any]:
    client.send(client.mav.log_request_list_encode(SYS, 1, start, end))
    client.ticks(0.02)
    return client.take("LOG_ENTRY")


def download(client: Client, log_id: int, ofs: int, count: int) -> list[Any]:
    client.send(client.mav.log_request_data_encode(SYS, 1, log_id, ofs, count))
    client.ticks(0.2)
    return client.take("LOG_DATA")


def joined(data: list[Any]) -> bytes:
    return b"".join(bytes(d.data[: d.count]) for d in data)


def test_that_each_arming_is_one_log_entry_with_its_size_and_utc_start(flown):
    client, truth = flown
    got = entries(client)
    flights = truth_flights(truth)
    assert [e.id for e in got] == [0, 1]
    assert all(e.num_logs == 2 and e.last_log_num == 2 for e in got)  # PX4's last_log_num
    assert [e.size for e in got] == [len(f) for f in flights]
    # UTC starts one arming apart: 2 s armed + 0.5 s + the ACK's ticks, within a second
    assert 2 <= got[1].time_utc - got[0].time_utc <= 3
    assert got[0].time_utc > 1.7e9  # a real UTC time, not seconds since boot
    assert [e.id for e in entries(client, 1, 1)] == [1]


def test_that_a_log_downloads_byte_identical_to_the_truth_log_rows_of_its_flight(flown):
    client, truth = flown
    size = entries(client)[0].size
    data = download(client, 0, 0, 0xFFFFFFFF)
    assert all(d.id == 0 for d in data)
    assert [d.ofs for d in data] == list(range(0, size, 90))
    assert joined(data) == truth_flights(truth)[0]
    assert truth_flights(truth)[0].startswith(truth.read_bytes().split(b"\n", 1)[0] + b"\n")


def test_that_a_lost_packet_is_served_again_when_asked_for_by_its_offset(flown):
    client, truth = flown
    flight = truth_flights(truth)[1]
    entries(client)
    data = download(client, 1, 0, 900)
    assert [d.ofs for d in data] == list(range(0, 900, 90))
    lost = data.pop(4)  # the client never saw it: it asks for that range again
    again = download(client, 1, lost.ofs, 90)
    assert [(d.ofs, d.count) for d in again] == [(lost.ofs, 90)]
    assert joined(sorted([*data, *again], key=lambda d: d.ofs)) == flight[:900]
    tail = download(client, 1, len(flight) - 10, 1000)  # the last bytes: a short packet
    assert [(d.ofs, d.count) for d in tail] == [(len(flight) - 10, 10)]
    assert joined(tail) == flight[-10:]


def test_that_data_past_the_end_or_of_an_unknown_id_is_not_answered(flown):
    client, _ = flown
    size = entries(client)[0].size
    assert download(client, 0, size, 90) == []
    assert download(client, 7, 0, 90) == []


def test_that_request_end_stops_a_transfer(flown):
    client, _ = flown
    entries(client)
    client.send(client.mav.log_request_data_encode(SYS, 1, 0, 0, 0xFFFFFFFF))
    first = client.take("LOG_DATA")  # the first packets leave with the request
    client.send(client.mav.log_request_end_encode(SYS, 1))
    client.ticks(0.2)
    assert 0 < len(first) + len(client.take("LOG_DATA")) < entries(client)[0].size / 90


def ftp(client: Client, seq: int, opcode: Op, data: bytes = b"", offset: int = 0,
        session: int = 0, size: int | None = None) -> Packet:  # fmt: skip
    """One request and its one reply."""
    n = len(data) if size is None else size
    payload = Packet(seq, session, opcode, n, 0, 0, offset, data).pack()
    client.send(client.mav.file_transfer_protocol_encode(0, SYS, 1, list(payload)))
    replies = [Packet.unpack(bytes(m.payload)) for m in client.take("FILE_TRANSFER_PROTOCOL")]
    assert len(replies) == 1, replies
    reply = replies[0]
    assert reply.seq == seq + 1 and reply.req_opcode == opcode
    return reply


def nak(reply: Packet) -> Err:
    assert reply.opcode == Op.NAK, reply
    return Err(reply.data[0])


def listing(reply: Packet) -> list[str]:
    assert reply.opcode == Op.ACK, reply
    return [e.decode() for e in reply.data[: reply.size].split(b"\x00") if e]


def test_that_ftp_lists_the_log_tree_with_file_sizes(flown):
    client, truth = flown
    assert listing(ftp(client, 10, Op.LIST_DIRECTORY, b"/")) == ["Dfs"]
    assert listing(ftp(client, 12, Op.LIST_DIRECTORY, b"/fs/microsd")) == ["Dlog"]
    days = listing(ftp(client, 14, Op.LIST_DIRECTORY, LOG_DIR.encode()))
    assert len(days) == 1 and days[0].startswith("D20")
    files = listing(ftp(client, 16, Op.LIST_DIRECTORY, f"{LOG_DIR}/{days[0][1:]}".encode()))
    sizes = [int(f.split("\t")[1]) for f in files]
    assert all(
        f.startswith("F") and f.endswith(f"\t{s}") for f, s in zip(files, sizes, strict=True)
    )
    assert sizes == [len(f) for f in truth_flights(truth)]
    assert nak(ftp(client, 18, Op.LIST_DIRECTORY, LOG_DIR.encode(), offset=1)) == Err.EOF
    assert nak(ftp(client, 20, Op.LIST_DIRECTORY, b"/etc/extras")) == Err.FILE_NOT_FOUND


def log_paths(client: Client, seq: int) -> list[str]:
    day = listing(ftp(client, seq, Op.LIST_DIRECTORY, LOG_DIR.encode()))[0][1:]
    names = listing(ftp(client, seq + 2, Op.LIST_DIRECTORY, f"{LOG_DIR}/{day}".encode()))
    return [f"{LOG_DIR}/{day}/{n[1:].split(chr(9))[0]}" for n in names]


def test_that_ftp_opens_reads_and_terminates_a_session_as_px4(flown):
    client, truth = flown
    path = log_paths(client, 30)[1].encode()
    flight = truth_flights(truth)[1]
    opened = ftp(client, 40, Op.OPEN_FILE_RO, path)
    assert opened.opcode == Op.ACK and opened.session == 0
    assert struct.unpack("<I", opened.data[:4])[0] == len(flight)
    assert nak(ftp(client, 42, Op.OPEN_FILE_RO, path)) == Err.NO_SESSIONS_AVAILABLE
    read = ftp(client, 44, Op.READ_FILE, offset=100, size=MAX_DATA)
    assert read.opcode == Op.ACK and read.data[: read.size] == flight[100 : 100 + MAX_DATA]
    last = ftp(client, 46, Op.READ_FILE, offset=len(flight) - 5, size=MAX_DATA)
    assert last.data[: last.size] == flight[-5:]
    assert nak(ftp(client, 48, Op.READ_FILE, offset=len(flight), size=MAX_DATA)) == Err.EOF
    assert nak(ftp(client, 50, Op.READ_FILE, session=3, size=10)) == Err.INVALID_SESSION
    assert ftp(client, 52, Op.TERMINATE_SESSION).opcode == Op.ACK
    assert nak(ftp(client, 54, Op.TERMINATE_SESSION)) == Err.INVALID_SESSION
    assert nak(ftp(client, 56, Op.READ_FILE, size=10)) == Err.INVALID_SESSION
    assert ftp(client, 58, Op.RESET_SESSIONS).opcode == Op.ACK


def test_that_a_burst_streams_the_whole_file_then_naks_eof(flown):
    client, truth = flown
    path = log_paths(client, 60)[0].encode()
    flight = truth_flights(truth)[0]
    ftp(client, 70, Op.OPEN_FILE_RO, path)
    payload = Packet(72, 0, Op.BURST_READ_FILE, 0, 0, 0, 0, b"").pack()
    client.send(client.mav.file_transfer_protocol_encode(0, SYS, 1, list(payload)))
    client.ticks(0.5)
    packets = [Packet.unpack(bytes(m.payload)) for m in client.take("FILE_TRANSFER_PROTOCOL")]
    assert [p.seq for p in packets] == list(range(73, 73 + len(packets)))
    *data, end = packets
    assert all(p.opcode == Op.ACK and p.req_opcode == Op.BURST_READ_FILE for p in data)
    assert b"".join(p.data[: p.size] for p in data) == flight
    assert end.opcode == Op.NAK and end.data[0] == Err.EOF and end.offset == len(flight)
    ftp(client, 200, Op.TERMINATE_SESSION)


def test_that_crc32_is_px4s_and_a_missing_file_is_file_not_found(flown):
    client, truth = flown
    path = log_paths(client, 210)[0].encode()
    crc = ftp(client, 220, Op.CALC_FILE_CRC32, path)
    assert struct.unpack("<I", crc.data[:4])[0] == px4_crc32(truth_flights(truth)[0])
    for missing in (b"/etc/extras/component_general.json.xz", b"@PARAM/param.pck", b"/fs/x"):
        assert nak(ftp(client, 222, Op.OPEN_FILE_RO, missing)) == Err.FILE_NOT_FOUND
        assert nak(ftp(client, 224, Op.CALC_FILE_CRC32, missing)) == Err.FILE_NOT_FOUND
    directory = ftp(client, 226, Op.OPEN_FILE_RO, LOG_DIR.encode())
    assert nak(directory) == Err.FAIL_ERRNO and directory.data[1] == 21  # EISDIR


def test_that_px4_crc32_is_the_reflected_table_from_zero_without_final_xor():
    def reference(data: bytes) -> int:  # PX4's crc32part(data, len, 0), bit by bit
        crc = 0
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
        return crc

    for data in (b"", b"a", b"123456789", bytes(range(256)) * 3):
        assert px4_crc32(data) == reference(data)


def test_that_writes_are_refused_as_protected_and_unknown_opcodes_as_unknown(flown):
    client, _ = flown
    for seq, op in enumerate(
        (Op.CREATE_FILE, Op.REMOVE_FILE, Op.CREATE_DIRECTORY, Op.REMOVE_DIRECTORY,
         Op.OPEN_FILE_WO, Op.TRUNCATE_FILE, Op.RENAME), start=300,
    ):  # fmt: skip
        assert nak(ftp(client, seq * 2, op, b"/fs/microsd/x")) == Err.FILE_PROTECTED
    assert nak(ftp(client, 700, Op.WRITE_FILE, b"abc")) == Err.INVALID_SESSION
    assert nak(ftp(client, 702, 99)) == Err.UNKNOWN_COMMAND  # type: ignore[arg-type]
    assert nak(ftp(client, 704, Op.LIST_DIRECTORY, b"/", size=240)) == Err.INVALID_DATA_SIZE
    assert ftp(client, 706, Op.NONE).opcode == Op.ACK


def test_that_a_request_sent_again_gets_its_reply_again_not_a_second_open(flown):
    client, _ = flown
    path = log_paths(client, 800)[0].encode()
    first = ftp(client, 810, Op.OPEN_FILE_RO, path)
    again = ftp(client, 810, Op.OPEN_FILE_RO, path)  # as if the ACK had been lost
    assert again == first and again.opcode == Op.ACK
    ftp(client, 812, Op.TERMINATE_SESSION)


def test_that_erase_leaves_no_log_and_the_list_says_so(tmp_path):
    with stepped_sitl(truth_log=tmp_path / "truth.csv") as client:
        arm(client, True)
        client.ticks(0.5)
        arm(client, False)
        assert len(entries(client)) == 1
        client.send(client.mav.log_erase_encode(SYS, 1))
        (empty,) = entries(client)
        assert (empty.id, empty.num_logs, empty.last_log_num, empty.size) == (0, 0, 0, 0)
        assert nak(ftp(client, 2, Op.LIST_DIRECTORY, LOG_DIR.encode())) == Err.EOF
        arm(client, True)  # a new flight after the erase is a log again
        client.ticks(0.5)
        assert len(entries(client)) == 1


def test_that_a_vehicle_without_truth_log_lists_no_log(tmp_path):
    with stepped_sitl() as client:
        (empty,) = entries(client)
        assert empty.num_logs == 0


def test_that_a_session_idle_for_10_s_is_closed(flown):
    client, _ = flown
    path = log_paths(client, 900)[0].encode()
    assert ftp(client, 910, Op.OPEN_FILE_RO, path).opcode == Op.ACK
    client.ticks(9.0)
    assert ftp(client, 912, Op.READ_FILE, size=10).opcode == Op.ACK  # activity: 10 s again
    client.ticks(10.5)
    assert nak(ftp(client, 914, Op.READ_FILE, size=10)) == Err.INVALID_SESSION
    assert ftp(client, 916, Op.OPEN_FILE_RO, path).opcode == Op.ACK  # free for a new one
    ftp(client, 918, Op.TERMINATE_SESSION)
