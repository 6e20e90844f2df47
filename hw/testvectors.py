#!/usr/bin/env python3
"""Reference encoder for hw/PROTOCOL.md, written from the document alone (not from the Rust code).

Prints the test vectors of PROTOCOL.md section 9. Run: python3 hw/testvectors.py
"""
import struct


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block = bytearray()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def frame(seq: int, typ: int, data: bytes) -> bytes:
    body = bytes([seq, typ, len(data)]) + data
    body += struct.pack("<H", crc16_ccitt_false(body))
    return b"\x00" + cobs_encode(body) + b"\x00"


def hexs(b: bytes) -> str:
    return " ".join(f"{x:02X}" for x in b)


VECTORS = [
    ("V1 HELLO request, SEQ 1", frame(1, 0x01, b"")),
    ("V2 LASER ON request, SEQ 2", frame(2, 0x02, b"\x01")),
    ("V3 LASER OFF request, SEQ 3", frame(3, 0x02, b"\x00")),
    ("V4 POWER 750 permille request, SEQ 4", frame(4, 0x03, struct.pack("<H", 750))),
    ("V5 PULSE 250 us request, SEQ 5", frame(5, 0x04, struct.pack("<I", 250))),
    ("V6 TRIGGER delay 50 us, strobe 200 us request, SEQ 6", frame(6, 0x05, struct.pack("<II", 50, 200))),
    ("V7 STATUS request, SEQ 7", frame(7, 0x06, b"")),
    ("V8 HEARTBEAT request, SEQ 8", frame(8, 0x07, b"")),
    ("V9 HELLO response, SEQ 1: OK, protocol 1, firmware 1.2.0, caps 0x003F, watchdog 500 ms, serial TG-EMU-0001",
     frame(1, 0x81, bytes([0x00, 1, 1, 2, 0]) + struct.pack("<HH", 0x003F, 500) + b"TG-EMU-0001")),
    ("V10 HELLO banner after reset (SEQ 0), same payload as V9", 
     frame(0, 0x81, bytes([0x00, 1, 1, 2, 0]) + struct.pack("<HH", 0x003F, 500) + b"TG-EMU-0001")),
    ("V11 LASER response, SEQ 2: refused INTERLOCK_OPEN, laser off", frame(2, 0x82, bytes([0x04, 0x00]))),
    ("V12 LASER response, SEQ 2: OK, laser on", frame(2, 0x82, bytes([0x00, 0x01]))),
    ("V13 TRIGGER response, SEQ 6: OK, trigger count 1", frame(6, 0x85, bytes([0x00]) + struct.pack("<I", 1))),
    ("V14 STATUS response, SEQ 7: OK, laser on, interlock closed, 31.25 C, faults 0, power 750, "
     "last reason COMMAND, 0 bad frames, 1 trigger, uptime 123456 ms",
     frame(7, 0x86, bytes([0x00, 1, 0]) + struct.pack("<hHHBHII", 3125, 0, 750, 1, 0, 1, 123456))),
    ("V15 EVENT (SEQ 0): laser off, reason WATCHDOG, faults WATCHDOG_TRIPPED",
     frame(0, 0xC0, bytes([0x00, 0x02]) + struct.pack("<H", 0x0004))),
]

# Protocol version 2 (section 11): the stepper axis. Fields are little-endian like the rest.
REF_AXIS_CONFIG = struct.pack("<IiiIII", 3_125_000, 0, 96_000, 6_400, 32_000, 1_600)

AXIS_VECTORS = [
    ("A1 AXIS STATUS request, SEQ 9", frame(9, 0x08, b"")),
    ("A2 AXIS HOME request, SEQ 10", frame(10, 0x09, b"")),
    ("A3 AXIS MOVE to 12800 steps (40 mm at 3.125 um) request, SEQ 11", frame(11, 0x0A, struct.pack("<i", 12800))),
    ("A4 AXIS MOVE to -5 steps request, SEQ 12", frame(12, 0x0A, struct.pack("<i", -5))),
    ("A5 AXIS STOP request, SEQ 13", frame(13, 0x0B, b"")),
    ("A6 AXIS CONFIG request, SEQ 14: 3125000 pm/step, soft limits 0..96000, 6400 steps/s, 32000 steps/s2, home 1600 steps/s",
     frame(14, 0x0C, REF_AXIS_CONFIG)),
    ("A7 AXIS CONFIG GET request, SEQ 15", frame(15, 0x0D, b"")),
    ("A8 HELLO response, SEQ 1: OK, protocol 2, firmware 1.2.0, caps 0x00FF (axis and encoder), watchdog 500 ms, serial TG-EMU-0001",
     frame(1, 0x81, bytes([0x00, 2, 1, 2, 0]) + struct.pack("<HH", 0x00FF, 500) + b"TG-EMU-0001")),
    ("A9 AXIS STATUS response, SEQ 9: OK, MOVING, homed, no fault, position 6400, target 12800, encoder 6398",
     frame(9, 0x88, bytes([0x00, 3, 0x01, 0]) + struct.pack("<iii", 6400, 12800, 6398))),
    ("A10 AXIS STATUS response, SEQ 9: OK, NOT_HOMED, high limit switch closed, fault LIMIT_HIGH, position 97000, target 97600, encoder 97000",
     frame(9, 0x88, bytes([0x00, 0, 0x08, 2]) + struct.pack("<iii", 97000, 97600, 97000))),
    ("A11 AXIS MOVE response, SEQ 11: OK, target 12800", frame(11, 0x8A, bytes([0x00]) + struct.pack("<i", 12800))),
    ("A12 AXIS MOVE response, SEQ 12: refused SOFT_LIMIT", frame(12, 0x8A, bytes([0x08]))),
    ("A13 AXIS MOVE response, SEQ 11: refused NOT_HOMED", frame(11, 0x8A, bytes([0x07]))),
    ("A14 AXIS HOME response, SEQ 10: refused INTERLOCK_OPEN", frame(10, 0x89, bytes([0x04]))),
    ("A15 AXIS CONFIG response, SEQ 14: OK, the configuration of A6", frame(14, 0x8C, bytes([0x00]) + REF_AXIS_CONFIG)),
    ("A16 AXIS EVENT (SEQ 0): fault WATCHDOG at step 20480", frame(0, 0xC1, bytes([4]) + struct.pack("<i", 20480))),
]

if __name__ == "__main__":
    print(f"CRC-16/CCITT-FALSE('123456789') = 0x{crc16_ccitt_false(b'123456789'):04X}")
    for name, f in VECTORS:
        print(f"{name}\n    {hexs(f)}")
    print()
    print("Protocol version 2 (section 11.6):")
    for name, f in AXIS_VECTORS:
        print(f"{name}\n    {hexs(f)}")
