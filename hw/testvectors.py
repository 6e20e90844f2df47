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

if __name__ == "__main__":
    print(f"CRC-16/CCITT-FALSE('123456789') = 0x{crc16_ccitt_false(b'123456789'):04X}")
    for name, f in VECTORS:
        print(f"{name}\n    {hexs(f)}")
